"""Samples unlike the presets, analysed with the default options plus the camera calibration.

Each case states the step error the noise predicts from the fits' own precisions (eq. 1 per
particle) and checks the measurement reaches it: unequal particles under illumination and
background gradients, a tight cluster of references far from the device, weighted registration
against the inverse-variance optimum, long transients, a particle that bleaches half way, the
precision of the default ROIs, the orientation's sign on a rendered image, and an uncalibrated
camera said as such.
"""

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin import analyze, localization_precision, localize, simulate
from napari_mems_kin.cli import main
from napari_mems_kin.config.parameters import Parameters
from napari_mems_kin.io.ome import write_ome_tiff
from napari_mems_kin.localization.detection import detect_frame

PIXEL_NM = 46.82
#: the simulator's camera: gain 1 ADU per photon, offset 0
CALIBRATED = dict(camera_gain_adu_per_photon=1.0, camera_offset_adu=0.0)
STILL = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)


def step_errors(result, truth) -> np.ndarray:
    """Recovered minus true (dx, dy) of the steps, nm."""
    ours = result.steps.set_index("interval")
    true = truth.steps.set_index("interval")
    step = true.index[true["kind"] == "step"]
    return (ours.loc[step, ["dx_nm", "dy_nm"]] - true.loc[step, ["dx_nm", "dy_nm"]]).to_numpy()


def particle_precisions(result, role: str) -> np.ndarray:
    """Each particle's median eq. (1) precision, nm."""
    fits = result.localizations
    fits = fits[(fits["role"] == role) & (fits["status"] == "converged")]
    return fits.groupby("particle")["precision_nm"].median().to_numpy()


def optimum_centroid_sd(sigma_nm: np.ndarray) -> float:
    """The inverse-variance weighted centroid's SD per axis, nm."""
    return float(1 / np.sqrt(np.sum(1 / sigma_nm**2)))


def optimum_point_sd(result) -> float:
    """The SD per axis (nm, averaged over the axes) with which a weighted rigid fit places the
    constellation's plain centroid: the weighted centroid's, plus its rotation's over the lever
    between the two, half on each axis (the inverse-variance optimum for that point of the body)."""
    fits = result.localizations
    fits = fits[(fits["role"] == "device") & (fits["status"] == "converged")].sort_values("frame")
    grouped = fits.groupby("particle")
    sigma = grouped["precision_nm"].median().to_numpy()
    xy = np.column_stack([grouped["x_nm"].first(), grouped["y_nm"].first()])
    w = 1 / sigma**2
    weighted = (w @ xy) / w.sum()
    r2 = np.sum((xy - weighted) ** 2, axis=1)
    lever2 = np.sum((xy.mean(axis=0) - weighted) ** 2)
    return float(np.sqrt(1 / w.sum() + lever2 / 2 / np.sum(w * r2)))


def test_unequal_particles_under_gradients_are_all_found_and_measured():
    stack, truth = simulate(
        "paper", n_positions=30, seed=31, photon_ratio=20.0, illumination_gradient=0.3, background_gradient=0.5, **STILL
    )
    frame = stack[0]
    # at least one device particle lies under the paper's global threshold
    assert detect_frame(frame, Parameters(threshold="global", margin_px=0)).n_rois < truth.parameters.n_particles
    result = analyze(stack, pixel_size_nm=PIXEL_NM, **CALIBRATED)
    assert result.summary["n_device_particles"] == truth.parameters.n_particles
    predicted = np.sqrt(2) * optimum_point_sd(result)
    rms = np.sqrt(np.mean(step_errors(result, truth) ** 2))
    assert rms == pytest.approx(predicted, rel=0.20)


def test_weighted_registration_reaches_the_inverse_variance_optimum():
    stack, truth = simulate("paper", n_positions=80, seed=32, photon_ratio=30.0, **STILL)
    weighted = analyze(stack, pixel_size_nm=PIXEL_NM, **CALIBRATED)
    plain = analyze(stack, pixel_size_nm=PIXEL_NM, weighting="none", **CALIBRATED)
    sigma = particle_precisions(weighted, "device")
    optimum = np.sqrt(2) * optimum_point_sd(weighted)
    plain_theory = np.sqrt(2) * np.sqrt(np.sum(sigma**2)) / len(sigma)
    rms_weighted = np.sqrt(np.mean(step_errors(weighted, truth) ** 2))
    rms_plain = np.sqrt(np.mean(step_errors(plain, truth) ** 2))
    assert rms_weighted == pytest.approx(optimum, rel=0.10)
    assert rms_plain == pytest.approx(plain_theory, rel=0.15) and rms_plain > 1.3 * rms_weighted
    # per axis the optimum; the summary's displacement precision is the 2-D error, like the measured one
    assert weighted.summary["displacement_precision_nm"] == pytest.approx(np.sqrt(2) * optimum, rel=0.02)


