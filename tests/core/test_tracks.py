"""Tracks and roles: which tracks are the device and which the references."""

import pytest

from napari_mems_kin import analyze, simulate

PIXEL_NM = 46.82


def test_automatic_roles_survive_drift():
    """References move with the stage drift too: roles come from rigid co-motion, not distance moved."""
    stack, truth = simulate("small", n_positions=30, seed=2, n_reference=4, drift_nm_per_frame=(3, -2))
    result = analyze(stack, pixel_size_nm=PIXEL_NM)
    assert result.summary["n_device_particles"] == 6 and result.summary["n_reference_particles"] == 4
    true_mean = truth.steps.loc[truth.steps["kind"] == "step", "distance_nm"].mean()
    assert result.summary["step_mean_nm"] == pytest.approx(true_mean, abs=1.0)
