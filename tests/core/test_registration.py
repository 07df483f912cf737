"""Registration: ICP's rotation of a constellation."""

import numpy as np
import pytest

from napari_mems_kin.registration import rigid_icp


def test_icp_recovers_a_rotation_with_shuffled_points():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(10, 2)) * 5000
    source -= source.mean(axis=0)
    angle = 1234e-6
    c, s = np.cos(angle), np.sin(angle)
    target = source @ np.array([[c, s], [-s, c]])
    theta, residual = rigid_icp(source, target[rng.permutation(10)])
    assert theta == pytest.approx(angle, abs=1e-12) and residual < 1e-9