def test_a_tight_cluster_of_references_far_away_corrects_drift_in_translation():
    stack, truth = simulate(
        "paper",
        n_positions=60,
        seed=33,
        n_reference=3,
        reference_layout="cluster",
        reference_cluster_diameter_nm=2000.0,
        reference_distance_nm=13000.0,
        drift_nm_per_frame=(0.3, -0.2),
        drift_random_walk_nm=0.3,
        jitter_nm=0.89,
        rotation_jitter_urad=0.0,
        device_rocking_urad=0.0,
        n_transients=0,
    )
    result = analyze(stack, pixel_size_nm=PIXEL_NM, **CALIBRATED)
    summary = result.summary
    assert summary["n_reference_particles"] == 3 and summary["reference_correction"] == "translation"
    # per axis: the device's and the references' centroid noise, in each frame of the pair
    device, reference = particle_precisions(result, "device"), particle_precisions(result, "reference")
    predicted = np.sqrt(2 * (optimum_centroid_sd(device) ** 2 + optimum_centroid_sd(reference) ** 2))
    rms = np.sqrt(np.mean(step_errors(result, truth) ** 2))
    assert rms == pytest.approx(predicted, rel=0.20)
    assert summary["displacement_precision_nm"] == pytest.approx(np.sqrt(2) * predicted, rel=0.05)
    rigid = analyze(stack, pixel_size_nm=PIXEL_NM, reference_correction="rigid", **CALIBRATED)
    assert rigid.summary["reference_correction"] == "rigid"
    assert np.sqrt(np.mean(step_errors(rigid, truth) ** 2)) > 3 * rms  # the lever arm carries the noise


def test_a_turning_stage_is_corrected_rigidly_when_its_rotation_is_significant():
    stack, truth = simulate(
        "paper",
        n_positions=40,
        seed=34,
        n_reference=8,
        rotation_jitter_urad=300.0,
        jitter_nm=0.0,
        device_rocking_urad=0.0,
        n_transients=0,
    )
    result = analyze(stack, pixel_size_nm=PIXEL_NM, **CALIBRATED)
    assert result.summary["reference_correction"] == "rigid"
    assert result.summary["reference_rotation_chi2_ratio"] > 10
    assert any("rigid" in m for m in result.messages)


def test_long_transients_at_two_frames_per_position():
    stack, truth = simulate(
        "small", n_positions=30, seed=35, n_transients=2, transient_depth=0.1, transient_length_steps=6, jitter_nm=0.3
    )
    result = analyze(stack, pixel_size_nm=PIXEL_NM, **CALIBRATED)
    true_steps = truth.steps[truth.steps["kind"] == "step"]
    assert true_steps["distance_nm"].min() < 7
    assert (result.steps["kind"] == truth.steps["kind"]).all()
    with pytest.raises(Exception, match="frames_per_position 3 does not match"):
        analyze(stack, pixel_size_nm=PIXEL_NM, frames_per_position=3, **CALIBRATED)


def test_a_particle_that_bleaches_half_way_counts_while_it_is_seen():
    stack, truth = simulate(
        "paper",
        n_positions=40,
        seed=36,
        bleach_particles=(0,),
        bleach_start_frame=38,
        bleach_time_constant_frames=1.0,
        **STILL,
    )
    result = analyze(stack, pixel_size_nm=PIXEL_NM, **CALIBRATED)
    assert result.summary["n_device_particles"] == truth.parameters.n_particles
    n = result.poses["n_particles"].to_numpy()
    assert (n[:38] == 10).all() and (n[-20:] == 9).all()
    # the pose does not jump when the particle goes: the steps stay at the noise
    predicted = np.sqrt(2) * optimum_centroid_sd(particle_precisions(result, "device")[1:])
    assert np.sqrt(np.mean(step_errors(result, truth) ** 2)) == pytest.approx(predicted, rel=0.3)


def test_default_rois_reach_the_precision_limit_and_the_paper_literal_method_stays():
    stack, truth = simulate("paper", n_positions=60, seed=37, **STILL)
    limit = localization_precision(160.0, PIXEL_NM, 257000.0, 15.0)

    def position_sd(table: pd.DataFrame) -> float:
        true = truth.particles.set_index(["frame", "particle"])
        errors = []
        for frame, fits in table.groupby("frame"):
            expected = true.loc[frame][["x_px", "y_px"]].to_numpy()
            got = fits[["x_px", "y_px"]].to_numpy()
            nearest = np.argmin(np.hypot(*(got[:, None, :] - expected[None, :, :]).transpose(2, 0, 1)), axis=1)
            errors.append((got - expected[nearest]) * PIXEL_NM)
        return float(np.std(np.concatenate(errors)))

    default = localize(stack, pixel_size_nm=PIXEL_NM, **CALIBRATED)
    literal = localize(stack, pixel_size_nm=PIXEL_NM, threshold="global", margin_px=0, **CALIBRATED)
    assert len(default) == len(literal) == len(truth.particles)
    assert position_sd(default) == pytest.approx(limit, rel=0.05)
    assert position_sd(literal) > 1.10 * limit  # the paper's tight boxes cost ~17 %


