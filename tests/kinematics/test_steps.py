"""Steps and rests: the frames-per-position and phase checks."""

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin import InputError, analyze, simulate
from napari_mems_kin.config.parameters import flag_words
from napari_mems_kin.kinematics.steps import check_frames_per_position, find_phase

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)


def test_inconsistent_frames_per_position_and_bad_options():
    stack, _ = simulate("paper", n_positions=30, seed=6, **QUIET)
    with pytest.raises(InputError, match="frames_per_position 3 does not match.*2 frames per position"):
        analyze(stack, pixel_size_nm=PIXEL_NM, frames_per_position=3)
    with pytest.raises(InputError, match="pixel size"):
        analyze(stack)
    with pytest.raises(InputError, match="phase = 5: expected auto or a frame index from 0 to 1"):
        analyze(stack, pixel_size_nm=PIXEL_NM, phase=5)
    with pytest.raises(InputError, match="unknown parameter 'frames_per_positon'; did you mean 'frames_per_position'"):
        analyze(stack, pixel_size_nm=PIXEL_NM, frames_per_positon=2)
    with pytest.raises(InputError, match="phase 1 does not match.*phase 0") as refused:
        analyze(stack, pixel_size_nm=PIXEL_NM, phase=1)
    assert refused.value.parameter == "phase" and refused.value.worded(flag_words).startswith("--phase 1 does not")
    with pytest.raises(InputError, match="whole number"):
        analyze(stack, pixel_size_nm=PIXEL_NM, frames_per_position=2.5)
    assert analyze(stack, pixel_size_nm=PIXEL_NM, frames_per_position=2.0, phase=0.0).summary["n_steps"] == 29
    # one frame a position and no references: a steady drift or an actuator? auto asks (issue 23)
    with pytest.raises(InputError, match="cannot be told apart"):
        analyze(stack[::2], pixel_size_nm=PIXEL_NM, frames_per_position=1)
    one_each = analyze(stack[::2], pixel_size_nm=PIXEL_NM, frames_per_position=1, mode="actuator")
    assert one_each.summary["n_rests"] == 0 and any("no rest pairs" in m for m in one_each.messages)
    late = stack.copy()
    late[10:] = np.median(stack[0]).astype(stack.dtype)
    with pytest.raises(InputError, match="found in 10 of 60 frames"):
        analyze(late, pixel_size_nm=PIXEL_NM)


# --- Pose tables built directly: the device at rest shows ~1 nm of noise per axis and steps of
# 47 +- 10 nm; one row a frame, as the pipeline gives them to the checks.


def _nominal_steps(n_positions, seed):
    """Step lengths (nm) between ``n_positions`` positions: N(47, 10), clipped at 0."""
    return np.clip(np.random.default_rng(1000 + seed).normal(47.0, 10.0, n_positions - 1), 0.0, None)


def _with_transients(steps_nm, starts, profile_nm):
    """``steps_nm`` with the steps from each of ``starts`` replaced by ``profile_nm``."""
    steps_nm = steps_nm.copy()
    for start in starts:
        steps_nm[start : start + len(profile_nm)] = profile_nm
    return steps_nm


def _poses(steps_nm, frames_per_position, seed=0, skip=0, missing=0.0, noise_nm=1.0):
    """Poses of a device stepping ``steps_nm`` (nm) along a heading of 0.3 rad.

    ``frames_per_position`` frames at each position with ``noise_nm`` of Gaussian noise per axis;
    the first ``skip`` frames are dropped (so the first frame falls mid-position) and a share
    ``missing`` of the frames, at random, has no pose (NaN).
    """
    rng = np.random.default_rng(seed)
    centre = np.repeat(np.concatenate([[0.0], np.cumsum(steps_nm)]), frames_per_position)[skip:]
    x = centre * np.cos(0.3) + rng.normal(0.0, noise_nm, len(centre))
    y = centre * np.sin(0.3) + rng.normal(0.0, noise_nm, len(centre))
    lost = rng.random(len(centre)) < missing
    x[lost] = y[lost] = np.nan
    return pd.DataFrame(
        {"frame": np.arange(len(centre)), "x_nm": x, "y_nm": y, "theta_urad": rng.normal(0.0, 70.0, len(centre))}
    )


LONG_TRANSIENTS = np.linspace(7.0, 20.0, 6)  # two of them in 29 steps: 12 steps of 7-20 nm
DOWN_TO_1_6 = np.array([1.6, 1.6, 1.6, 1.6, 1.6, 1.6, 10.0, 25.0])  # six steps at 1.6 nm, then recovery


@pytest.mark.parametrize("seed", range(10))
def test_long_transients_at_two_frames_per_position_are_accepted(seed):
    # The run: 30 positions at 2 frames each, two long transients of 7-20 nm steps.
    poses = _poses(_with_transients(_nominal_steps(30, seed), (4, 17), LONG_TRANSIENTS), 2, seed)
    assert find_phase(poses, 2) == 0
    check_frames_per_position(poses, 2, 0)


