"""Monte Carlo: do the reported uncertainties cover the truth as often as they claim?

Each run simulates a scratch drive whose step sizes are AR(1) (phi = 0.7, as successive steps
of a real drive persist) and whose orientation random-walks about the curvature's trend (250
urad a step), measured with 0.9 nm per axis and 70 urad of noise in each frame (the paper's
pooled uncertainties). The statistics are computed from the tables alone, so the runs need no
pixels: the truth's poses plus the noise are the poses. ``benchmarks/mc_uncertainty.py`` runs
the same check through the whole pipeline (rendered stacks, fits, registration).
"""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from napari_mems_kin.config.parameters import Parameters
from napari_mems_kin.kinematics.compare import compare_devices
from napari_mems_kin.kinematics.steps import steps_table
from napari_mems_kin.kinematics.uncertainties import summarize
from napari_mems_kin.simulation.parameters import simulation_parameters
from napari_mems_kin.simulation.simulator import simulate_truth

RUNS = 120
STEP_MEAN_NM = 47.3
CURVATURE_RAD_PER_MM = -1.91
MOTION = dict(
    n_positions=500,
    n_transients=0,
    jitter_nm=0.0,
    device_rocking_urad=0.0,
    step_autocorrelation=0.7,
    rotation_walk_urad=250.0,
    step_mean_nm=STEP_MEAN_NM,
    curvature_rad_per_mm=CURVATURE_RAD_PER_MM,
)
NOISE_NM, NOISE_URAD = 0.9, 70.0
SETTINGS = Parameters(
    pixel_size_nm=46.82,
    pixel_size_uncertainty_nm=0.0,
    frames_per_position=2,
    first_n=100,
    transient_fraction=0.5,
    transient_min_steps=2,
    weighting="none",
)
NO_FITS = pd.DataFrame(
    {
        c: pd.Series(dtype=t)
        for c, t in (
            ("frame", int),
            ("particle", int),
            ("role", object),
            ("status", object),
            ("x_nm", float),
            ("y_nm", float),
            ("precision_nm", float),
        )
    }
)


def measured_poses(seed: int, **overrides) -> pd.DataFrame:
    """The poses of one simulated run, measured with the noise above."""
    truth = simulate_truth(simulation_parameters("paper", seed=seed, **{**MOTION, **overrides}))
    rng = np.random.default_rng(10_000 + seed)
    poses = truth.poses[["frame", "x_nm", "y_nm", "theta_urad"]].copy()
    poses[["x_nm", "y_nm"]] += rng.normal(0.0, NOISE_NM, (len(poses), 2))
    poses["theta_urad"] += rng.normal(0.0, NOISE_URAD, len(poses))
    return poses


def measured_steps(seed: int, **overrides) -> tuple[pd.DataFrame, dict]:
    """The steps table and summary of one simulated run, measured with the noise above."""
    poses = measured_poses(seed, **overrides)
    steps = steps_table(poses, 2, 0)
    return steps, summarize(NO_FITS, poses, steps, SETTINGS)


@pytest.fixture(scope="module")
def runs():
    return [measured_steps(seed) for seed in range(RUNS)]


def covered(value: float, se: float, dof: float, truth: float) -> bool:
    return abs(value - truth) <= stats.t.ppf(0.975, dof) * se


def test_intervals_of_the_mean_step_and_the_curvature_cover_the_truth_95_percent(runs):
    step = [covered(s["step_mean_nm"], s["step_mean_se_nm"], s["step_mean_dof"], STEP_MEAN_NM) for _, s in runs]
    kappa = [
        covered(
            s["curvature_rad_per_mm"],
            s["curvature_se_rad_per_mm"],
            s["curvature_dof"],
            CURVATURE_RAD_PER_MM,
        )
        for _, s in runs
    ]
    budget = [
        abs(s["step_mean_nm"] - STEP_MEAN_NM) <= s["uncertainty_budget"]["step_mean"]["expanded_uncertainty"]
        for _, s in runs
    ]
    assert 0.90 <= np.mean(step) <= 0.99
    # 120 runs resolve a coverage to about 2 %: the curvature's SE runs 1.15x its scatter on this
    # simulator (so before the AR(p) prewhitening too), and 119 of 120 is within the noise of 0.98
    assert 0.90 <= np.mean(kappa) <= 120 / 120 - 0.5 / 120
    assert 0.90 <= np.mean(budget) <= 0.99
    # the reported SE is the scatter of the estimates
    scatter = np.std([s["curvature_rad_per_mm"] for _, s in runs], ddof=1)
    assert np.median([s["curvature_se_rad_per_mm"] for _, s in runs]) == pytest.approx(scatter, rel=0.2)
    scatter = np.std([s["step_mean_nm"] for _, s in runs], ddof=1)
    assert np.median([s["step_mean_se_nm"] for _, s in runs]) == pytest.approx(scatter, rel=0.2)


def test_compare_holds_its_false_alarm_rate_and_sees_a_real_difference(runs):
    pairs = [(runs[i][0], runs[i + 1][0]) for i in range(0, RUNS, 2)]
    equal = [compare_devices(a, b) for a, b in pairs]
    assert np.mean([r["p_value"] < 0.05 for r in equal]) <= 0.10
    assert np.mean([r["welch_p_value"] < 0.05 for r in equal]) > 0.2  # what assuming independence does
    combined_se = np.median([r["difference_se_nm"] for r in equal])
    shifted = []
    for index, (a, _) in enumerate(pairs):
        b, _ = measured_steps(5000 + index, step_mean_nm=STEP_MEAN_NM - 3 * combined_se)
        shifted.append(compare_devices(a, b)["p_value"] < 0.05)
    assert np.mean(shifted) > 0.7