def rendered_stack(angles_rad, shifts_px, shape=(160, 160)):
    """Frames of 5 Gaussian spots turned by ``angles_rad`` counter-clockwise ON SCREEN (y down)
    about the frame centre and shifted by ``shifts_px``: drawn by hand, not by the simulator."""
    rng = np.random.default_rng(0)
    body = np.array([[-30.0, -10.0], [25.0, -20.0], [10.0, 30.0], [-15.0, 25.0], [35.0, 15.0]])
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    frames = []
    for angle, (sx, sy) in zip(angles_rad, shifts_px):
        c, s = np.cos(angle), np.sin(angle)
        # counter-clockwise on screen with y down: (x, y) -> (c x + s y, -s x + c y)
        points = np.column_stack([c * body[:, 0] + s * body[:, 1], -s * body[:, 0] + c * body[:, 1]])
        points += np.array([shape[1] / 2 + sx, shape[0] / 2 + sy])
        expected = np.full(shape, 15.0)
        for x, y in points:
            expected += 40000 / (2 * np.pi * 2.0**2) * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 2.0**2))
        frames.append(rng.poisson(expected))
    return np.array(frames, np.uint16)


def test_orientation_is_counter_clockwise_as_seen_on_screen():
    angles = np.repeat(np.arange(8) * 10e-3, 2)  # turning counter-clockwise on screen, 2 frames a position
    shifts = np.repeat(np.column_stack([np.arange(8) * 0.5, np.zeros(8)]), 2, axis=0)
    result = analyze(rendered_stack(angles, shifts), pixel_size_nm=PIXEL_NM, **CALIBRATED)
    theta = result.poses["theta_urad"].to_numpy()
    np.testing.assert_allclose(theta, angles * 1e6, atol=1000)  # ~300 urad of noise on a 1.4 um body
    # a path that turns right on screen (clockwise, going +x) has a negative curvature
    turn = -np.repeat(np.arange(8) * 10e-3, 2)
    right = analyze(rendered_stack(turn, shifts), pixel_size_nm=PIXEL_NM, **CALIBRATED)
    assert right.summary["curvature_rad_per_mm"] < 0


def test_an_uncalibrated_camera_is_said_and_its_precision_not_reported(tmp_path, capsys):
    stack, truth = simulate("small", n_positions=6, seed=38)
    result = analyze(stack, pixel_size_nm=PIXEL_NM)
    summary = result.summary
    assert summary["camera_calibrated"] is False and any(m.startswith("uncalibrated") for m in result.messages)
    assert np.isnan(summary["localization_precision_nm"]) and result.localizations["precision_nm"].isna().all()
    calibrated = analyze(stack, pixel_size_nm=PIXEL_NM, **CALIBRATED).summary
    assert calibrated["camera_calibrated"] is True and np.isfinite(calibrated["localization_precision_nm"])
    write_ome_tiff(tmp_path / "s.ome.tif", stack, stack.shape, stack.dtype, PIXEL_NM)
    assert main(["analyze", str(tmp_path / "s.ome.tif"), "--out", str(tmp_path / "o"), "--no-figures"]) == 0
    assert "warning: uncalibrated camera" in capsys.readouterr().err


def test_pose_standard_errors_match_the_rest_scatter_with_blended_references_and_unequal_particles():
    """Issue 24: 10 device particles 20x apart in brightness under both gradients, 3 references in a
    2 um cluster 13 um away, two of them blended in one another's ROI. The blends' own residuals
    are 10-80x the shot noise (misfit, not scatter), so their sandwich SEs were 4-9x their scatter
    and the poses' twice theirs (chi2/dof 0.11); at the run's pooled noise scale the rest pairs'
    chi2/dof is within 0.8-1.25 (150 pairs: its SD is 0.12)."""
    stack, truth = simulate(
        "paper",
        seed=7,
        n_positions=150,
        photon_ratio=20.0,
        illumination_gradient=0.3,
        background_gradient=0.5,
        n_reference=3,
        reference_layout="cluster",
        reference_cluster_diameter_nm=2000.0,
        reference_distance_nm=13000.0,
        **STILL,
    )
    result = analyze(stack, pixel_size_nm=PIXEL_NM)
    chi2 = result.summary["rest_pair_chi2_ratio"]
    assert 0.8 <= chi2["x"] <= 1.25 and 0.8 <= chi2["y"] <= 1.25, chi2
    assert result.summary["rest_pair_consistency"].startswith("consistent")
    fits = result.localizations[result.localizations["status"] == "converged"]
    scale = fits.groupby("particle")["noise_scale"].median()
    assert np.median(fits["noise_scale"]) == pytest.approx(1.0, abs=0.05)  # photons: 1 per photon
    assert scale.max() > 5  # a blend, shown as such
    assert result.poses["x_se_nm"].median() == pytest.approx(result.summary["sigma_x_nm"], rel=0.25)
