"""The pipeline end to end against the simulator's truth: registration, steps, uncertainties."""

import json

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin import analyze, localization_precision, simulate
from napari_mems_kin.cli import main
from napari_mems_kin.config.parameters import RECORDED_KEYS, Parameters
from napari_mems_kin.kinematics.registration import POSE_COLUMNS
from napari_mems_kin.kinematics.steps import STEP_COLUMNS
from napari_mems_kin.kinematics.uncertainties import summarize
from napari_mems_kin.localization.schema import RESULT_LOCALIZATION_COLUMNS

PIXEL_NM = 46.82
SIGMA_LOC = localization_precision(160.0, PIXEL_NM, 257000.0, 15.0)
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)


def step_errors(result, truth):
    """Recovered minus true step displacements (dx, dy nm) and rotations (urad), steps only."""
    ours = result.steps.set_index("interval")
    true = truth.steps.set_index("interval")
    step = true["kind"] == "step"
    assert (ours.loc[step.index, "kind"] == true["kind"]).all()
    d = (
        ours.loc[step[step].index, ["dx_nm", "dy_nm", "dtheta_urad"]]
        - true.loc[step, ["dx_nm", "dy_nm", "dtheta_urad"]]
    )
    return d.to_numpy()


def r_rms_nm(truth):
    return float(np.sqrt(np.mean(np.sum(truth.body_nm**2, axis=1))))


@pytest.fixture(scope="module")
def quiet_run():
    stack, truth = simulate("paper", n_positions=150, seed=21, **QUIET)
    return analyze(stack, pixel_size_nm=PIXEL_NM, margin_px=4), truth


def test_registration_adds_no_error_of_its_own(quiet_run):
    result, truth = quiet_run
    summary = result.summary
    eta = truth.parameters.n_particles
    assert summary["n_device_particles"] == eta and summary["n_reference_particles"] == 0
    # per axis, the displacement uncertainty sqrt(2) sigma_x is sigma_loc sqrt(2 / eta)
    for axis in ("sigma_x_nm", "sigma_y_nm"):
        assert np.sqrt(2) * summary[axis] == pytest.approx(SIGMA_LOC * np.sqrt(2 / eta), rel=0.15)
    assert summary["orientation_sd_urad"] == pytest.approx(SIGMA_LOC / (np.sqrt(eta) * r_rms_nm(truth)) * 1e6, rel=0.15)
    assert summary["curvature_rad_per_mm"] == pytest.approx(-1.91, rel=0.05)
    errors = step_errors(result, truth)
    predicted = SIGMA_LOC * np.sqrt(2 / eta)
    assert np.sqrt(np.mean(errors[:, :2] ** 2)) == pytest.approx(predicted, rel=0.20)
    assert (result.poses["n_particles"] == eta).all()
    assert result.poses["residual_nm"].max() < 5 * SIGMA_LOC


def test_paper_preset_with_jitter_and_transients():
    stack, truth = simulate("paper", n_positions=200, seed=5)
    result = analyze(stack, pixel_size_nm=PIXEL_NM)
    p = truth.parameters
    errors = step_errors(result, truth)
    centroid = SIGMA_LOC / np.sqrt(p.n_particles)
    predicted_xy = np.sqrt(2 * (p.jitter_nm**2 + centroid**2))
    assert np.sqrt(np.mean(errors[:, :2] ** 2)) == pytest.approx(predicted_xy, rel=0.20)
    predicted_theta = np.sqrt(
        2 * (p.rotation_jitter_urad**2 + (SIGMA_LOC / (np.sqrt(p.n_particles) * r_rms_nm(truth)) * 1e6) ** 2)
    )
    assert np.sqrt(np.mean(errors[:, 2] ** 2)) == pytest.approx(predicted_theta, rel=0.20)
    assert result.summary["curvature_rad_per_mm"] == pytest.approx(-1.91, rel=0.05)
    found = pd.DataFrame(result.summary["transients"])
    for planted in truth.transients.itertuples():
        assert (np.abs(found["start_step"] - planted.start_interval_step) <= 2).any(), (planted, found)


