"""The published covariance is a promise: kept when the camera and markers files are not the truth (issue 26).

``bench/honesty.py``'s recordings of the test cabinet by a hand-held camera (12 s at 30 Hz, 0.3 px), the
camera off as a good checkerboard calibration is (no ``intrinsics_std`` in its file: the defaults apply)
and the rings placed with 1.5 mm errors (declared), through ``vvstrack track --detections``; pooled over
48 recordings, each a new noise and placement draw (one recording is one draw of the placement errors,
the same in all its frames). Then the outlier suite: nothing published, ``degraded`` included, is more
than 5 of its own std off.
"""

from __future__ import annotations

import pytest
from bench import honesty

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def figures() -> dict[str, honesty.CaseFigures]:
    return {f.case: f for f in honesty.honesty(seeds=48, frames=360, declare=True)}


def test_the_covariance_covers_calibration_and_placement_errors(figures: dict[str, honesty.CaseFigures]) -> None:
    exact = figures["exact"]
    for case, figure in figures.items():
        limit = 1.5 if case == "exact" else 2.0
        assert figure.worst_mean_z2[1] <= limit, (case, figure.mean_z2)
        assert figure.worst_beyond_3[1] <= 0.02, (case, figure.beyond_3)
        assert figure.ok_share >= 0.9 * exact.ok_share, (case, figure.ok_share)
    # with exact files, as accurate as before the model's errors entered (ad8dc9d: 1.38 mm on this bench)
    assert exact.position_rms_mm <= 1.05 * 1.38


def test_nothing_published_is_more_than_5_sigma_off_with_outliers() -> None:
    for declare in (False, True):
        for figure in honesty.outliers(frames=300, declare=declare, seeds=4):
            assert figure.beyond_5 == 0, (figure.case, figure.max_ratio)
            assert figure.rms_vs_clean <= 1.5, figure.case
