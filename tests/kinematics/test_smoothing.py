"""The compiled GCV smoothing spline against SciPy's ``make_smoothing_spline``, which it replaces."""

import numpy as np
import pytest
from scipy.interpolate import make_smoothing_spline

from napari_mems_kin.kinematics.smoothing import smoothing_spline_fit


def _series(n: int, gaps: bool, seed: int):
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=float)
    if gaps:  # frames missing at random, as poses of frames without fits
        t = np.sort(rng.choice(np.arange(3 * n), n, replace=False)).astype(float)
    y = 0.002 * t + 3 * np.sin(t / 40) + np.cumsum(rng.normal(0, 0.2, n)) + rng.normal(0, 1.0, n)
    return t, y


@pytest.mark.parametrize(("n", "gaps", "seed"), [(5, False, 0), (60, False, 1), (400, True, 2), (1500, False, 3)])
def test_same_spline_as_scipy_at_the_same_smoothing_and_the_same_choice(n, gaps, seed):
    t, y = _series(n, gaps, seed)
    ours, lam = smoothing_spline_fit(t, y)
    np.testing.assert_allclose(ours, make_smoothing_spline(t, y, lam=lam)(t), rtol=0, atol=1e-9)
    # SciPy's own GCV search lands on the same smoothing, to its tolerance: the residuals agree
    theirs = make_smoothing_spline(t, y)(t)
    np.testing.assert_allclose(np.sqrt(np.mean((y - ours) ** 2)), np.sqrt(np.mean((y - theirs) ** 2)), rtol=1e-5)


def test_a_straight_line_is_followed_exactly():
    t = np.arange(30.0)
    values, _ = smoothing_spline_fit(t, 2.0 * t - 7.0)
    np.testing.assert_allclose(values, 2.0 * t - 7.0, atol=1e-9)


@pytest.mark.parametrize(
    "t, y",
    [
        (np.arange(4.0), np.zeros(4)),
        (np.array([0.0, 1, 1, 2, 3, 4]), np.zeros(6)),
        (np.array([0.0, 2, 1, 3, 4, 5]), np.zeros(6)),
        (np.array([0.0, 1, np.nan, 3, 4, 5, 6]), np.zeros(7)),
        (np.arange(7.0), np.array([0.0, 1, 2, np.inf, 4, 5, 6])),
    ],
    ids=["short", "tie", "order", "nan_t", "inf_y"],
)
def test_refuses_what_is_not_a_series(t, y):
    with pytest.raises(ValueError, match="strictly increasing"):
        smoothing_spline_fit(t, y)


def test_the_hat_matrix_trace_is_the_dense_one():
    """The trace from the inverse's bands against the dense hat matrix, on gaps of 1 to 50 frames."""
    from napari_mems_kin.kinematics.smoothing import _bands, _solve

    rng = np.random.default_rng(5)
    t = np.cumsum(rng.choice([1.0, 1.0, 2.0, 50.0], 40))
    bands = _bands(t)
    for lam in (0.01, 3.0, 400.0):
        columns = [_solve(lam, np.eye(len(t))[k], *bands, False)[0] for k in range(len(t))]
        dense = np.trace(np.column_stack(columns))
        assert _solve(lam, np.zeros(len(t)), *bands, True)[1] == pytest.approx(dense, rel=1e-9)