def test_drift_is_removed_with_reference_particles():
    common = dict(n_positions=120, seed=8, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)
    stack, truth = simulate("paper", n_reference=8, drift_nm_per_frame=(0.4, -0.3), drift_random_walk_nm=0.5, **common)
    corrected = analyze(stack, pixel_size_nm=PIXEL_NM)
    assert corrected.summary["n_reference_particles"] == 8 and corrected.summary["n_device_particles"] == 10
    assert corrected.summary["drift_corrected"]
    clean_stack, clean_truth = simulate("paper", **common)
    clean = analyze(clean_stack, pixel_size_nm=PIXEL_NM)
    rms_corrected = np.sqrt(np.mean(step_errors(corrected, truth)[:, :2] ** 2))
    rms_clean = np.sqrt(np.mean(step_errors(clean, clean_truth)[:, :2] ** 2))
    assert rms_corrected <= 1.2 * rms_clean
    # the drift columns follow the simulated stage motion at the device
    drift = corrected.poses[["drift_x_nm", "drift_y_nm"]].to_numpy()
    camera = truth.poses[["camera_dx_nm", "camera_dy_nm"]].to_numpy()
    assert np.sqrt(np.mean((drift - (camera - camera[0])) ** 2)) < 1.0


def test_bleaching_particle_and_rgb_input():
    stack, truth = simulate(
        "paper",
        n_positions=60,
        seed=3,
        bleach_particles=(2,),
        bleach_start_frame=30,
        bleach_time_constant_frames=3.0,
        rgb=True,
        **QUIET,
    )
    assert stack.ndim == 4
    result = analyze(stack, pixel_size_nm=PIXEL_NM)
    assert result.poses["x_nm"].notna().all()
    errors = step_errors(result, truth)
    predicted = SIGMA_LOC * np.sqrt(2 / 9) * 1.18  # nine particles left; literal ROIs are ~18 % above eq. (1)
    assert np.sqrt(np.mean(errors[:, :2] ** 2)) < 1.2 * predicted


def test_one_device_particle_and_frames_without_device():
    stack, truth = simulate("paper", n_positions=20, n_particles=1, seed=4, **QUIET)
    result = analyze(stack, pixel_size_nm=PIXEL_NM)
    assert result.summary["n_device_particles"] == 1
    assert result.poses["theta_urad"].isna().all()
    assert any("rotation is unavailable" in m for m in result.messages)
    assert np.isfinite(result.summary["step_mean_nm"])

    stack, truth = simulate("paper", n_positions=30, seed=6, **QUIET)
    blank = stack.copy()
    blank[[7, 20]] = np.median(stack[0]).astype(stack.dtype)
    result = analyze(blank, pixel_size_nm=PIXEL_NM)
    assert result.poses.loc[result.poses["frame"].isin([7, 20]), "x_nm"].isna().all()
    assert result.poses["x_nm"].notna().sum() == stack.shape[0] - 2
    assert result.summary["n_frames_without_pose"] == 2
    assert np.isfinite(result.summary["sigma_x_nm"]) and np.isfinite(result.summary["curvature_rad_per_mm"])


