"""One BLAS thread in the package's numpy and scipy solves, one OpenCV thread in its detector.

The caller's setting holds outside them.

A frame's matrices are small (at most a few hundred rows): a multi-threaded BLAS gains nothing on
them and wakes its threads for every call, and on a machine with other work running those wake-ups
wait for a core (a 55-joint frame took 20-39 ms instead of about 2 ms). The compiled core's linear
algebra (Eigen) is single-threaded; :func:`single_blas_thread` covers the numpy and scipy work of
naming, start-up, robust refits, design and calibration. The limit holds only while such a call
runs, so the user's own numpy keeps the threads the environment gives it.

OpenBLAS keeps one thread count per process, and once the main thread has set it, a change made from
another thread is ignored: the limit is reliable in the thread that runs the package (the tracker's
caller, the ROS node's loop in the main thread). Overlapping limited calls restore the caller's
setting when the last one ends. The BLAS libraries are found once, with ``threadpoolctl``, on first
use (numpy and scipy are loaded by then); entering and leaving a limited call costs a few
microseconds, which is why the per-frame hot paths that do no numpy linear algebra are not wrapped.

OpenCV's own thread pool (:func:`single_opencv_thread`, around the ring detector's calls) is limited
the same way: an image of a few rings gains nothing from it, and with every core busy its parallel
loops wait for one (``bench/loaded.py``). ``cv2.setNumThreads`` is one process-wide setting, cheap to
set and restore.
"""

from __future__ import annotations

import functools
import threading
from typing import Any, Callable, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

_libraries: list[Any] | None = None


def _blas_libraries() -> list[Any]:
    global _libraries
    if _libraries is None:
        from threadpoolctl import ThreadpoolController

        _libraries = list(ThreadpoolController().select(user_api="blas").lib_controllers)
    return _libraries


class _OneThread:
    """Thread pools held at one thread while limited calls run, in any thread, restored when the last ends.

    ``pools`` lists, when first needed, each pool's (get the thread count, set it) pair.
    """

    def __init__(self, pools: Callable[[], list[tuple[Callable[[], int], Callable[[int], Any]]]]) -> None:
        self._pools = pools
        self._lock = threading.Lock()
        self._depth = 0  # limited calls running: the setting is restored when the last one ends
        self._saved: list[tuple[Callable[[int], Any], int]] = []

    def enter(self) -> None:
        with self._lock:
            if self._depth == 0:
                self._saved = [(set_threads, get()) for get, set_threads in self._pools()]
                for set_threads, threads in self._saved:
                    if threads != 1:
                        set_threads(1)
            self._depth += 1

    def leave(self) -> None:
        with self._lock:
            self._depth -= 1
            if self._depth == 0:
                for set_threads, threads in self._saved:
                    if threads != 1:
                        set_threads(threads)
                self._saved = []

    def wrap(self, function: F) -> F:
        @functools.wraps(function)
        def limited(*args: Any, **kwargs: Any) -> Any:
            self.enter()
            try:
                return function(*args, **kwargs)
            finally:
                self.leave()

        return limited  # type: ignore[return-value]


def _opencv_pool() -> list[tuple[Callable[[], int], Callable[[int], Any]]]:
    import cv2

    return [(cv2.getNumThreads, cv2.setNumThreads)]


_blas = _OneThread(lambda: [(library.get_num_threads, library.set_num_threads) for library in _blas_libraries()])
_opencv = _OneThread(_opencv_pool)


def single_blas_thread(function: F) -> F:
    """Run ``function`` with one BLAS thread, restoring the caller's setting after it (nesting is free)."""
    return _blas.wrap(function)


def single_opencv_thread(function: F) -> F:
    """Run ``function`` with one OpenCV thread, restoring the caller's setting after it (nesting is free)."""
    return _opencv.wrap(function)


def blas_threads() -> list[int]:
    """The thread count of each BLAS library numpy and scipy loaded (for tests and benchmarks)."""
    return [library.get_num_threads() for library in _blas_libraries()]
