"""Stage stability (``stability.py``) and its table-level simulator, by Monte Carlo with real numbers.

The stage of a still bead sample is registered as a device would be (``registration.device_poses``
with every bead a device particle, ``particle`` the true bead id: the linking is not under test),
and its drift, jitter and Allan deviation are checked against the simulated truth.
"""

from __future__ import annotations

import io
import json
import math

import allantools
import numpy as np
import pandas as pd
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.lib.stride_tricks import sliding_window_view

from napari_mems_kin.kinematics import registration
from napari_mems_kin.kinematics.stability import (
    STAGE_COLUMNS,
    allan_deviation,
    allan_variance_model,
    drift_rate,
    jitter,
    stability_summary,
    stage_table,
)
from napari_mems_kin.localization.schema import EXTRA_COLUMNS, LOCALIZATION_COLUMNS
from napari_mems_kin.results.figures import draw_allan_deviation, draw_stage_drift, draw_stage_path
from napari_mems_kin.simulation.parameters import simulation_parameters
from napari_mems_kin.simulation.simulator import simulate_truth
from napari_mems_kin.simulation.stability import simulate_stability_table

N_FRAMES = 240
CONFIDENCE = 0.683
#: The Monte Carlo stage: 1 nm white jitter, a 0.3 nm/frame random walk and a drift, 20 unequal beads.
STAGE = {"jitter_nm": 1.0, "random_walk_nm": 0.3, "drift_nm_per_frame": (0.05, -0.03)}
N_SEEDS = 200


def _registered(seed: int, n_frames: int = N_FRAMES, **options) -> tuple[pd.DataFrame, pd.DataFrame]:
    table, truth = simulate_stability_table(n_frames=n_frames, seed=seed, **options)
    table["particle"] = table["bead"]
    table["role"] = "device"
    poses, _ = registration.device_poses(table, np.arange(n_frames), [])
    return stage_table(poses), truth


def _binomial_tolerance(n: int, p: float = CONFIDENCE, z: float = 3.0) -> float:
    return z * math.sqrt(p * (1 - p) / n)


@pytest.fixture(scope="module")
def monte_carlo() -> dict:
    """Allan and drift coverage over :data:`N_SEEDS` registered stages (computed once)."""
    allan_hits: dict[tuple[str, int], list[bool]] = {}
    drift_hits, hac_hits = [], []
    for seed in range(N_SEEDS):
        stage, _ = _registered(seed, **STAGE)
        for axis, d in zip("xy", STAGE["drift_nm_per_frame"]):
            # the white part: the stage's jitter and its measurement noise (the poses' propagated SE)
            white = math.sqrt(STAGE["jitter_nm"] ** 2 + float(np.mean(stage[f"{axis}_se_nm"] ** 2)))
            for entry in allan_deviation(stage, confidence=CONFIDENCE):
                true = math.sqrt(allan_variance_model(entry["tau_frames"], white, STAGE["random_walk_nm"], d))
                allan_hits.setdefault((axis, entry["tau_frames"]), []).append(
                    entry[f"{axis}_low_nm"] <= true <= entry[f"{axis}_high_nm"]
                )
        rate = drift_rate(stage)
        for axis, d in zip("xy", STAGE["drift_nm_per_frame"]):
            drift_hits.append(abs(rate[f"{axis}_nm_per_frame"] - d) <= rate[f"{axis}_se_nm_per_frame"])
            hac_hits.append(abs(rate[f"{axis}_nm_per_frame"] - d) <= rate[f"{axis}_hac_se_nm_per_frame"])
    return {"allan": allan_hits, "drift": drift_hits, "hac": hac_hits}


# ---------------------------------------------------------------------------------------------
# The simulators
# ---------------------------------------------------------------------------------------------


