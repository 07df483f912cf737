"""The grid calibration (issue 27, first part): simulated grids of known pitch, pixel size, rotation
and distortion, localized and fitted as a lattice; its uncertainty checked by Monte Carlo, its
choices (distortion model, anisotropy) and its refusals."""

import json

import numpy as np
import pandas as pd
import pytest
import tifffile

from napari_mems_kin import localize
from napari_mems_kin.calibration.lattice import fit_grid
from napari_mems_kin.cli import main
from napari_mems_kin.errors import InputError
from napari_mems_kin.simulation.grid import simulate_grid

CAMERA = dict(camera_offset_adu=100, camera_gain_adu_per_photon=2)


def _fit(**grid):
    stack, truth = simulate_grid(**grid)
    return fit_grid(localize(stack, **CAMERA), truth.pitch_nm, stack.shape[1:]), truth


def test_the_pixel_size_is_within_its_uncertainty_over_pitches_rotations_and_distortions():
    rng = np.random.default_rng(7)
    z, relative = [], []
    for run in range(24):
        grid = dict(
            pitch_nm=float(rng.choice([1500.0, 2000.0, 3000.0])),
            rotation_rad=float(rng.uniform(-0.3, 0.3)),
            k1=float(rng.choice([0.0, 5e-4, 2e-3, -1e-3])),
            lattice=str(rng.choice(["square", "hexagonal"])),
            shift_px=tuple(rng.uniform(-3, 3, 2)),
            seed=run,
        )
        fit, truth = _fit(**grid)
        z.append((fit.pixel_size_nm - truth.pixel_size_nm[0]) / fit.pixel_size_uncertainty_nm)
        relative.append(fit.pixel_size_uncertainty_nm / truth.pixel_size_nm[0])
        assert abs(fit.rotation_rad - grid["rotation_rad"]) < 5 * fit.rotation_se_rad + 1e-9
    z = np.abs(np.array(z))
    assert np.mean(z < 2) >= 0.9  # the 95 % interval (k = 2) covers the truth (60 runs: 0.95, sd(z) 0.99)
    assert max(relative) < 5e-4  # under 0.05 % of the pixel for a 20-frame grid


def test_distortion_is_taken_when_there_and_undone_to_the_points_precision():
    fit, truth = _fit(k1=2e-3, seed=3)
    assert fit.model in ("k1", "k1k2", "k1k2c") and fit.parameters["k1"] == pytest.approx(2e-3, rel=0.05)
    before, after = np.hypot(*fit.residual_rms_before_nm), np.hypot(*fit.residual_rms_nm)
    assert before > 3 * after
    precision_nm = np.hypot(*np.nanmedian(fit.points[["x_se_px", "y_se_px"]].to_numpy(), axis=0)) * fit.pixel_size_nm
    assert after < 1.5 * precision_nm  # what is left is the points' own scatter
    plain, _ = _fit(k1=0.0, seed=4)
    assert plain.model == "none" and "not taken" in plain.tests[0]


def test_an_anisotropic_pixel_is_found_and_both_sizes_given():
    fit, _ = _fit(pixel_size_nm=(46.82, 46.95), seed=5)
    assert fit.anisotropic and fit.anisotropy_p_value < 0.01
    assert fit.pixel_size_x_nm == pytest.approx(46.82, abs=0.005) and fit.pixel_size_y_nm == pytest.approx(
        46.95, abs=0.005
    )
    square, _ = _fit(seed=6)
    assert not square.anisotropic and square.pixel_size_x_nm == square.pixel_size_y_nm == square.pixel_size_nm


def _fits_of(xy: np.ndarray, n_frames: int = 5) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    return pd.concat(
        pd.DataFrame(
            {"frame": f, "x_px": xy[:, 0] + rng.normal(0, 0.01, len(xy)), "y_px": xy[:, 1], "status": "converged"}
        )
        for f in range(n_frames)
    )


def test_bad_grids_are_refused_in_one_line():
    _, truth = simulate_grid(n_frames=1)
    xy = truth.points[["x_px", "y_px"]].to_numpy()
    shape = (400, 400)
    with pytest.raises(InputError, match="too few grid points: 9 found"):
        fit_grid(_fits_of(xy[:9]), 2000.0, shape)
    with pytest.raises(InputError, match="implies 46.8.? nm a pixel, not the nominal 100"):
        fit_grid(_fits_of(xy), 2000.0, shape, nominal_pixel_size_nm=100.0)
    holes = np.ones(len(xy), bool)
    middle = np.hypot(*(xy - xy.mean(axis=0)).T) < 120
    holes[middle] = False  # a patch missing in the middle
    with pytest.raises(InputError, match="missing in patches"):
        fit_grid(_fits_of(xy[holes]), 2000.0, shape)
    rng = np.random.default_rng(1)
    scattered = rng.uniform(20, 380, (80, 2))
    with pytest.raises(InputError, match="not a lattice|neither a square nor a hexagonal"):
        fit_grid(_fits_of(scattered), 2000.0, shape)
    with pytest.raises(InputError, match="the grid is square"):
        fit_grid(_fits_of(xy), 2000.0, shape, lattice="hexagonal")


def test_calibrate_writes_calib_json_and_refuses_to_overwrite(tmp_path, capsys):
    stack, truth = simulate_grid(k1=1e-3, seed=8)
    path = tmp_path / "grid.tif"
    tifffile.imwrite(path, stack)
    out = tmp_path / "calib.json"
    argv = ["calibrate", str(path), "--pitch-nm", "2000", "--camera-offset", "100", "--camera-gain", "2"]
    assert main([*argv, "--out", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["pixel_size_nm"] == pytest.approx(46.82, abs=3 * record["pixel_size_uncertainty_nm"])
    assert record["distortion_model"] in ("k1", "k1k2", "k1k2c") and record["n_points"] >= 64
    assert len(record["covariance"]) == len(record["parameter_names"]) == len(record["parameters"])
    assert record["input_sha256"] and record["frame_shape_px"] == [400, 400] and record["version"]
    assert "wrote" in capsys.readouterr().out
    assert main([*argv, "--out", str(out)]) == 2  # no overwrite unasked
    assert "already exists" in capsys.readouterr().err
    assert main([*argv[:3], "-5", "--out", str(tmp_path / "c.json")]) == 2
    assert "not a positive number of nm" in capsys.readouterr().err
