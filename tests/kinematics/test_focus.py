"""Focus drift from the fitted PSF width (issue 27): the trend's standard error by Monte Carlo, the
message's false-call rate on stacks without drift and its power on a widening PSF, and the numbers,
the message and the figure of a simulated run whose PSF widens from 160 to 215 nm."""

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin import analyze, simulate
from napari_mems_kin.kinematics.focus import focus_summary, psf_width_series
from napari_mems_kin.kinematics.hac import slope_estimate


def _ar1(rng, n: int, phi: float, sd: float) -> np.ndarray:
    noise = rng.normal(0, sd * np.sqrt(1 - phi**2), n)
    out = np.empty(n)
    out[0] = rng.normal(0, sd)
    for i in range(1, n):
        out[i] = phi * out[i - 1] + noise[i]
    return out


def test_the_slope_standard_error_holds_on_autocorrelated_noise():
    rng = np.random.default_rng(11)
    z = []
    t = np.arange(300.0)
    for _ in range(300):
        y = 0.02 * t + _ar1(rng, len(t), 0.6, 1.0)
        estimate = slope_estimate(t, y)
        z.append((estimate.value - 0.02) / estimate.se)
    assert 0.85 < np.std(z) < 1.2  # the independent-residuals SE would give 2.0 here
    assert abs(np.mean(z)) < 0.2


def _fits(rng, n_frames: int = 300, widening: float = 0.0, wobble_nm: float = 0.3) -> pd.DataFrame:
    """A localization table of 10 unequal particles (PSF sigma 150 to 175 nm), each fit's sigma
    scattered by 0.5 nm, a focus that breathes (AR(1), no trend) and a widening over the run."""
    frames = np.arange(n_frames)
    own = np.linspace(150, 175, 10)
    focus = _ar1(rng, n_frames, 0.7, wobble_nm) + widening * own.mean() * frames / (n_frames - 1)
    sigma = own[None, :] + focus[:, None] + rng.normal(0, 0.5, (n_frames, 10))
    se = 0.004 * sigma
    return pd.DataFrame(
        {
            "frame": np.repeat(frames, 10),
            "sigma_nm": sigma.ravel(),
            "x_se_nm": se.ravel(),
            "y_se_nm": se.ravel(),
            "status": "converged",
            "role": "device",
        }
    )


def test_no_message_without_drift_and_always_one_when_the_psf_widens_by_a_fifth():
    rng = np.random.default_rng(5)
    still = [focus_summary(_fits(rng)) for _ in range(400)]
    messages = sum(s["psf_widens"] for s in still)
    significant = sum(s["psf_sigma_trend_p_value"] < 0.01 for s in still)
    assert messages <= 4  # <= 1 % of 400 (the test alone, without the least widening, below)
    assert significant <= 10  # the test at its 1 % level (MC: 4 expected)
    widening = [focus_summary(_fits(rng, widening=0.2)) for _ in range(50)]
    assert all(s["psf_widens"] for s in widening)
    assert np.median([s["psf_widening"] for s in widening]) == pytest.approx(0.2, abs=0.01)
    small = [focus_summary(_fits(rng, widening=0.01, wobble_nm=0.0)) for _ in range(20)]
    assert not any(s["psf_widens"] for s in small)  # clear but under MIN_WIDENING: numbers, no message
    assert all(s["psf_sigma_trend_p_value"] < 0.01 for s in small)


def test_a_run_whose_psf_widens_says_so_with_the_precision_lost(tmp_path):
    stack, truth = simulate("small", n_positions=150, sigma_trend_nm_per_frame=55 / 299, seed=21)
    result = analyze(stack, pixel_size_nm=46.82, camera_offset_adu=0, camera_gain_adu_per_photon=1)
    s = result.summary
    assert s["psf_sigma_start_nm"] == pytest.approx(160, rel=0.02)
    assert s["psf_sigma_end_nm"] == pytest.approx(215, rel=0.02)
    assert s["psf_sigma_trend_nm_per_frame"] == pytest.approx(55 / 299, rel=0.03)
    assert s["psf_widens"] and s["fit_se_end_nm"] > 1.15 * s["fit_se_start_nm"]
    (message,) = [m for m in result.messages if m.startswith("focus drifts")]
    assert "161 to 215 nm" in message or "160 to 215 nm" in message
    result.save(tmp_path / "out")
    assert (tmp_path / "out" / "figures" / "psf_width.png").stat().st_size > 1000
    series = psf_width_series(result.localizations)
    assert len(series) == len(stack) and series["device_sigma_nm"].iloc[-10:].min() > 205
    still_stack, _ = simulate("small", n_positions=150, seed=21)
    still = analyze(still_stack, pixel_size_nm=46.82, camera_offset_adu=0, camera_gain_adu_per_photon=1)
    assert not still.summary["psf_widens"] and not [m for m in still.messages if m.startswith("focus")]
    assert abs(still.summary["psf_widening"]) < 0.005