def test_simulated_table_is_a_localization_table_with_its_flaws():
    n_beads, n_frames = 20, 200
    clean, truth = simulate_stability_table(n_beads=n_beads, n_frames=n_frames, seed=3, **STAGE)
    assert list(clean.columns) == LOCALIZATION_COLUMNS + EXTRA_COLUMNS + ["bead"]
    assert len(clean) == n_beads * n_frames and (clean["status"] == "converged").all()
    assert clean["frame"].min() == 0 and clean["frame"].max() == n_frames - 1
    assert list(truth.columns) == ["frame", "x_nm", "y_nm"] and (truth.loc[0, ["x_nm", "y_nm"]] == 0).all()
    assert clean["precision_nm"].nunique() == n_beads  # unequal beads
    np.testing.assert_array_equal(clean["x_se_nm"], clean["precision_nm"])
    for name in ("roi_x0", "roi_y0", "roi_x1", "roi_y1"):
        assert clean[name].dtype == np.int64
    assert ((clean["x_px"] >= clean["roi_x0"] - 0.5) & (clean["x_px"] <= clean["roi_x1"] - 0.5)).all()
    # each bead follows the stage: its position less the truth is the bead's place plus its noise
    moved = clean.merge(truth, on="frame", suffixes=("", "_stage"))
    still = moved["x_nm"] - moved["x_nm_stage"]
    spread = still.groupby(moved["bead"]).std() / clean.groupby("bead")["precision_nm"].first()
    assert 0.8 < spread.median() < 1.2

    flawed, _ = simulate_stability_table(
        n_beads=n_beads,
        n_frames=n_frames,
        seed=3,
        drop_fraction=0.1,
        spurious_fraction=0.05,
        blink=0.02,
        blink_off_frames=4,
    )
    real = flawed[flawed["bead"] >= 0]
    spurious = flawed[flawed["bead"] < 0]
    blink_kept = (1 - 0.02 * 4 / (1 + 0.02 * 4)) * 0.9  # on share of a two-state cycle, then the drops
    assert abs(len(real) / (n_beads * n_frames) - blink_kept) < 0.03
    assert abs(len(spurious) / len(real) - 0.05) < 0.005
    gaps = real.groupby("bead")["frame"].apply(lambda f: np.diff(np.sort(f.to_numpy())).max())
    assert (gaps >= 5).any()  # off for 4 frames at least once


def test_image_simulator_makes_a_still_sample():
    """The image simulator needs no extension: zero steps, no rocking, one frame per position."""
    params = simulation_parameters(
        "small",
        step_mean_nm=0.0,
        step_sd_nm=0.0,
        curvature_rad_per_mm=0.0,
        device_rocking_urad=0.0,
        rotation_walk_urad=0.0,
        frames_per_position=1,
        n_positions=40,
        jitter_nm=1.0,
        drift_nm_per_frame=(0.1, 0.0),
    )
    poses = simulate_truth(params).poses
    assert poses["x_nm"].nunique() == 1 and poses["y_nm"].nunique() == 1 and (poses["theta_urad"] == 0).all()
    np.testing.assert_allclose(poses["observed_x_nm"] - poses["x_nm"], poses["camera_dx_nm"], atol=1e-6)
    slope = np.polyfit(poses["frame"], poses["camera_dx_nm"], 1)[0]
    assert abs(slope - 0.1) < 0.05


# ---------------------------------------------------------------------------------------------
# The stage's trajectory against the truth
# ---------------------------------------------------------------------------------------------


def test_stage_trajectory_is_within_its_propagated_uncertainty():
    """Over 100 seeds with missing, spurious and blinking detections, |estimate - truth| (both from
    their first frame) falls within 1 SE (the frame's and the first frame's in quadrature) in
    68 % of frames and axes, and chi^2 per degree of freedom is 1. (Every frame of a seed shares
    the first frame's error, so the seeds, not the frames, set the tolerance: 0.907 to 1.01 were
    measured over sets of 100 to 120 seeds.)"""
    z = []
    for seed in range(100):
        stage, truth = _registered(seed, drop_fraction=0.1, spurious_fraction=0.05, blink=0.02, **STAGE)
        assert list(stage.columns) == STAGE_COLUMNS
        assert stage.loc[0, "x_nm"] == 0 and stage.loc[0, "y_nm"] == 0
        for axis in "xy":
            se = np.sqrt(stage[f"{axis}_se_nm"] ** 2 + stage.loc[0, f"{axis}_se_nm"] ** 2)
            z.append(((stage[f"{axis}_nm"] - truth[f"{axis}_nm"]) / se).to_numpy()[1:])
    z = np.concatenate(z)
    within = float(np.mean(np.abs(z) <= 1))
    chi2 = float(np.mean(z**2))
    print(f"stage within 1 SE: {within:.3f}; chi2/dof {chi2:.3f} ({len(z)} frame-axes)")
    assert abs(within - CONFIDENCE) < 0.03
    assert abs(chi2 - 1) < 0.1


