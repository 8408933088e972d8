"""One BLAS thread for the small linear algebra of real-time loops, at a cost of 0.1 ms.

Multithreaded BLAS made an 80-D conditioning ~40x slower on a 2-core machine (DESIGN.md), so
real-time code pins BLAS to one thread. ``threadpoolctl.threadpool_limits(1)`` does that by
scanning the libraries the process has loaded (``/proc/self/maps``) on every call: measured
2.4 ms per call in a bare numpy process and ~21 ms in the adaptation service (scipy and
friends loaded, a busy machine), 70 % of a whole replan. :func:`one_blas_thread` scans once,
on first use, and then only switches the thread count (~0.1 ms).

Use it where a loop enters the limit per iteration; ``threadpool_limits(1)`` around a whole
loop (entered once) is as good.
"""

from __future__ import annotations

import threading
from contextlib import AbstractContextManager
from typing import Any

from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread"]

_lock = threading.Lock()
_controller: ThreadpoolController | None = None


def one_blas_thread() -> AbstractContextManager[Any]:
    """A context in which BLAS (and OpenMP) libraries run on one thread.

    The libraries are found on the first call: import numpy/scipy before it (any module
    that uses them has).
    """
    global _controller
    with _lock:
        if _controller is None:
            _controller = ThreadpoolController()
        controller = _controller
    limiter: AbstractContextManager[Any] = controller.limit(limits=1)
    return limiter
