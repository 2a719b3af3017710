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

_lock = threading.Lock()
_depth = 0  # limited calls running (in any thread): the setting is restored when the last one ends
_saved: list[tuple[Any, int]] = []
_libraries: list[Any] | None = None


def _blas_libraries() -> list[Any]:
    global _libraries
    if _libraries is None:
        from threadpoolctl import ThreadpoolController

        _libraries = list(ThreadpoolController().select(user_api="blas").lib_controllers)
    return _libraries


def _enter() -> None:
    global _depth
    with _lock:
        if _depth == 0:
            _saved[:] = [(library, library.get_num_threads()) for library in _blas_libraries()]
            for library, threads in _saved:
                if threads != 1:
                    library.set_num_threads(1)
        _depth += 1


def _leave() -> None:
    global _depth
    with _lock:
        _depth -= 1
        if _depth == 0:
            for library, threads in _saved:
                if threads != 1:
                    library.set_num_threads(threads)
            _saved.clear()


def single_blas_thread(function: F) -> F:
    """Run ``function`` with one BLAS thread, restoring the caller's setting after it (nesting is free)."""

    @functools.wraps(function)
    def limited(*args: Any, **kwargs: Any) -> Any:
        _enter()
        try:
            return function(*args, **kwargs)
        finally:
            _leave()

    return limited  # type: ignore[return-value]


def blas_threads() -> list[int]:
    """The thread count of each BLAS library numpy and scipy loaded (for tests and benchmarks)."""
    return [library.get_num_threads() for library in _blas_libraries()]


_cv_depth = 0
_cv_saved = 0


def single_opencv_thread(function: F) -> F:
    """Run ``function`` with one OpenCV thread, restoring the caller's setting after it (nesting is free)."""
    import cv2

    @functools.wraps(function)
    def limited(*args: Any, **kwargs: Any) -> Any:
        global _cv_depth, _cv_saved
        with _lock:
            if _cv_depth == 0:
                _cv_saved = cv2.getNumThreads()
                if _cv_saved != 1:
                    cv2.setNumThreads(1)
            _cv_depth += 1
        try:
            return function(*args, **kwargs)
        finally:
            with _lock:
                _cv_depth -= 1
                if _cv_depth == 0 and _cv_saved != 1:
                    cv2.setNumThreads(_cv_saved)

    return limited  # type: ignore[return-value]
