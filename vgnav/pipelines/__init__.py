"""Glue between image sources, front-ends and estimators (VAL landing, SatLoc survey)."""