def test_cli_analyze_writes_the_contract_and_the_csvs_reproduce_the_summary(tmp_path, capsys):
    assert (
        main(["simulate", "--preset", "small", "--positions", "25", "--references", "3", "--out", str(tmp_path)]) == 0
    )
    out = tmp_path / "result"
    assert main(["analyze", str(tmp_path / "stack.ome.tif"), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    localizations = pd.read_csv(out / "localizations.csv")
    poses = pd.read_csv(out / "poses.csv")
    steps = pd.read_csv(out / "steps.csv")
    summary = json.loads((out / "summary.json").read_text())
    assert list(localizations.columns[: len(RESULT_LOCALIZATION_COLUMNS)]) == RESULT_LOCALIZATION_COLUMNS
    assert list(poses.columns) == POSE_COLUMNS and list(steps.columns[: len(STEP_COLUMNS)]) == STEP_COLUMNS
    for key in (
        "version",
        "input",
        "input_sha256",
        "parameters",
        "pixel_size_nm",
        "n_frames",
        "n_device_particles",
        "n_reference_particles",
        "drift_corrected",
        "n_steps",
        "n_rests",
        "sigma_x_nm",
        "sigma_y_nm",
        "displacement_uncertainty_nm",
        "orientation_sd_urad",
        "rotation_uncertainty_urad",
        "localization_precision_nm",
        "centroid_precision_nm",
        "displacement_precision_nm",
        "step_mean_nm",
        "step_sd_nm",
        "step_min_nm",
        "step_max_nm",
        "curvature_rad_per_mm",
        "curvature_se_rad_per_mm",
    ):
        assert key in summary, key
    assert summary["n_reference_particles"] == 3 and summary["n_device_particles"] == 6
    contract = ["trajectory.png", "orientation.png", "step_histogram.png", "step_series.png", "step_scatter.png"]
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted([*contract, "psf_width.png"])
    recorded = summary["parameters"]
    params = Parameters.from_mapping({k: v for k, v in recorded.items() if k not in RECORDED_KEYS})
    again = summarize(
        localizations, poses, steps, params, recorded["phase_used"], recorded["reference_correction_used"]
    )
    for key, value in again.items():
        if isinstance(value, float) and np.isfinite(value):
            assert summary[key] == pytest.approx(value, rel=1e-9), key
    # results are never overwritten without --force; a second run says so in one line
    assert main(["analyze", str(tmp_path / "stack.ome.tif"), "--out", str(out)]) == 2
    error = capsys.readouterr().err
    assert "already holds" in error and "--force" in error and error.count("\n") == 1
    assert main(["analyze", str(tmp_path / "stack.ome.tif"), "--out", str(out), "--frames-per-position", "0"]) == 2
    # --params: a saved summary's parameters, with a flag on the command line winning
    assert (
        main(
            [
                "analyze",
                str(tmp_path / "stack.ome.tif"),
                "--out",
                str(tmp_path / "again"),
                "--params",
                str(out / "summary.json"),
                "--first-n",
                "5",
                "--no-figures",
            ]
        )
        == 0
    )
    rerun = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert rerun["first_n"] == 5 and rerun["step_mean_nm"] == pytest.approx(summary["step_mean_nm"])


def test_roles_from_rectangles_compare_and_pixel_size_uncertainty():
    stack, truth = simulate("paper", n_positions=40, n_reference=4, seed=9, **QUIET)
    particles = truth.particles[truth.particles["frame"] == 0]
    device_xy = particles.loc[particles["role"] == "device", ["x_px", "y_px"]]
    reference_xy = particles.loc[particles["role"] == "reference", ["x_px", "y_px"]]
    device_roi = (*(device_xy.min() - 10), *(device_xy.max() + 10))
    reference_roi = (*(reference_xy.min() - 10), *(reference_xy.max() + 10))
    # only half the device inside the device rectangle: the rest is unassigned, not guessed
    half = device_xy.sort_values("x_px").iloc[:5]
    half_roi = (*(half.min() - 5), *(half.max() + 5))
    result = analyze(
        stack,
        pixel_size_nm=PIXEL_NM,
        device_roi=half_roi,
        reference_rois=[reference_roi],
        pixel_size_uncertainty_nm=0.4682,
        first_n=10,
    )
    assert result.summary["n_device_particles"] == 5 and result.summary["n_reference_particles"] == 4
    assert (result.localizations.groupby("particle")["role"].first() == "unassigned").sum() == 5
    summary = result.summary
    assert summary["step_mean_scale_uncertainty_nm"] == pytest.approx(0.01 * summary["step_mean_nm"])
    steps = result.steps[result.steps["kind"] == "step"]["step_nm"]
    assert summary["step_first_n_mean_nm"] == pytest.approx(steps.iloc[:10].mean())
    full = analyze(stack, pixel_size_nm=PIXEL_NM, device_roi=device_roi, reference_rois=[reference_roi])
    assert full.summary["n_device_particles"] == 10
    from napari_mems_kin import compare_devices

    same = compare_devices(full.steps, result.steps, first_n=20)
    assert same["n_a"] == same["n_b"] == 20 and same["p_value"] > 0.05
    shorter = full.steps.copy()
    shorter["step_nm"] *= 0.7
    assert compare_devices(full.steps, shorter)["p_value"] < 1e-3


def test_regions_drawn_on_a_later_frame_with_roi_frame():
    """A device rectangle drawn on frame 40 holds the device there and nothing on frame 0: read on
    the first positions it is refused, on roi_frame 40 it is the whole device."""
    from napari_mems_kin import InputError, localize
    from napari_mems_kin.pipeline import analyze_localizations

    stack, truth = simulate(
        "small",
        n_positions=21,
        seed=3,
        step_mean_nm=300.0,
        constellation_diameter_nm=3000.0,
        min_separation_nm=800.0,
        **QUIET,
    )
    table = localize(stack, pixel_size_nm=PIXEL_NM)
    frames = np.arange(stack.shape[0])
    on = truth.particles[truth.particles["role"] == "device"]
    d40, d0 = on[on["frame"] == 40], on[on["frame"] == 0]
    roi = (d40["x_px"].min() - 5, d40["y_px"].min() - 5, d40["x_px"].max() + 5, d40["y_px"].max() + 5)
    assert not (d0["x_px"] >= roi[0]).any()  # the device has left the rectangle's place by frame 40
    with pytest.raises(InputError, match="start within"):
        analyze_localizations(table, Parameters(pixel_size_nm=PIXEL_NM, device_roi=roi), frames)
    result = analyze_localizations(table, Parameters(pixel_size_nm=PIXEL_NM, device_roi=roi, roi_frame=40), frames)
    summary = result.summary
    assert summary["n_device_particles"] == 6 and summary["parameters"]["roi_frame"] == 40
    assert np.isfinite(summary["rotation_per_step_mean_urad"]) and np.isfinite(summary["curvature_rad_per_mm"])
    # roi_frame 0 with a rectangle of frame 0 is what no roi_frame gives
    roi0 = (d0["x_px"].min() - 5, d0["y_px"].min() - 5, d0["x_px"].max() + 5, d0["y_px"].max() + 5)
    pd.testing.assert_frame_equal(
        analyze_localizations(table, Parameters(pixel_size_nm=PIXEL_NM, device_roi=roi0, roi_frame=0), frames).poses,
        analyze_localizations(table, Parameters(pixel_size_nm=PIXEL_NM, device_roi=roi0), frames).poses,
    )
    # the messages say which frame
    with pytest.raises(InputError) as error:
        analyze_localizations(table, Parameters(pixel_size_nm=PIXEL_NM, device_roi=(0, 0, 5, 5), roi_frame=40), frames)
    assert "lie within x" in str(error.value) and "on frame 40" in str(error.value)
    assert "in pixels of frame 40" in str(error.value)
    with pytest.raises(InputError, match="outside the image.*in pixels of frame 40"):
        analyze(stack, pixel_size_nm=PIXEL_NM, device_roi=(1000, 1000, 1100, 1100), roi_frame=40)


@pytest.mark.parametrize(
    "options, words",
    [
        (dict(roi_frame=42), "roi_frame 42 is beyond the frames analysed (0 to 41); give a frame from 0 to 41"),
        (dict(roi_frame=5, frames=(10, 20)), "roi_frame 5 is beyond the frames analysed (10 to 19)"),
    ],
)
def test_a_roi_frame_beyond_the_frames_analysed_is_refused_before_anything_is_fitted(options, words, monkeypatch):
    from napari_mems_kin import InputError, pipeline

    stack, _ = simulate("small", n_positions=21, seed=3, **QUIET)
    monkeypatch.setattr(pipeline, "localize_stack", lambda *a, **k: pytest.fail("localized before the check"))
    with pytest.raises(InputError) as error:
        analyze(stack, pixel_size_nm=PIXEL_NM, device_roi=(0, 0, 50, 50), **options)
    assert words in str(error.value) and "widen frames" in str(error.value) and error.value.parameter == "roi_frame"
