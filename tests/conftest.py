"""Shared test set-up.

The estimators use tiny dense matrices; multi-threaded BLAS on a 2-core
machine only adds hand-off latency (the CLI sets the same default).
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
