"""Issue 24: small steps measured without the noise bias, and intervals that hold on persistent, noisy series.

The step sizes are checked on poses with known truth (steps of 1 to 47 nm under 0.9 nm of noise per
axis and frame); the long-run variance on AR(1)-plus-noise, AR(2) and bursty series, whose means
are known; the rest-pair check on poses whose standard errors are twice the scatter.
"""

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from test_uncertainty_coverage import NO_FITS  # the empty fits table the pose-level summaries take

from napari_mems_kin.config.parameters import Parameters
from napari_mems_kin.kinematics.hac import MIN_EFFECTIVE, MIN_TERMS, long_run, mean_estimate
from napari_mems_kin.kinematics.steps import steps_table, travel_direction
from napari_mems_kin.kinematics.uncertainties import summarize

NOISE_NM = 0.9
SETTINGS = Parameters(pixel_size_nm=100.0, frames_per_position=2, weighting="none")


def straight_poses(step_nm: float, n_positions: int, rng, fpp: int = 2, se_nm: float | None = None) -> pd.DataFrame:
    heading = rng.uniform(0, 2 * np.pi)
    position = np.repeat(np.arange(n_positions), fpp)
    xy = np.outer(position * step_nm, [np.cos(heading), np.sin(heading)]) + rng.normal(0, NOISE_NM, (len(position), 2))
    poses = pd.DataFrame(
        {
            "frame": np.arange(len(position)),
            "x_nm": xy[:, 0],
            "y_nm": xy[:, 1],
            "theta_urad": rng.normal(0, 50, len(position)),
        }
    )
    if se_nm is not None:
        poses["x_se_nm"] = poses["y_se_nm"] = se_nm
        poses["theta_se_urad"] = 50.0
    return poses


@pytest.mark.parametrize("step_nm", [1.0, 1.6, 47.0])
def test_the_step_along_the_path_is_unbiased_where_the_distance_is_not(step_nm):
    rng = np.random.default_rng(int(step_nm * 10))
    means, distances = [], []
    for _ in range(60):
        steps = steps_table(straight_poses(step_nm, 250, rng), 2, 0)
        rows = steps[steps["kind"] == "step"]
        means.append(rows["step_nm"].mean())
        distances.append(rows["distance_nm"].mean())
    se = np.std(means, ddof=1) / np.sqrt(len(means))
    assert abs(np.mean(means) - step_nm) < 3.5 * se
    if step_nm < 2:  # the magnitude reads the noise: 1.6 nm steps come out 2.2 nm
        assert np.mean(distances) - step_nm > 20 * se


def test_the_summary_s_step_statistics_use_the_step_along_the_path():
    rng = np.random.default_rng(3)
    poses = straight_poses(1.6, 250, rng, se_nm=NOISE_NM)
    steps = steps_table(poses, 2, 0)
    summary = summarize(NO_FITS, poses, steps, SETTINGS)
    moved = steps.loc[steps["kind"] == "step", "step_nm"]
    assert summary["step_mean_nm"] == pytest.approx(moved.mean())
    assert abs(summary["step_mean_nm"] - 1.6) < 3 * summary["step_mean_se_nm"]
    # the steps carry no scatter of their own: the actuator's SD is the noise's, removed
    assert summary["step_sd_nm"] == pytest.approx(np.sqrt(2) * NOISE_NM, rel=0.15)
    assert summary["step_sd_corrected_nm"] < 3 * summary["step_sd_se_nm"]
    assert summary["step_mean_dof"] > 1 and "AR(p)" in summary["statistics_method"]
    assert not summary["step_approximate"]  # 249 white steps
    short = summarize(NO_FITS, poses.iloc[:60], steps_table(poses.iloc[:60], 2, 0), SETTINGS)
    assert short["step_approximate"] and short["step_sd_approximate"] and short["curvature_approximate"]


def test_the_local_direction_follows_a_curved_path_and_leaves_the_pair_out():
    angle = np.linspace(0, np.pi / 2, 40)  # a quarter circle of radius 1000 nm, one frame a position
    xy = 1000 * np.column_stack([np.cos(angle), np.sin(angle)])
    position = np.arange(40)
    direction = travel_direction(position, xy, position[:-1], position[1:])
    chord = np.diff(xy, axis=0)
    chord /= np.hypot(*chord.T)[:, None]
    # 2.3 degrees a position (1000 rad/mm; the paper's path turns 2 rad/mm): the one-sided windows
    # at the ends lag by 11 degrees, the middle follows within 1
    agreement = np.einsum("ij,ij->i", direction, chord)
    assert agreement.min() > 0.975 and np.median(agreement) > 0.9998
    # a pair's own poses do not move its direction
    moved = xy.copy()
    moved[[10, 11]] += 50.0
    again = travel_direction(position, moved, position[:-1], position[1:])
    np.testing.assert_allclose(again[10], direction[10])


def arma_series(n: int, phi: float, noise: float, rng) -> np.ndarray:
    """AR(1) steps of SD 1 about 10 plus white noise of SD ``noise``."""
    innovations = rng.normal(0, np.sqrt(1 - phi**2), n + 200)
    s = np.zeros(n + 200)
    for k in range(1, n + 200):
        s[k] = phi * s[k - 1] + innovations[k]
    return 10 + s[200:] + noise * rng.normal(size=n)