@pytest.mark.parametrize("seed", range(10))
def test_steps_down_to_1_6_nm_are_accepted(seed):
    poses = _poses(_with_transients(_nominal_steps(30, seed), (10,), DOWN_TO_1_6), 2, seed)
    assert find_phase(poses, 2) == 0
    check_frames_per_position(poses, 2, 0)
    # the same run asked as 3 frames per position is still refused
    with pytest.raises(
        InputError, match="frames_per_position 3 does not match.*the data look like 2 frames per position"
    ):
        find_phase(poses, 3)


@pytest.mark.parametrize("seed", range(5))
def test_wrong_frames_per_position_are_refused_naming_the_right_one(seed):
    two = _poses(_with_transients(_nominal_steps(30, seed), (4, 17), LONG_TRANSIENTS), 2, seed)
    with pytest.raises(
        InputError,
        match=r"frames_per_position 3 does not match.*move .* nm or more, \d+x the .* "
        "rests at 2 frames per position; the data look like 2 frames per position",
    ):
        find_phase(two, 3)
    three = _poses(_nominal_steps(30, seed), 3, seed)
    with pytest.raises(
        InputError, match="frames_per_position 2 does not match.*the data look like 3 frames per position"
    ):
        find_phase(three, 2)
    # too few: 2 on 4-frame data has rests as still as 4's, but half its 'steps' do not move
    four = _poses(_nominal_steps(20, seed), 4, seed)
    with pytest.raises(
        InputError,
        match="frames_per_position 2 does not match.*calls steps move no more than.*"
        "the data look like 4 frames per position",
    ):
        find_phase(four, 2)
    assert find_phase(four, 4) == 0


@pytest.mark.parametrize("seed", range(5))
def test_one_frame_per_position(seed):
    # Recorded at 1 frame a position: every pair a step; accepted at 1, and refused at 2, naming 1.
    one = _poses(_nominal_steps(60, seed), 1, seed)
    assert find_phase(one, 1) == 0
    with pytest.raises(
        InputError,
        match="frames_per_position 2 does not match.*rests move like its steps.*"
        "the data look like 1 frame per position",
    ):
        find_phase(one, 2)
    # Data with clear rest pairs asked as 1 frame a position: half the 'steps' would be ~1.7 nm
    # rests, halving the step sizes; taken for a mistake and refused, naming 2.
    two = _poses(_nominal_steps(30, seed), 2, seed)
    with pytest.raises(
        InputError, match="frames_per_position 1 does not match.*the data look like 2 frames per position"
    ):
        find_phase(two, 1)


@pytest.mark.parametrize("skip, frames_per_position, phase", [(1, 2, 1), (1, 3, 2), (2, 3, 1), (3, 4, 1)])
def test_phase_of_a_run_starting_mid_position(skip, frames_per_position, phase):
    steps_nm = _with_transients(_nominal_steps(30, skip), (8,), DOWN_TO_1_6)
    poses = _poses(steps_nm, frames_per_position, seed=skip, skip=skip)
    assert find_phase(poses, frames_per_position) == phase
    check_frames_per_position(poses, frames_per_position, phase)
    wrong = (phase + 1) % frames_per_position
    with pytest.raises(InputError, match=f"phase {wrong} does not match the data.*phase {phase} "):
        check_frames_per_position(poses, frames_per_position, wrong)


@pytest.mark.parametrize("seed", range(5))
def test_many_missing_poses(seed):
    steps_nm = _with_transients(_nominal_steps(30, seed), (4, 17), LONG_TRANSIENTS)
    poses = _poses(steps_nm, 2, seed, missing=0.3)
    poses.loc[20:29, ["x_nm", "y_nm"]] = np.nan  # and a stretch where the device was lost
    assert find_phase(poses, 2) == 0
    with pytest.raises(
        InputError, match="frames_per_position 3 does not match.*the data look like 2 frames per position"
    ):
        find_phase(poses, 3)
    lost = poses.assign(x_nm=np.nan, y_nm=np.nan)  # nothing to judge by: trusted
    assert find_phase(lost, 3) == 0
    check_frames_per_position(lost.iloc[:3], 2, 1)


def test_device_that_does_not_move_is_trusted():
    # Rests and steps alike are noise: nothing tells one count from another, so none is refused.
    still = _poses(np.zeros(29), 2, seed=3)
    for frames_per_position in (1, 2, 3):
        check_frames_per_position(still, frames_per_position, 0)


@pytest.mark.parametrize("depth, length", [(0.15, 8), (0.034, 12)])
def test_simulated_run_with_long_transients_is_analysed_at_two_frames_per_position(depth, length):
    # 0.15 of 47 nm: steps from 7 nm recovering over 8 steps; 0.034: down to 1.6 nm over 12.
    # Both were refused before ("... of the pairs it calls rests move like steps").
    stack, truth = simulate(
        "small", n_positions=30, n_transients=2, transient_depth=depth, transient_length_steps=length, seed=0
    )
    result = analyze(stack, pixel_size_nm=PIXEL_NM)
    assert result.summary["n_steps"] == 29 and result.summary["parameters"]["phase_used"] == 0
    assert (result.steps["kind"].to_numpy() == truth.steps["kind"].to_numpy()).all()
    true_steps = truth.steps.loc[truth.steps["kind"] == "step", "distance_nm"]
    # the short steps are there: 8 or more under 20 nm, the shortest at the depth of a ~50 nm step
    assert (true_steps < 20.0).sum() >= 8 and true_steps.min() < 50.0 * depth
