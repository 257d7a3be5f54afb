"""BLAS threading for the solvers.

The solver's matrices are small (k <= ~50, a few hundred rows): a multi-threaded BLAS wakes its
threads for each product and loses more to synchronisation than it gains (measured on the 2-core
CI machine: a 600x48 Gram product took 1.35 ms with two OpenBLAS threads inside the solver loop and
0.08 ms with one). The first solver built limits the BLAS pool to ``CATHETER_SIM_BLAS_THREADS``
threads (default 1; 0 leaves it alone) for the process, through threadpoolctl.
"""
from __future__ import annotations

import os

_done = False


def limit_blas_threads() -> None:
    global _done
    if _done:
        return
    _done = True
    n = int(os.environ.get("CATHETER_SIM_BLAS_THREADS", "1") or 0)
    if n <= 0:
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    threadpool_limits(limits=n, user_api="blas")
