"""Registration: ICP's rotation of a constellation; the poses' standard errors against Monte Carlo."""

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin import analyze, simulate
from napari_mems_kin.kinematics.registration import device_poses, rigid_icp


def test_icp_recovers_a_rotation_with_shuffled_points():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(10, 2)) * 5000
    source -= source.mean(axis=0)
    angle = 1234e-6
    c, s = np.cos(angle), np.sin(angle)
    target = source @ np.array([[c, s], [-s, c]])
    theta, residual = rigid_icp(source, target[rng.permutation(10)])
    assert theta == pytest.approx(angle, abs=1e-12) and residual < 1e-9


def _reference_icp(source, target, theta0, weights, max_iterations=50, tolerance=1e-12):
    """The ICP as it was written with a k-d tree, numpy step by step: the kernel's reference."""
    from scipy.spatial import cKDTree

    theta = theta0
    for _ in range(max_iterations):
        c, s = np.cos(theta), np.sin(theta)
        rotated = source @ np.array([[c, s], [-s, c]])
        matched = cKDTree(rotated).query(target)[1]
        a, b = rotated[matched], target
        step = np.arctan2(np.sum(weights * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), np.sum(weights[:, None] * a * b))
        theta += step
        if abs(step) < tolerance:
            break
    return theta, matched


def test_icp_kernel_matches_the_k_d_tree_reference():
    """Brute-force nearest neighbours give the k-d tree's correspondences and the closed form the
    same rotation, to rounding, on noisy, shuffled, partly mismatched clouds of 2 to 40 points."""
    rng = np.random.default_rng(5)
    for n in (2, 3, 6, 10, 40):
        for _ in range(20):
            source = rng.normal(size=(n, 2)) * 3000
            source -= source.mean(axis=0)
            angle = rng.normal() * 0.05
            c, s = np.cos(angle), np.sin(angle)
            target = (source @ np.array([[c, s], [-s, c]]) + rng.normal(size=(n, 2)) * 200)[rng.permutation(n)]
            target -= target.mean(axis=0)
            weights = rng.uniform(0.5, 2.0, n)
            theta0 = rng.normal() * 0.01
            expected, matched = _reference_icp(source, target, theta0, weights)
            theta, residual = rigid_icp(source, target, theta0, weights=weights)
            assert theta == pytest.approx(expected, rel=1e-12, abs=1e-15)
            rotated = source @ np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
            assert residual == pytest.approx(
                np.sqrt(np.mean(np.sum((rotated[matched] - target) ** 2, axis=1))), rel=1e-12
            )
    # a source with more points than the target (a particle the frame lacks): each target point's nearest
    source = rng.normal(size=(8, 2)) * 3000
    target = source[[5, 1, 6]] @ np.array([[np.cos(0.01), np.sin(0.01)], [-np.sin(0.01), np.cos(0.01)]])
    weights = np.ones(3)
    expected = _reference_icp(source, target, 0.0, weights)[0]
    assert rigid_icp(source, target, weights=weights)[0] == pytest.approx(expected, rel=1e-12, abs=1e-15)


# --- the poses' standard errors against the scatter they predict ------------------------------

#: frames of a fixed true pose in each Monte Carlo: the SD over them is known to ~1.6 %
N_FRAMES = 2000
#: SD over the frames against the median propagated SE (a few SDs of the SD's own noise)
MC_TOLERANCE = 0.07
POSE_SE = {"x_nm": "x_se_nm", "y_nm": "y_se_nm", "theta_urad": "theta_se_urad"}


def _constellation(rng, n, diameter_nm, centre_nm, min_separation_nm=1000.0):
    """``n`` points (n, 2) nm in a disk of ``diameter_nm`` about ``centre_nm``, spaced out."""
    points = []
    while len(points) < n:
        p = rng.uniform(-diameter_nm / 2, diameter_nm / 2, 2)
        if np.hypot(*p) <= diameter_nm / 2 and all(np.hypot(*(p - q)) > min_separation_nm for q in points):
            points.append(p)
    return np.array(points) + centre_nm