# ---------------------------------------------------------------------------------------------
# Allan deviation
# ---------------------------------------------------------------------------------------------


def _brute_allan_variance(x: np.ndarray, m: int) -> np.ndarray:
    """Half the mean square difference of adjacent m-frame averages, from the definition,
    per realization (rows of ``x``)."""
    means = sliding_window_view(x, m, axis=1).mean(axis=2)  # means[:, n] = mean(x[:, n:n+m])
    return 0.5 * np.mean((means[:, m:] - means[:, :-m]) ** 2, axis=1)


def test_allan_variance_formula_by_brute_force():
    """sigma^2(tau) = w^2 / tau + q (2 tau^2 + 1) / (6 tau) + d^2 tau^2 / 2 for white noise w,
    random-walk increments of variance q and drift d per frame: the Monte Carlo mean of the
    overlapping estimator over 4000 realizations agrees within 4 of its standard errors at every
    octave tau, and no other simple form (q tau / 3, the continuous-time walk) would."""
    rng = np.random.default_rng(7)
    n, realizations, w, sqrt_q, d = 256, 4000, 1.5, 0.4, 0.05
    t = np.arange(n)
    x = d * t + np.cumsum(rng.normal(0, sqrt_q, (realizations, n)), axis=1) + rng.normal(0, w, (realizations, n))
    for m in (1, 2, 4, 8, 16, 32, 64):
        estimates = _brute_allan_variance(x, m)
        mean, se = estimates.mean(), estimates.std(ddof=1) / math.sqrt(realizations)
        model = float(allan_variance_model(m, w, sqrt_q, d))
        assert abs(mean - model) < 4 * se, (m, mean, model, se)
        if m <= 2:  # the discrete walk's +1 / (6 tau) matters at short tau: q tau / 3 would miss
            assert abs(mean - (w**2 / m + sqrt_q**2 * m / 3 + d**2 * m**2 / 2)) > 4 * se


def test_gap_free_allan_deviation_is_allantools_oadev():
    stage, _ = _registered(11, **STAGE)
    allan = allan_deviation(stage, frame_interval_s=0.5)
    assert [entry["tau_frames"] for entry in allan] == [2**k for k in range(len(allan))]
    assert len(allan) >= 5 and all(entry["x_edf"] >= 3 for entry in allan)
    for axis in "xy":
        taus = np.array([entry["tau_frames"] for entry in allan], np.float64)
        _, reference, _, _ = allantools.oadev(stage[f"{axis}_nm"].to_numpy(), rate=1.0, data_type="freq", taus=taus)
        np.testing.assert_allclose([entry[f"{axis}_nm"] for entry in allan], reference, rtol=1e-10)
    assert allan[1]["tau_s"] == 1.0 and allan[0]["n"] == N_FRAMES - 1
    assert all(entry["x_low_nm"] < entry["x_nm"] < entry["x_high_nm"] for entry in allan)


def test_allan_deviation_covers_the_analytic_one_at_each_tau(monte_carlo):
    """The analytic Allan deviation (white part = jitter and measurement noise) lies within the
    68.3 % interval in the nominal share of 200 seeds at every tau (3 binomial SDs)."""
    coverage = {key: (float(np.mean(hits)), len(hits)) for key, hits in sorted(monte_carlo["allan"].items())}
    print("Allan coverage (axis, tau): share of seeds, seeds:", coverage)
    assert {tau for _, tau in coverage} >= {1, 2, 4, 8, 16, 32}
    for (axis, tau), (share, n) in coverage.items():
        if n >= 100:
            assert abs(share - CONFIDENCE) <= _binomial_tolerance(n), (axis, tau, share, n)


def test_allan_deviation_with_missing_frames():
    """NaN poses are skipped, not interpolated: fewer terms, the same deviation within its interval."""
    stage, _ = _registered(5, **STAGE)
    holed = stage.copy()
    holed.loc[np.random.default_rng(0).choice(N_FRAMES, 12, replace=False), ["x_nm", "y_nm"]] = np.nan
    full, gappy = allan_deviation(stage), allan_deviation(holed)
    assert len(gappy) >= 4
    for a, b in zip(full, gappy):
        assert b["n"] < a["n"]
        assert b["x_low_nm"] <= a["x_nm"] <= b["x_high_nm"] or abs(b["x_nm"] / a["x_nm"] - 1) < 0.1


