"""Viewers: Rerun logging of estimator comparisons."""
