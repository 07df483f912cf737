"""Steps and rests: the frames-per-position and phase checks."""

import numpy as np
import pytest

from napari_mems_kin import InputError, analyze, simulate

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)


def test_inconsistent_frames_per_position_and_bad_options():
    stack, _ = simulate("paper", n_positions=30, seed=6, **QUIET)
    with pytest.raises(InputError, match="frames-per-position 3 does not match.*2 frames per position"):
        analyze(stack, pixel_size_nm=PIXEL_NM, frames_per_position=3)
    with pytest.raises(InputError, match="pixel size"):
        analyze(stack)
    with pytest.raises(InputError, match="phase = 5: expected auto or a frame index from 0 to 1"):
        analyze(stack, pixel_size_nm=PIXEL_NM, phase=5)
    with pytest.raises(InputError, match="unknown parameter 'frames_per_positon'; did you mean 'frames_per_position'"):
        analyze(stack, pixel_size_nm=PIXEL_NM, frames_per_positon=2)
    with pytest.raises(InputError, match="--phase 1 does not match.*--phase 0"):
        analyze(stack, pixel_size_nm=PIXEL_NM, phase=1)
    with pytest.raises(InputError, match="whole number"):
        analyze(stack, pixel_size_nm=PIXEL_NM, frames_per_position=2.5)
    assert analyze(stack, pixel_size_nm=PIXEL_NM, frames_per_position=2.0, phase=0.0).summary["n_steps"] == 29
    one_each = analyze(stack[::2], pixel_size_nm=PIXEL_NM, frames_per_position=1)
    assert one_each.summary["n_rests"] == 0 and any("no rest pairs" in m for m in one_each.messages)
    late = stack.copy()
    late[10:] = np.median(stack[0]).astype(stack.dtype)
    with pytest.raises(InputError, match="found in 10 of 60 frames"):
        analyze(late, pixel_size_nm=PIXEL_NM)