def _fits(rng, body_nm, se_nm, role, theta_rad, shift_nm, n_frames, first_id, keep=None):
    """A localization table of ``body_nm`` (P, 2) turned by ``theta_rad`` about its centroid and
    shifted, every frame with Gaussian noise of each particle's ``se_nm`` (P, 2) in x and y,
    which the table also states; ``keep`` (T, P) bool drops the others."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    centre = body_nm.mean(axis=0)
    true = (body_nm - centre) @ np.array([[c, s], [-s, c]]) + centre + shift_nm
    n = len(body_nm)
    observed = true + rng.normal(size=(n_frames, n, 2)) * se_nm
    frame, particle = np.meshgrid(np.arange(n_frames), np.arange(n), indexing="ij")
    keep = np.ones((n_frames, n), bool) if keep is None else keep
    se = np.broadcast_to(se_nm, (n_frames, n, 2))
    return pd.DataFrame(
        {
            "frame": frame[keep],
            "particle": first_id + particle[keep],
            "role": role,
            "status": "converged",
            "x_nm": observed[keep][:, 0],
            "y_nm": observed[keep][:, 1],
            "x_se_nm": se[keep][:, 0],
            "y_se_nm": se[keep][:, 1],
            "precision_nm": np.sqrt(np.mean(se[keep] ** 2, axis=1)),
        }
    )


def _monte_carlo(
    seed=0, n_frames=N_FRAMES, weighting="inverse_variance", references=None, keep=None, reference_keep=None
):
    """device_poses of a still device (8 particles over 10 um, SEs 0.5-3 nm, unequal in x and y)
    and, with ``references`` (the correction's mode), 4 still references over 3 um whose centre is
    15 um from the device's: ``(poses, correction)``."""
    rng = np.random.default_rng(seed)
    body = _constellation(rng, 8, 10000.0, np.array([20000.0, 20000.0]))
    se = rng.uniform(0.5, 3.0, (8, 1)) * rng.uniform(0.8, 1.2, (8, 2))
    tables = [_fits(rng, body, se, "device", 300e-6, np.array([10.0, -5.0]), n_frames, 0, keep)]
    if references:
        stage = _constellation(rng, 4, 3000.0, np.array([20000.0, 35000.0]))
        stage_se = rng.uniform(0.5, 3.0, (4, 1)) * rng.uniform(0.8, 1.2, (4, 2))
        tables.append(_fits(rng, stage, stage_se, "reference", 0.0, np.zeros(2), n_frames, 100, reference_keep))
    localizations = pd.concat(tables, ignore_index=True)
    return device_poses(localizations, np.arange(n_frames), [], references or "auto", weighting)


def _scatter_over_se(poses):
    """Each pose component's SD over the frames / its median propagated SE."""
    return {v: float(np.std(poses[v], ddof=1) / np.median(poses[e])) for v, e in POSE_SE.items()}


@pytest.mark.parametrize("weighting", ["inverse_variance", "none"])
def test_pose_standard_errors_predict_the_scatter_of_the_weighted_fit(weighting):
    poses, correction = _monte_carlo(weighting=weighting)
    assert correction.mode == "none"
    for component, ratio in _scatter_over_se(poses).items():
        assert ratio == pytest.approx(1.0, abs=MC_TOLERANCE), (weighting, component, ratio)


def test_pose_standard_errors_follow_the_weights():
    # the weighted fit is the better one, and its SE says so
    weighted, _ = _monte_carlo(weighting="inverse_variance")
    plain, _ = _monte_carlo(weighting="none")
    for se in POSE_SE.values():
        assert weighted[se].median() < 0.9 * plain[se].median(), se


@pytest.mark.parametrize("mode", ["translation", "rigid"])
def test_pose_standard_errors_carry_the_references_correction(mode):
    poses, correction = _monte_carlo(references=mode)
    device_only, _ = _monte_carlo()
    assert correction.mode == mode
    for component, ratio in _scatter_over_se(poses).items():
        assert ratio == pytest.approx(1.0, abs=MC_TOLERANCE), (mode, component, ratio)
    # the references' noise adds: in rigid mode their rotation turns the device about their
    # centre 15 um away (x, along the lever's normal, the most) and turns the device too
    assert (poses["x_se_nm"] > device_only["x_se_nm"]).all() and (poses["y_se_nm"] > device_only["y_se_nm"]).all()
    if mode == "rigid":
        assert poses["x_se_nm"].median() > 5 * device_only["x_se_nm"].median()
        assert (poses["theta_se_urad"] > 2 * device_only["theta_se_urad"]).all()
    else:
        np.testing.assert_allclose(poses["theta_se_urad"], device_only["theta_se_urad"])


def test_pose_standard_errors_of_a_translation_a_missing_reference_moves():
    # every other frame lacks a reference: the references' centre then moves with their rotation
    missing = np.ones((N_FRAMES, 4), bool)
    missing[1::2, 0] = False
    poses, _ = _monte_carlo(references="translation", reference_keep=missing)
    for rows in (slice(0, None, 2), slice(1, None, 2)):
        for component, ratio in _scatter_over_se(poses.iloc[rows]).items():
            assert ratio == pytest.approx(1.0, abs=MC_TOLERANCE), (rows, component, ratio)


def test_pose_standard_errors_of_one_particle_frames_are_the_particles():
    n_full = 1000
    keep = np.zeros((n_full + N_FRAMES, 8), bool)
    keep[:n_full] = True
    keep[:, 0] = True  # then particle 0 alone
    poses, _ = _monte_carlo(n_frames=n_full + N_FRAMES, keep=keep)
    alone = poses.iloc[n_full:]
    assert alone["theta_urad"].isna().all() and alone["theta_se_urad"].isna().all()
    assert alone["x_se_nm"].nunique() == 1 and alone["y_se_nm"].nunique() == 1  # the particle's own SE
    for component in ("x_nm", "y_nm"):
        ratio = np.std(alone[component], ddof=1) / np.median(alone[POSE_SE[component]])
        assert ratio == pytest.approx(1.0, abs=MC_TOLERANCE), (component, ratio)
    assert np.isfinite(poses.iloc[:n_full][list(POSE_SE.values())]).all().all()


def test_pose_standard_errors_are_nan_without_the_fits_errors_or_a_pose():
    rng = np.random.default_rng(1)
    body = _constellation(rng, 5, 8000.0, np.array([10000.0, 10000.0]))
    keep = np.ones((6, 5), bool)
    keep[3] = False  # no device in frame 3
    fits = _fits(rng, body, np.full((5, 2), 1.0), "device", 0.0, np.zeros(2), 6, 0, keep)
    poses, _ = device_poses(fits, np.arange(6), [])
    assert (
        poses.loc[3, list(POSE_SE.values())].isna().all()
        and poses.drop(index=3)[list(POSE_SE.values())].notna().all().all()
    )
    bare, _ = device_poses(fits.drop(columns=["x_se_nm", "y_se_nm"]), np.arange(6), [])
    assert bare[list(POSE_SE.values())].isna().all().all()
    np.testing.assert_allclose(bare["x_nm"], poses["x_nm"])  # the poses themselves do not depend on it


def _rest_pair_chi2(result) -> dict[str, float]:
    """chi^2 / dof of the rest pairs' differences (x, y, theta) against ``se_a^2 + se_b^2``."""
    poses = result.poses.set_index("frame")
    rest = result.steps[result.steps["kind"] == "rest"]
    a, b = poses.loc[rest["frame_a"]], poses.loc[rest["frame_b"]]
    ratios = {}
    for value, se in POSE_SE.items():
        difference = b[value].to_numpy() - a[value].to_numpy()
        variance = a[se].to_numpy() ** 2 + b[se].to_numpy() ** 2
        assert np.isfinite(difference).all() and np.isfinite(variance).all()
        ratios[value] = float(np.mean(difference**2 / variance))
    return ratios


def test_pose_standard_errors_match_the_rest_pairs_of_a_shot_noise_simulation():
    # shot noise only: the rest pairs' differences are the poses' noise, nothing else. 6 frames
    # per position give 1500 rest pairs, so chi^2 / dof is known to ~4.5 % (2 frames' 300 pairs
    # would leave it 8 % noisy: a 10 % test would be a coin toss)
    stack, truth = simulate(
        "small",
        n_positions=300,
        frames_per_position=6,
        jitter_nm=0.0,
        device_rocking_urad=0.0,
        rotation_jitter_urad=0.0,
        seed=1,
    )
    result = analyze(
        stack,
        pixel_size_nm=truth.parameters.pixel_size_nm,
        frames_per_position=6,
        camera_gain_adu_per_photon=1.0,
        camera_offset_adu=0.0,
    )
    assert (result.steps["kind"] == "rest").sum() == 1500
    for component, ratio in _rest_pair_chi2(result).items():
        assert ratio == pytest.approx(1.0, abs=0.10), (component, ratio)
    # the summary's chi^2 (frames about their position's weighted mean) says the same
    summary = result.summary
    for component, ratio in summary["rest_pair_chi2_ratio"].items():
        assert ratio == pytest.approx(1.0, abs=0.10), (component, ratio)
    assert summary["rest_pair_consistency"].startswith("consistent")
    # and every measured uncertainty is its theoretical counterpart, in the same quantity
    for measured, ratio in summary["measured_over_theory"].items():
        assert ratio == pytest.approx(1.0, abs=0.10), (measured, ratio)


def test_rest_pair_chi2_rises_with_stage_jitter_and_the_summary_says_so():
    stack, truth = simulate(
        "small",
        n_positions=100,
        frames_per_position=6,
        jitter_nm=0.89,
        device_rocking_urad=66.0,
        rotation_jitter_urad=0.0,
        seed=1,
    )
    result = analyze(
        stack,
        pixel_size_nm=truth.parameters.pixel_size_nm,
        frames_per_position=6,
        camera_gain_adu_per_photon=1.0,
        camera_offset_adu=0.0,
    )
    chi2 = result.summary["rest_pair_chi2_ratio"]
    assert chi2["x"] > 5 and chi2["y"] > 5 and chi2["theta"] > 1.5
    assert "exceeds the localization error" in result.summary["rest_pair_consistency"]
    assert any("exceeds the localization error" in m for m in result.messages)
    # the pooled SDs, not the fits' errors, are what the steps carry: measured above theory
    assert result.summary["measured_over_theory"]["displacement_uncertainty_nm"] > 3
