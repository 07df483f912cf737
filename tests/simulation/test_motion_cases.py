"""The ground-truth motion cases: tables of the localization schema, their noise and their truth as stated."""

import math

import numpy as np
import pytest

from napari_mems_kin.localization.schema import EXTRA_COLUMNS, FIT_KEY_COLUMNS, LOCALIZATION_COLUMNS
from napari_mems_kin.simulation.motion_cases import (
    MIN_SEPARATION_NM,
    TRUTH_COLUMNS,
    StageMotion,
    actuator_case,
    excursion_case,
    pose_noise_ses,
    rotating_device_case,
    small_travel_case,
    still_stage_case,
    two_devices_case,
)

CASES = {
    "still": lambda **kw: still_stage_case(n_frames=60, **kw),
    "actuator": lambda **kw: actuator_case(n_positions=20, **kw),
    "small travel": lambda **kw: small_travel_case(n_positions=20, **kw),
    "two devices": lambda **kw: two_devices_case(n_positions=20, **kw),
    "rotating": lambda **kw: rotating_device_case(total_rotation_rad=2 * math.pi, n_positions=20, **kw),
    "excursion": lambda **kw: excursion_case(n_positions=20, step_nm=3.0, **kw),
}


def _device_frames(case, body="device"):
    """(T, n, 2) true places of a body's particles, nm (every fit kept)."""
    t = case.table[case.table["true_body"] == body].sort_values(["frame", "true_particle"])
    n = t["true_particle"].nunique()
    return t[["true_x_nm", "true_y_nm"]].to_numpy().reshape(len(case.frame_index), n, 2)


@pytest.mark.parametrize("name", CASES)
def test_the_table_is_a_localization_table_with_its_truth(name):
    case = CASES[name](seed=3, drop_fraction=0.1, spurious_fraction=0.05, stage=StageMotion(jitter_nm=2.0))
    table = case.table
    assert list(table.columns) == LOCALIZATION_COLUMNS + EXTRA_COLUMNS + TRUTH_COLUMNS
    assert not table.duplicated(FIT_KEY_COLUMNS).any()
    assert (table["status"] == "converged").all() and table["frame"].is_monotonic_increasing
    assert np.array_equal(case.frame_index, np.arange(table["frame"].max() + 1))
    np.testing.assert_allclose(table["x_nm"], table["x_px"] * case.pixel_size_nm)
    assert (table["x_se_nm"] == table["y_se_nm"]).all() and (table["x_se_nm"] == table["precision_nm"]).all()
    bodies = case.truth["bodies"]
    assert set(table["true_body"]) == set(bodies) | {"none"}
    spurious = table["true_body"] == "none"
    assert (table.loc[spurious, "true_particle"] == -1).all()
    real = int((~spurious).sum())
    assert abs(spurious.sum() - 0.05 * real) <= 0.01 * real  # a few lost to taken fit keys
    n_particles = sum(len(b.particles) for b in bodies.values())
    assert real == pytest.approx(0.9 * n_particles * len(case.frame_index), rel=0.05)
    for body in bodies.values():
        ids = set(table.loc[table["true_body"] == body.name, "true_particle"])
        assert ids == set(body.particles.tolist())
    moving = {n for n, b in bodies.items() if b.moving}
    assert set(case.truth["moving"]) == moving and "substrate" not in moving
    assert case.frames_per_position in (1, 2, 3)


@pytest.mark.parametrize("name", CASES)
def test_particles_start_1_um_apart(name):
    case = CASES[name](seed=5)
    first = case.table[case.table["frame"] == 0][["true_x_nm", "true_y_nm"]].to_numpy()
    gaps = np.hypot(*(first[:, None] - first[None, :]).transpose(2, 0, 1))
    assert gaps[~np.eye(len(first), dtype=bool)].min() >= MIN_SEPARATION_NM
    assert 0 < first.min() and first.max() < 20000


def test_the_noise_is_each_particles_stated_se():
    case = still_stage_case(n_particles=12, n_frames=1000, stage=StageMotion(jitter_nm=3.0, random_walk_nm=1.0), seed=1)
    table = case.table
    assert 0.5 <= table["x_se_nm"].min() and table["x_se_nm"].max() <= 3.0
    residual = table[["x_nm", "y_nm"]].to_numpy() - table[["true_x_nm", "true_y_nm"]].to_numpy()
    z = residual / table["x_se_nm"].to_numpy()[:, None]
    for _, rows in table.assign(zx=z[:, 0], zy=z[:, 1]).groupby("true_particle"):
        assert rows[["zx", "zy"]].to_numpy().std() == pytest.approx(1.0, abs=0.1)  # 2000 values: SE 0.016
    # a still stage: every particle's true place is its place in frame 0 plus the stage's shift
    stage = case.truth["stage_nm"]
    for _, rows in table.groupby("true_particle"):
        true = rows[["true_x_nm", "true_y_nm"]].to_numpy()
        np.testing.assert_allclose(true - true[0], stage[rows["frame"]] - stage[rows["frame"].iloc[0]], atol=1e-9)
    assert case.truth["moving"] == ()


