"""The co-simulation harness: registry, bridge, scenarios (maneuvers, faults), log, metrics,
plots, Rerun view, command line, and the chapter studies."""

import os

# The controllers' matrices are small (tens of rows): OpenBLAS threads only add hand-off cost
# (measured 5-10x slower LQR design on 2 busy cores), and we aim at one core per run. Set
# before numpy loads OpenBLAS; a user's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
