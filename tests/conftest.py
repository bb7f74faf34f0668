"""Test-session settings shared by every test module."""

import os

# The suite runs on two cores with pytest-xdist, and several tests start process pools of their
# own: threaded OpenBLAS on top of that oversubscribes the cores and makes small dense solves tens
# of times slower. One BLAS thread per process; set before numpy is first imported, so the xdist
# workers and the pools they start inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