# ---------------------------------------------------------------------------------------------
# Drift and jitter
# ---------------------------------------------------------------------------------------------


def test_drift_rate_is_covered_by_its_standard_error(monte_carlo):
    share = float(np.mean(monte_carlo["drift"]))
    hac = float(np.mean(monte_carlo["hac"]))
    n = len(monte_carlo["drift"])
    print(f"drift within 1 SE: {share:.3f} of {n} seed-axes; HAC SE alone: {hac:.3f}")
    assert abs(share - CONFIDENCE) <= _binomial_tolerance(n)
    assert hac < 0.4  # why the HAC SE is not the one used: a random walk's residuals are not stationary


def test_drift_rate_units_and_net_displacement():
    stage, truth = _registered(2, drift_nm_per_frame=(0.2, -0.1), jitter_nm=0.5)
    rate = drift_rate(stage, frame_interval_s=2.0)
    assert abs(rate["x_nm_per_frame"] - 0.2) < 3 * rate["x_se_nm_per_frame"]
    assert rate["x_nm_per_min"] == pytest.approx(rate["x_nm_per_frame"] * 30)
    assert rate["nm_per_frame"] == pytest.approx(math.hypot(rate["x_nm_per_frame"], rate["y_nm_per_frame"]))
    assert rate["net_x_nm"] == pytest.approx(stage["x_nm"].iloc[-1])
    assert drift_rate(stage)["x_nm_per_min"] is None


def test_jitter_against_precision():
    """A still stage jitters by its measurement noise alone; a jittering one by both in quadrature."""
    still, _ = _registered(4, drift_nm_per_frame=(0.05, 0.02))
    quiet = jitter(still)
    assert quiet["x_nm"] == pytest.approx(quiet["precision_x_nm"], rel=0.15)
    assert quiet["nm"] == pytest.approx(quiet["precision_nm"], rel=0.15)
    shaking, _ = _registered(4, drift_nm_per_frame=(0.05, 0.02), jitter_nm=2.0, random_walk_nm=0.05)
    loud = jitter(shaking)
    assert loud["x_nm"] == pytest.approx(math.hypot(2.0, loud["precision_x_nm"]), rel=0.12)
    assert loud["y_nm"] == pytest.approx(math.hypot(2.0, loud["precision_y_nm"]), rel=0.12)


# ---------------------------------------------------------------------------------------------
# The summary, robustness and the figures
# ---------------------------------------------------------------------------------------------

SUMMARY_KEYS = {
    "stage_n_frames",
    "stage_drift_x_nm_per_frame",
    "stage_drift_y_nm_per_frame",
    "stage_drift_nm_per_frame",
    "stage_drift_x_se_nm_per_frame",
    "stage_drift_y_se_nm_per_frame",
    "stage_drift_se_nm_per_frame",
    "stage_drift_x_nm_per_min",
    "stage_drift_y_nm_per_min",
    "stage_drift_nm_per_min",
    "stage_net_drift_nm",
    "stage_jitter_x_nm",
    "stage_jitter_y_nm",
    "stage_jitter_nm",
    "stage_precision_nm",
    "stage_allan_deviation",
    "frame_interval_s",
}


def test_summary_is_flat_and_json_able():
    stage, _ = _registered(8, **STAGE)
    summary = stability_summary(stage, frame_interval_s=0.5)
    assert SUMMARY_KEYS <= set(summary)
    assert summary["stage_n_frames"] == N_FRAMES and summary["frame_interval_s"] == 0.5
    assert summary["stage_drift_x_nm_per_min"] == pytest.approx(summary["stage_drift_x_nm_per_frame"] * 120)
    assert all(not isinstance(value, (dict, np.ndarray)) for value in summary.values())
    json.dumps(summary, allow_nan=True)
    without = stability_summary(stage)
    assert without["stage_drift_nm_per_min"] is None and without["stage_allan_deviation"][0]["tau_s"] is None


