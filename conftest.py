"""Root conftest: one BLAS/OpenMP thread per test process, set before numpy is first imported.

The suite runs on small machines with pytest-xdist workers (``-n 2``); threaded BLAS kernels in
each worker oversubscribe the cores (measured on the 2-core machine of issue 12: 306 s -> 219 s
wall with one thread). An explicit setting in the environment wins. xdist workers inherit the
environment of the controller, which loads this file before it starts them.
"""

import os
import sys

THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS")

for _name in THREAD_VARS:
    os.environ.setdefault(_name, "1")

if "numpy" in sys.modules:  # too late for this process: numpy's BLAS read the variables at import
    import warnings

    warnings.warn("numpy was imported before the root conftest set the BLAS thread variables; "
                  "set OPENBLAS_NUM_THREADS=1 in the environment", RuntimeWarning)
