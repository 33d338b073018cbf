"""One BLAS thread for the lockstep processes (the SITL server and the flight controller).

Every matrix of the control core and the plants is at most ~100 x 100, so BLAS threads never speed
anything up here; they cost. After any multithreaded BLAS call (the MPC's set-up products, a plant
build) OpenBLAS keeps its worker threads busy-waiting for new work for about 0.1 s (measured: 110 ms
of CPU after one 300 x 300 product). On a 2-core machine that third busy thread takes a CPU from one
of the two lockstep processes, which poll for each other's datagrams: the first ~60 steps of a
``sitl://`` flight took ~2 ms each instead of ~0.1 ms. threadpoolctl (a small, well-kept library
from the scikit-learn developers) sets the pool size of every loaded BLAS / OpenMP runtime -- numpy
and scipy each bundle their own OpenBLAS -- which the ``OPENBLAS_NUM_THREADS`` environment variable
can only do before they are imported.
"""

from __future__ import annotations

import os

__all__ = ["single_threaded_blas"]


def single_threaded_blas() -> None:
    """Limit every BLAS / OpenMP thread pool of this process to one thread, unless the user chose a
    size (``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` set). Call it in a program's entry point:
    it loads numpy's and scipy's BLAS first, since threadpoolctl can only limit loaded libraries."""
    if "OPENBLAS_NUM_THREADS" in os.environ or "OMP_NUM_THREADS" in os.environ:
        return
    import numpy  # noqa: F401 - loads numpy's OpenBLAS
    import scipy.linalg  # noqa: F401 - loads scipy's own OpenBLAS
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