def test_the_correlated_jitter_has_its_sds_axis_and_correlation():
    axis = 0.6
    stage = StageMotion(correlated_jitter_nm=(12.9, 1.1), correlation=0.7, axis_rad=axis).sample(
        40000, np.random.default_rng(0)
    )
    along = stage @ np.array([math.cos(axis), math.sin(axis)])
    across = stage @ np.array([-math.sin(axis), math.cos(axis)])
    assert along.std() == pytest.approx(12.9, rel=0.03) and across.std() == pytest.approx(1.1, rel=0.03)
    for series in (along, across):
        assert np.corrcoef(series[1:], series[:-1])[0, 1] == pytest.approx(0.7, abs=0.02)
    assert abs(np.corrcoef(along, across)[0, 1]) < 0.03
    drift = StageMotion(drift_nm_per_frame=(0.5, -0.3)).sample(11, np.random.default_rng(0))
    np.testing.assert_allclose(drift[-1], (5.0, -3.0))


def test_the_device_steps_by_step_nm_once_a_position_and_its_pose_noise_is_as_stated():
    case = actuator_case(step_nm=1.6, n_positions=30, frames_per_position=3, direction_rad=0.4, seed=2)
    device = case.truth["bodies"]["device"]
    assert device.moving and device.pose_noise_nm == pytest.approx(0.9)
    se = case.table.loc[case.table["true_body"] == "device"].groupby("true_particle")["x_se_nm"].first()
    assert 1 / math.sqrt(np.sum(1 / se.to_numpy() ** 2)) == pytest.approx(0.9)
    assert se.max() / se.min() > 1.5  # unequal
    np.testing.assert_allclose(device.steps_nm, 1.6)
    places = _device_frames(case).mean(axis=1)  # (T, 2) the device's centroid, no stage motion
    per_position = places.reshape(30, 3, 2)
    np.testing.assert_allclose(per_position - per_position[:, :1], 0, atol=1e-9)  # rests within a position
    steps = np.diff(per_position[:, 0], axis=0)
    np.testing.assert_allclose(
        steps, np.broadcast_to(1.6 * np.array([math.cos(0.4), math.sin(0.4)]), steps.shape), atol=1e-9
    )
    substrate = _device_frames(case, "substrate")
    np.testing.assert_allclose(substrate - substrate[:1], 0, atol=1e-9)
    assert pose_noise_ses(6, np.random.default_rng(0), (0.5, 3.0)).max() <= 3.0


def test_two_devices_step_their_own_ways():
    case = two_devices_case(step_nm=(3.0, 2.0), direction_rad=(0.0, math.pi / 2), n_positions=10, seed=4)
    assert case.truth["moving"] == ("device", "device2")
    for name, expected in (("device", (3.0, 0.0)), ("device2", (0.0, 2.0))):
        centroid = _device_frames(case, name).mean(axis=1)
        np.testing.assert_allclose(np.diff(centroid[::2], axis=0), np.tile(expected, (9, 1)), atol=1e-9)


def test_the_rotating_device_turns_by_the_stated_angle_as_a_rigid_body():
    case = rotating_device_case(total_rotation_rad=0.34, step_nm=2.0, n_positions=40, seed=6)
    device = case.truth["bodies"]["device"]
    assert device.total_rotation_rad == pytest.approx(0.34)
    np.testing.assert_allclose(np.diff(device.angle_rad), 0.34 / 39)
    places = _device_frames(case)  # (T, n, 2)
    first, last = places[0], places[-1]
    a, b = first[1:] - first[0], last[1:] - last[0]
    turn = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.sum(a * b, axis=1))
    np.testing.assert_allclose(turn, 0.34, atol=1e-9)
    gaps = lambda p: np.hypot(*(p[:, None] - p[None, :]).transpose(2, 0, 1))  # noqa: E731
    np.testing.assert_allclose(gaps(last), gaps(first), atol=1e-6)
    centre = np.asarray(device.center_nm)
    np.testing.assert_allclose(centre, first.mean(axis=0), atol=1e-9)  # it turns about its centroid
    np.testing.assert_allclose(last.mean(axis=0) - centre, (2.0 * 39, 0.0), atol=1e-6)
    full = rotating_device_case(total_rotation_rad=2 * math.pi, n_positions=40, seed=6)
    full_places = _device_frames(full)
    np.testing.assert_allclose(full_places[-1], full_places[0], atol=1e-6)  # a full turn comes back
    half = full_places[40]  # position 20 of 39: turned by 20/39 of a turn
    step = np.hypot(*(full_places[2] - full_places[0]).T)
    radius = np.hypot(*(full_places[0] - full_places[0].mean(axis=0)).T)
    np.testing.assert_allclose(step, 2 * radius * math.sin(math.pi / 39), atol=1e-6)
    assert not np.allclose(half, full_places[0])


def test_the_excursions_jump_out_and_back_within_one_frame():
    case = excursion_case(excursion_nm=250.0, n_positions=20, step_nm=0.0, excursion_direction_rad=0.0, seed=7)
    frames = case.truth["excursion_frames"]
    np.testing.assert_array_equal(frames, [5, 15, 25, 35])
    assert case.truth["excursion_nm"] == 250.0 and case.truth["moving"] == ("device",)
    places = _device_frames(case)
    np.testing.assert_allclose(places[frames] - places[frames - 1], np.broadcast_to((250.0, 0.0), (4, 6, 2)))
    np.testing.assert_allclose(places[frames + 1], places[frames - 1], atol=1e-9)
    still = np.setdiff1d(np.arange(40), frames)
    np.testing.assert_allclose(places[still] - places[0], 0, atol=1e-9)
    assert len(case.truth["bodies"]["substrate"].particles) == 10
