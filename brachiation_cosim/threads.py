"""One thread for BLAS and OpenMP inside the package's commands and runs.

The package works on small matrices: 6x6 Jacobians, QPs of 10-100 variables, Kalman filters
of 13 states. For those a second BLAS thread costs far more than it saves (on this project's
2-core machine a 7x7 ``scipy.linalg.expm`` took 3-7 ms with OpenBLAS's default two threads
and 12 us on one; planning a five-transfer gait of the ``tuned`` controller took 13.7 s
instead of 2.2 s). The command line and :func:`brachiation_cosim.run.execute` therefore run
inside :func:`single_threaded`, whatever the environment says; a caller who wants threads
can set them again inside.
"""

from __future__ import annotations

import contextlib

__all__ = ["single_threaded"]


def single_threaded() -> contextlib.AbstractContextManager:
    """A context with BLAS and OpenMP limited to one thread each (threadpoolctl)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)