@pytest.mark.parametrize("n_poses", [0, 1, 3])
def test_too_few_poses_give_nans_not_errors(n_poses):
    stage, _ = _registered(1, n_frames=10, **STAGE)
    stage.loc[n_poses:, ["x_nm", "y_nm", "x_se_nm", "y_se_nm"]] = np.nan
    summary = stability_summary(stage, frame_interval_s=1.0)
    assert summary["stage_n_frames"] == n_poses and summary["stage_allan_deviation"] == []
    for key in (
        "stage_drift_nm_per_frame",
        "stage_drift_x_nm_per_min",
        "stage_jitter_nm",
        "stage_drift_se_nm_per_frame",
    ):
        assert math.isnan(summary[key]), key
    json.dumps(summary, allow_nan=True)


def test_stage_table_starts_at_the_first_pose_and_keeps_gaps():
    stage, _ = _registered(1, n_frames=30, **STAGE)
    poses = stage.copy()
    poses.loc[:2, ["x_nm", "y_nm"]] = np.nan
    poses["x_nm"] += 5000.0
    again = stage_table(poses.sample(frac=1, random_state=0))  # order does not matter
    assert again["frame"].tolist() == list(range(30))
    assert again.loc[:2, "x_nm"].isna().all() and again.loc[3, "x_nm"] == 0 and again.loc[3, "y_nm"] == 0
    np.testing.assert_allclose(again.loc[3:, "x_nm"], stage.loc[3:, "x_nm"] - stage.loc[3, "x_nm"], atol=1e-9)
    summary = stability_summary(again)
    assert summary["stage_n_frames"] == 27 and np.isfinite(summary["stage_drift_nm_per_frame"])


@pytest.mark.parametrize("interval", [None, 0.5])
def test_figures_draw_on_agg(interval):
    stage, _ = _registered(6, **STAGE)
    stage.loc[[10, 11, 50], ["x_nm", "y_nm"]] = np.nan
    figure = Figure(figsize=(12, 4))
    FigureCanvasAgg(figure)
    drift_axes, path_axes, allan_axes = figure.subplots(1, 3)
    draw_stage_drift(drift_axes, stage, interval)
    points = draw_stage_path(path_axes, stage)
    figure.colorbar(points, ax=path_axes, label="frame")
    draw_allan_deviation(allan_axes, allan_deviation(stage, interval))
    assert allan_axes.get_xscale() == "log" and allan_axes.get_yscale() == "log"
    assert "nm" in drift_axes.get_ylabel() and "nm" in allan_axes.get_ylabel()
    assert len(allan_axes.get_legend().get_texts()) == 4
    empty = Figure()
    FigureCanvasAgg(empty)
    draw_allan_deviation(empty.add_subplot(), [])
    for drawn in (figure, empty):
        buffer = io.BytesIO()
        drawn.savefig(buffer, format="png")
        assert buffer.getvalue()[:4] == b"\x89PNG"


def test_degenerate_stages():
    """An empty poses table, poses without standard errors and an axis without any scatter."""
    empty = stage_table(pd.DataFrame({name: pd.Series(dtype=float) for name in STAGE_COLUMNS}))
    summary = stability_summary(empty, frame_interval_s=1.0)
    assert summary["stage_n_frames"] == 0 and summary["stage_allan_deviation"] == []
    bare = stage_table(
        pd.DataFrame(
            {"frame": np.arange(60), "x_nm": np.random.default_rng(1).normal(0, 1, 60), "y_nm": 3.0, "n_particles": 5}
        )
    )
    assert list(bare.columns) == STAGE_COLUMNS and bare["n_particles"].dtype == np.int64
    summary = stability_summary(bare)
    assert math.isnan(summary["stage_precision_nm"]) and np.isfinite(summary["stage_jitter_x_nm"])
    assert summary["stage_jitter_y_nm"] == pytest.approx(0, abs=1e-9)
    allan = summary["stage_allan_deviation"]
    assert allan and all(entry["y_nm"] == 0 and entry["x_nm"] > 0 for entry in allan)
    figure = Figure()
    FigureCanvasAgg(figure)
    for stage in (empty, bare):
        drift_axes, path_axes = figure.subplots(1, 2)
        draw_stage_drift(drift_axes, stage)
        draw_stage_path(path_axes, stage)
        figure.savefig(io.BytesIO(), format="png")
        figure.clear()
