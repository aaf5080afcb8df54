"""Keep BLAS/LAPACK single-threaded while the solvers run.

The solvers' heavy arithmetic runs in XLA, which has its own thread pool. The small dense solves
(the Gauss–Newton step, iLQR's backward pass) go to OpenBLAS, whose worker threads spin while
they wait; on a busy 2-core machine they fight XLA's threads and a 160 × 160 solve took 266 ms
instead of 0.36 ms (measured). Limiting BLAS to one thread inside the solvers removes that.
"""

from __future__ import annotations

import contextlib

__all__ = ["single_threaded_blas"]


def single_threaded_blas():
    """Context manager limiting every loaded BLAS library to one thread (a no-op without
    threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_limits  # here: a missing threadpoolctl only turns the limit off
    except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")