def test_the_mean_s_interval_holds_for_persistent_steps_with_measurement_noise():
    """The issue's case: phi 0.9, noise 0.65 of the step SD, 500 steps; 72 % with AR(1) prewhitening."""
    rng = np.random.default_rng(5)
    covered = []
    for _ in range(300):
        y = arma_series(500, 0.9, 0.65, rng)
        estimate = mean_estimate(y)
        covered.append(abs(estimate.value - 10) <= stats.t.ppf(0.975, estimate.dof) * estimate.se)
    assert 0.90 <= np.mean(covered) <= 0.99


def test_a_white_series_keeps_its_variance_and_a_short_persistent_one_is_approximate():
    rng = np.random.default_rng(6)
    estimates = [mean_estimate(e) for e in rng.normal(size=(200, 400))]
    # never more information than terms, and on white noise about that much
    assert np.mean([m.n_effective / m.n for m in estimates]) == pytest.approx(1.0, abs=0.06)
    assert np.mean([m.se / m.naive_se for m in estimates]) == pytest.approx(1.0, abs=0.06)  # 4.5 % wide
    assert {long_run(e).model for e in rng.normal(size=(40, 400))} <= {"AR(p)", "ARMA(1,1)"}
    short = mean_estimate(arma_series(40, 0.9, 1.0, rng))  # looks white: 40 steps cannot show it
    assert short.approximate and short.n < MIN_TERMS
    persistent = mean_estimate(arma_series(400, 0.97, 0.0, rng))
    assert persistent.approximate and persistent.n_effective < MIN_EFFECTIVE
    assert not mean_estimate(rng.normal(size=400)).approximate


def _scipy_refinement(e: np.ndarray, i: int, j: int) -> tuple[float, float, float]:
    from scipy import optimize

    from napari_mems_kin.kinematics import hac

    def css(parameters, e):  # the objective as it was before it was compiled: one cell of the grid
        phi, theta = parameters
        if abs(phi) >= 0.995 or abs(theta) >= 0.995:
            return 1e300
        return float(hac._css_grid(e, np.array([phi]), np.array([theta]))[0, 0])

    simplex = hac._simplex(i, j)
    options = {"xatol": 1e-4, "fatol": 1e-12, "maxiter": 200, "initial_simplex": simplex}
    best = optimize.minimize(css, simplex[0], args=(e,), method="Nelder-Mead", options=options)
    return float(best.x[0]), float(best.x[1]), float(best.fun)


def test_the_compiled_arma_refinement_is_scipys_nelder_mead_to_the_bit():
    """The ARMA(1, 1) fit's Nelder-Mead, compiled (3x faster, a live update's largest statistic),
    gives SciPy's minimum bit for bit: persistent, anti-persistent and white series, near the
    stationarity edge (vertices of equal penalty: ties), integer-valued ones (ties of value),
    short and long; and SciPy's own result where it cannot repeat the order of a sort."""
    from napari_mems_kin.kinematics import hac

    rng = np.random.default_rng(11)
    compiled = 0
    for trial in range(400):
        n = int(rng.integers(8, 600))
        phi, theta = rng.uniform(-0.99, 0.999), rng.uniform(-0.99, 0.99)
        w = rng.normal(size=n + 1) * rng.choice([1e-3, 1.0, 1e3])
        e = np.empty(n)
        x = w[0]
        for t in range(n):
            x = phi * x + w[t + 1] - theta * w[t]
            e[t] = x
        if trial % 5 == 0:
            e = np.round(e)
        e = e - e.mean()
        surface = hac._css_grid(e, hac._ARMA_GRID, hac._ARMA_GRID)
        i, j = np.unravel_index(int(np.argmin(surface)), surface.shape)
        assert hac._refine(e, i, j) == _scipy_refinement(e, i, j), trial
        compiled += hac._nelder_mead_css(e, hac._simplex(i, j), 1e-4, 1e-12, 200, hac._STABLE_ON_THREE)[3]
    assert compiled == 400 if hac._STABLE_ON_THREE else compiled > 0
    # where NumPy's order of ties were not known, ties go to SciPy, and the result is still its
    e = np.round(rng.normal(size=50))
    e -= e.mean()
    assert not hac._nelder_mead_css(e, np.array([[0.99, 0.0], [0.999, 0.0], [0.9999, 0.0]]), 1e-4, 1e-12, 200, False)[3]


def test_standard_errors_twice_the_scatter_are_reported_as_clearly_as_too_small_ones():
    rng = np.random.default_rng(7)
    poses = straight_poses(5.0, 200, rng, se_nm=2 * NOISE_NM)
    steps = steps_table(poses, 2, 0)
    verdict = summarize(NO_FITS, poses, steps, SETTINGS)["rest_pair_consistency"]
    assert "below the localization error" in verdict and "overstate" in verdict
    poses[["x_se_nm", "y_se_nm"]] = NOISE_NM / 2
    verdict = summarize(NO_FITS, poses, steps, SETTINGS)["rest_pair_consistency"]
    assert "exceeds the localization error" in verdict
    poses[["x_se_nm", "y_se_nm"]] = NOISE_NM
    assert summarize(NO_FITS, poses, steps, SETTINGS)["rest_pair_consistency"].startswith("consistent")
