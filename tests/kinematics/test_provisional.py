"""Provisional poses (live mode between two full updates): the frames after an analysis, linked to
its tracks and registered against its last frames, against the poses the full analysis of the
longer run gives them, on simulated localization tables like real samples' (unequal particles,
blinking, spurious fits, a stage vibrating along one axis, a turning device, a still stage)."""

import numpy as np
import pytest

from napari_mems_kin.config.parameters import Parameters
from napari_mems_kin.kinematics.provisional import provisional_poses
from napari_mems_kin.kinematics.registration import POSE_COLUMNS
from napari_mems_kin.pipeline import analyze_localizations, prepare_localizations
from napari_mems_kin.simulation import motion_cases as mc

STAGE = mc.StageMotion(drift_nm_per_frame=(0.3, -0.2), correlated_jitter_nm=(12.9, 1.1))

CASES = {
    "steps of 1.6 nm, blinking, spurious fits, a vibrating stage": (
        lambda: mc.actuator_case(n_positions=120, drop_fraction=0.1, spurious_fraction=0.05, stage=STAGE, seed=1),
        {},
    ),
    "the references' rotation removed": (
        lambda: mc.actuator_case(step_nm=5.0, n_positions=120, drop_fraction=0.1, stage=STAGE, seed=2),
        {"reference_correction": "rigid"},
    ),
    "the paper's ICP, equal weights": (
        lambda: mc.actuator_case(step_nm=5.0, n_positions=120, seed=3),
        {"registration": "icp", "weighting": "none"},
    ),
    "a turning device": (lambda: mc.rotating_device_case(step_nm=3.0, n_positions=120, drop_fraction=0.1, seed=4), {}),
    "a still stage (stability mode)": (
        lambda: mc.still_stage_case(n_frames=240, stage=STAGE, drop_fraction=0.1, seed=5),
        {},
    ),
    "two devices": (lambda: mc.two_devices_case(n_positions=120, seed=6), {}),
}


def _provisional(case, params, analysed: int, end: int):
    table = case.table
    before = analyze_localizations(table[table["frame"] < analysed], params, np.arange(analysed))
    new = prepare_localizations(table[(table["frame"] >= analysed) & (table["frame"] < end)], params, None, None, [])
    poses = provisional_poses(
        before.localizations,
        before.poses,
        new,
        np.arange(analysed, end),
        params.max_link_distance_nm,
        before.summary["reference_correction"],
        params.weighting,
        params.registration,
        role="stage" if before.stage is not None else "device",
    )
    return before, poses


@pytest.mark.parametrize("name", list(CASES))
def test_provisional_poses_are_within_a_fraction_of_their_standard_error_of_the_full_analysis(name):
    make, options = CASES[name]
    case = make()
    params = Parameters.from_mapping(
        {"pixel_size_nm": case.pixel_size_nm, "frames_per_position": case.frames_per_position, **options}
    )
    _, poses = _provisional(case, params, 150, 200)
    full = analyze_localizations(case.table[case.table["frame"] < 200], params, np.arange(200)).poses
    full = full.set_index("frame").loc[150:199]
    assert list(poses.columns) == POSE_COLUMNS and poses["frame"].tolist() == list(range(150, 200))
    poses = poses.set_index("frame")
    assert (poses["n_particles"] == full["n_particles"]).all()  # each fit linked as the full analysis links it
    for column, se in (("x_nm", "x_se_nm"), ("y_nm", "y_se_nm"), ("theta_urad", "theta_se_urad")):
        off = ((poses[column] - full[column]) / full[se]).abs()
        # the window's model is the last 64 frames', the full one all 200: where a particle is
        # missing, its model position's noise enters the centroid, ~0.1 SE
        assert off.max() < 0.3 and np.sqrt((off**2).mean()) < 0.1, (column, off.max())
    for column in ("x_se_nm", "y_se_nm", "theta_se_urad"):  # each frame's own, from its fits
        np.testing.assert_allclose(poses[column], full[column], rtol=0.02)
    np.testing.assert_allclose(poses["residual_nm"], full["residual_nm"], rtol=0.2)  # ... from the model


def test_no_provisional_poses_without_a_body_to_register():
    case = mc.actuator_case(step_nm=5.0, n_positions=60, seed=7)
    params = Parameters(pixel_size_nm=case.pixel_size_nm)
    before, poses = _provisional(case, params, 80, 100)
    assert poses is not None
    far = case.table[(case.table["frame"] >= 80) & (case.table["frame"] < 100)].copy()
    far["x_nm"] += 1e6  # nothing new within reach of a track: the new frames are NaN, still posed
    args = (params.max_link_distance_nm, "translation", params.weighting, params.registration)
    posed = provisional_poses(before.localizations, before.poses, far, np.arange(80, 100), *args)
    assert posed["x_nm"].isna().all() and (posed["n_particles"] == 0).all()
    assert provisional_poses(before.localizations, before.poses, far, np.arange(0), *args) is None
    lost = before.localizations.assign(role="unassigned")  # no device in the analysis
    assert provisional_poses(lost, before.poses, far, np.arange(80, 100), *args) is None
