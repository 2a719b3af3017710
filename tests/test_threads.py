"""One BLAS thread inside the package's own solves, the caller's setting everywhere else."""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import vvstrack as vt
from vvstrack.threads import blas_threads, single_blas_thread


@pytest.fixture
def two_blas_threads():  # noqa: ANN201
    """The caller's setting during the test: two threads (as a default OpenBLAS on this machine has)."""
    with threadpool_limits(limits=2, user_api="blas"):
        if set(blas_threads()) != {2}:
            pytest.skip(f"the BLAS libraries here cannot run two threads: {blas_threads()}")
        yield


def test_a_limited_call_runs_one_thread_and_restores_the_callers(two_blas_threads: None) -> None:
    seen: list[list[int]] = []

    @single_blas_thread
    def inner() -> None:
        seen.append(blas_threads())

    @single_blas_thread
    def outer() -> None:
        inner()
        seen.append(blas_threads())  # still limited after the nested call returned
        raise RuntimeError("the setting comes back on errors too")

    with pytest.raises(RuntimeError):
        outer()
    assert seen == [[1] * len(seen[0])] * 2
    assert set(blas_threads()) == {2}


def test_naming_and_start_up_run_one_thread_and_leave_the_users_alone(
    two_blas_threads: None, printer: vt.ArticulatedModel, camera: vt.Camera, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A tracker's start-up (naming search, robust start) runs one BLAS thread; the user's numpy keeps two."""
    from vvstrack.estimate import estimator as estimator_module

    seen: list[list[int]] = []
    solve = estimator_module.solve_least_squares

    def recording(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        seen.append(blas_threads())
        return solve(*args, **kwargs)

    monkeypatch.setattr(estimator_module, "solve_least_squares", recording)
    from vvstrack.sim.scenario import oblique_view

    truth = camera.project(printer.marker_positions(oblique_view(printer)))
    tracker = vt.Tracker(printer, camera)
    result = tracker.process_detections(vt.detect.Detections.from_centres(truth), 0.0)
    assert result.state.status == "ok"
    assert seen and all(set(threads) == {1} for threads in seen)
    assert set(blas_threads()) == {2}
    np.linalg.svd(np.ones((300, 300)))  # the user's own numpy: runs with its own setting
    assert set(blas_threads()) == {2}


def test_the_detector_runs_one_opencv_thread_and_restores_the_callers(monkeypatch: pytest.MonkeyPatch) -> None:
    """Inside ``RingDetector.detect`` and ``track`` OpenCV runs one thread; the caller's setting comes back."""
    import cv2

    from vvstrack.data import load_printer
    from vvstrack.sim.scenario import oblique_view
    from vvstrack.sim.synthetic import model_rings, render_rings

    printer, camera = load_printer()
    image = render_rings(camera, model_rings(printer, oblique_view(printer)), rng=np.random.default_rng(0))
    seen: list[int] = []
    threshold = cv2.threshold

    def recording(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        seen.append(cv2.getNumThreads())
        return threshold(*args, **kwargs)

    monkeypatch.setattr(cv2, "threshold", recording)
    saved = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        detector = vt.Tracker(printer, camera).detector
        found = detector.detect(image, expected=6)
        detector.track(image, found)
        assert len(found) == 6 and seen and set(seen) == {1}
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(saved)
