"""A grid calibration applied (issue 27): ``calib.json`` read and checked, localizations undistorted
and scaled, its terms in the budget, and ``analyze --calibration`` on a device imaged through the
same distorted optics whose true pixel is not the nominal one."""

import json

import numpy as np
import pandas as pd
import pytest
import tifffile

from napari_mems_kin import analyze
from napari_mems_kin.calibration.correction import (
    apply_calibration,
    calibrated_positions_nm,
    distort_px,
    read_calibration,
    undistort_px,
)
from napari_mems_kin.calibration.lattice import CALIBRATION_KIND
from napari_mems_kin.cli import main
from napari_mems_kin.errors import InputError
from napari_mems_kin.kinematics.steps import steps_table
from napari_mems_kin.kinematics.uncertainties import calibration_uncertainties
from napari_mems_kin.simulation.grid import simulate_grid
from napari_mems_kin.simulation.simulator import simulate

SHAPE = (400, 400)
TRUE_PIXEL_NM = 46.82


def _record(names, values, covariance=None, shape=SHAPE, **extra) -> dict:
    """A calib.json's content with the given terms (the truth's, for tests of the correction)."""
    values = [float(v) for v in values]
    covariance = np.diag(np.full(len(values), 1e-12)) if covariance is None else np.asarray(covariance)
    terms = dict(zip(names, values, strict=True))
    a = terms.get("a_nm") or float(np.sqrt(terms.get("a_x_nm", 47.0) * terms.get("a_y_nm", 47.0)))
    record = {
        "kind": CALIBRATION_KIND,
        "version": "test",
        "input": "grid.tif",
        "input_sha256": "0" * 64,
        "frame_shape_px": list(shape),
        "lattice": "square",
        "pitch_nm": 2000.0,
        "pitch_uncertainty_nm": 0.0,
        "pixel_size_nm": a,
        "pixel_size_uncertainty_nm": 1e-4,
        "pixel_size_x_nm": terms.get("a_x_nm", a),
        "pixel_size_y_nm": terms.get("a_y_nm", a),
        "anisotropic": "a_x_nm" in terms,
        "distortion_model": "k1k2c"
        if "c_x_px" in terms
        else "k1k2"
        if "k2" in terms
        else ("k1" if "k1" in terms else "none"),
        "parameter_names": list(names),
        "parameters": values,
        "covariance": covariance.tolist(),
    }
    return {**record, **extra}


def _write(tmp_path, record, name="calib.json"):
    path = tmp_path / name
    path.write_text(json.dumps(record))
    return path


def test_undistortion_inverts_the_grid_model_over_the_field(tmp_path):
    names = ["theta_rad", "a_x_nm", "a_y_nm", "t_x_px", "t_y_px", "k1", "k2", "c_x_px", "c_y_px"]
    calibration = read_calibration(_write(tmp_path, _record(names, [0.01, 46.8, 46.9, 0, 0, 4e-3, -2e-3, 180, 230])))
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-20, 420, 2000), rng.uniform(-20, 420, 2000)
    back_x, back_y = undistort_px(calibration, *distort_px(calibration, x, y))
    assert np.max(np.hypot(back_x - x, back_y - y)) < 1e-9
    x_nm, y_nm = calibrated_positions_nm(calibration, *distort_px(calibration, x, y))
    np.testing.assert_allclose(x_nm, 46.8 * x, rtol=1e-12)
    np.testing.assert_allclose(y_nm, 46.9 * y, rtol=1e-12)
    table = pd.DataFrame({"x_px": x[:3], "y_px": y[:3], "x_se_px": [0.01] * 3, "y_se_px": [0.02] * 3})
    table["x_nm"], table["y_nm"] = table["x_px"] * 46.85, table["y_px"] * 46.85
    out = apply_calibration(table, calibration)
    assert list(out["x_px"]) == list(table["x_px"])  # the pixels stay as fitted
    np.testing.assert_allclose(out["x_se_nm"], 0.01 * 46.8)
    np.testing.assert_allclose(out["y_se_nm"], 0.02 * 46.9)


@pytest.mark.parametrize(
    ("content", "why"),
    [
        ("{not json", "not JSON"),
        (json.dumps({"kind": "something else"}), "not a grid calibration"),
        (json.dumps({"kind": CALIBRATION_KIND, "pixel_size_nm": 47}), "a field is missing"),
        (
            json.dumps(_record(["theta_rad", "a_nm", "t_x_px", "t_y_px"], [0, 47, 0, 0], covariance=np.eye(3))),
            "do not hold together",
        ),
        (json.dumps(_record(["theta_rad", "t_x_px", "t_y_px"], [0, 0, 0])), "do not hold together"),
    ],
)
def test_a_file_that_is_no_calibration_is_refused_in_one_line(tmp_path, content, why):
    path = tmp_path / "calib.json"
    path.write_text(content)
    with pytest.raises(InputError, match=why) as error:
        read_calibration(path)
    assert "\n" not in str(error.value) and "napari-mems-kin calibrate" in str(error.value)
    with pytest.raises(InputError, match="no such file"):
        read_calibration(tmp_path / "missing.json")


def test_a_distortion_that_folds_the_field_is_refused(tmp_path):
    names = ["theta_rad", "a_nm", "t_x_px", "t_y_px", "k1"]
    with pytest.raises(InputError, match="folds the field over"):
        read_calibration(_write(tmp_path, _record(names, [0, 47, 0, 0, -0.5])))
    with pytest.raises(InputError, match="not a positive number"):
        read_calibration(_write(tmp_path, _record(names, [0, 47, 0, 0, 0], pitch_nm=0.0)))


def test_the_fit_share_propagated_matches_monte_carlo_over_the_terms(tmp_path):
    """The budget's grid-fit row against the scatter of the mean step when the terms are drawn
    from their covariance, with a pixel size correlated with k1 as a grid fit gives it."""
    names = ["theta_rad", "a_nm", "t_x_px", "t_y_px", "k1", "k2", "c_x_px", "c_y_px"]
    values = np.array([0.0, 46.82, 0, 0, 1e-3, 0.0, 210.0, 190.0])
    sd = np.array([1e-6, 4e-3, 1e-3, 1e-3, 2e-4, 3e-4, 3.0, 3.0])
    correlation = np.eye(8)
    correlation[1, 4] = correlation[4, 1] = -0.6
    correlation[4, 5] = correlation[5, 4] = -0.8
    covariance = correlation * np.outer(sd, sd)
    calibration = read_calibration(_write(tmp_path, _record(names, values, covariance)))
    frames = np.arange(200)
    position = frames // 2
    poses = pd.DataFrame(
        {
            "frame": frames,
            "x_nm": 2000 + 47.0 * position,
            "y_nm": 12000 + 10.0 * position,
            "theta_urad": 90.0 * position,
        }
    )
    terms = calibration_uncertainties(calibration, poses, 2, 0)
    fit_u, pitch_u, unit = terms["step_mean"]
    assert unit == "nm" and pitch_u == 0 and fit_u > 0
    image = distort_px(calibration, poses["x_nm"] / 46.82, poses["y_nm"] / 46.82)
    rng = np.random.default_rng(3)
    means, curvatures = [], []
    for draw in rng.multivariate_normal(values, covariance, 400):
        x, y = calibrated_positions_nm(calibration, *image, draw)
        steps = steps_table(poses.assign(x_nm=x, y_nm=y), 2, 0)
        step = steps[steps["kind"] == "step"]
        means.append(step["step_nm"].mean())
        curvatures.append(step["dtheta_urad"].sum() / step["step_nm"].sum())  # urad/nm = rad/mm
    assert np.std(means) == pytest.approx(fit_u, rel=0.12)
    curvature_u, _, curvature_unit = terms["curvature"]
    assert curvature_unit == "rad/mm" and np.std(curvatures) == pytest.approx(curvature_u, rel=0.12)


@pytest.fixture(scope="module")
def optics(tmp_path_factory):
    """A grid and a device imaged through the same optics: true pixel 46.82 nm, k1 = 1e-3, frames
    400 x 400; the grid calibrated with ``calibrate``, the device stack beside it."""
    folder = tmp_path_factory.mktemp("optics")
    grid, _ = simulate_grid(field_shape_px=SHAPE, pixel_size_nm=TRUE_PIXEL_NM, k1=1e-3, seed=4)
    tifffile.imwrite(folder / "grid.tif", grid)
    calib = folder / "calib.json"
    camera = ["--camera-offset", "100", "--camera-gain", "2"]
    assert main(["calibrate", str(folder / "grid.tif"), "--pitch-nm", "2000", *camera, "--out", str(calib)]) == 0
    stack, truth = simulate(
        "small",
        n_positions=60,
        field_shape_px=SHAPE,
        pixel_size_nm=TRUE_PIXEL_NM,
        distortion_k1=1e-3,
        jitter_nm=0.2,
        seed=5,
    )
    tifffile.imwrite(folder / "device.tif", stack)
    return folder, calib, stack, truth


def _step_errors(result, truth) -> np.ndarray:
    """Measured minus true step along the mean direction, nm, of the device's particles' centroid
    (the point the registration follows)."""
    steps = result.steps[result.steps["kind"] == "step"]
    device = truth.particles[truth.particles["role"] == "device"]
    centroid = device.groupby("frame")[["x_nm", "y_nm"]].mean()
    direction = steps[["dx_nm", "dy_nm"]].mean().to_numpy().copy()
    direction /= np.hypot(*direction)
    true = (centroid.loc[steps["frame_b"]].to_numpy() - centroid.loc[steps["frame_a"]].to_numpy()) @ direction
    return steps[["dx_nm", "dy_nm"]].to_numpy() @ direction - true


def test_analyze_with_the_calibration_removes_the_scale_and_distortion_bias(optics, tmp_path, capsys):
    folder, calib, stack, truth = optics
    out = tmp_path / "calibrated"
    assert main(["analyze", str(folder / "device.tif"), "--calibration", str(calib), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    record = json.loads(calib.read_text())
    block = summary["calibration"]
    assert block["file"] == str(calib) and len(block["file_sha256"]) == 64
    assert block["distortion_model"] == record["distortion_model"] != "none"
    assert summary["pixel_size_nm"] == record["pixel_size_nm"]
    assert summary["parameters"]["pixel_size_uncertainty_nm"] == record["pixel_size_uncertainty_nm"]
    rows = {c["quantity"]: c for c in summary["uncertainty_budget"]["step_mean"]["components"]}
    assert rows["grid calibration: scale and distortion"]["standard_uncertainty"] > 0
    assert "grid pitch" in rows and "pixel size" not in rows
    assert block["uncertainty_shares"]["step_mean"]["grid_fit"] == pytest.approx(
        rows["grid calibration: scale and distortion"]["standard_uncertainty"]
    )
    calibrated = analyze(stack, calibration=str(calib))
    nominal = analyze(stack, pixel_size_nm=47.0)
    error, error_nominal = _step_errors(calibrated, truth), _step_errors(nominal, truth)
    se = error.std(ddof=1) / np.sqrt(len(error))
    assert abs(error.mean()) < 3 * se  # no bias left
    # the same poses at 47.00 nm a pixel: every step 0.38 % too long, and the distortion's share
    excess = (error_nominal - error).mean()
    assert excess == pytest.approx((47.0 / TRUE_PIXEL_NM - 1) * calibrated.summary["step_mean_nm"], rel=0.5)
    assert excess > 3 * se


def test_a_calibration_made_again_and_a_summary_as_parameters_are_taken(optics, tmp_path):
    folder, calib, _, _ = optics
    own = tmp_path / "calib.json"
    record = json.loads(calib.read_text())
    own.write_text(json.dumps(record))
    first = tmp_path / "first"
    assert main(["analyze", str(folder / "device.tif"), "--calibration", str(own), "--out", str(first)]) == 0
    record["pixel_size_uncertainty_nm"] *= 2  # made again: another uncertainty in the same file
    own.write_text(json.dumps(record))
    again = tmp_path / "again"
    assert (
        main(["analyze", str(folder / "device.tif"), "--params", str(first / "summary.json"), "--out", str(again)]) == 0
    )
    summary = json.loads((again / "summary.json").read_text())
    assert summary["parameters"]["pixel_size_uncertainty_nm"] == record["pixel_size_uncertainty_nm"]
    assert summary["calibration"]["file"] == str(own)


def test_a_calibration_of_other_optics_or_frames_is_refused(optics, tmp_path, capsys):
    folder, calib, stack, _ = optics
    small = tmp_path / "crop.tif"
    tifffile.imwrite(small, stack[:, :300, :300])
    base = ["analyze", "--calibration", str(calib)]
    cases = [
        ([str(small)], "made on 400x400 px frames"),
        ([str(folder / "device.tif"), "--pixel-size", "65"], "of other optics"),
        ([str(folder / "device.tif"), "--pixel-size-uncertainty", "0.1"], "give one of the two"),
    ]
    for extra, why in cases:
        argv = [base[0], *extra[:1], *base[1:], *extra[1:], "--out", str(tmp_path / "out")]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert why in err and err.count("\n") == 1
    not_json = ["analyze", str(folder / "device.tif"), "--calibration", str(folder / "grid.tif")]
    assert main([*not_json, "--out", str(tmp_path / "out")]) == 2
    assert "grid.tif" in capsys.readouterr().err  # a TIFF is no calib.json (too large to be one)


def test_watch_and_batch_take_the_calibration_and_a_rewritten_one_is_not_current(optics, tmp_path):
    from napari_mems_kin.batch import batch
    from napari_mems_kin.watch import LiveAnalysis

    folder, calib, stack, _ = optics
    expected = analyze(stack, calibration=str(calib)).summary
    live = LiveAnalysis(folder / "device.tif", calibration=str(calib))
    assert live.follow(poll_s=0.05, idle_timeout_s=0.3) == "idle"
    summary = live.finish().summary
    assert summary["calibration"]["file_sha256"] == expected["calibration"]["file_sha256"]
    assert summary["step_mean_nm"] == pytest.approx(expected["step_mean_nm"], abs=1e-9)
    own = tmp_path / "calib.json"
    own.write_bytes(calib.read_bytes())
    out = tmp_path / "batch"
    assert batch([folder / "device.tif"], out, workers=1, calibration=str(own)).loc[0, "status"] == "done"
    written = json.loads(next(out.glob("*/summary.json")).read_text())
    assert written["calibration"]["file"] == str(own.resolve())
    assert written["step_mean_nm"] == pytest.approx(expected["step_mean_nm"], abs=1e-9)
    assert batch([folder / "device.tif"], out, workers=1, calibration=str(own)).loc[0, "status"] == "skipped"
    own.write_text(calib.read_text() + "\n")  # the same numbers, other bytes: a calibration made again
    table = batch([folder / "device.tif"], out, workers=1, calibration=str(own))
    assert table.loc[0, "status"] == "failed" and "--force" in table.loc[0, "error"]  # not current: kept


def test_fits_made_at_another_pixel_size_are_taken_to_the_one_in_use():
    """The GUI fits before a calibration (or a pixel size) is taken: the analysis puts the fits'
    nm columns, eq. (1) included, at the pixel size in use, as a fit made at it would have them."""
    from napari_mems_kin import localize
    from napari_mems_kin.config.parameters import Parameters
    from napari_mems_kin.localization.localizer import at_pixel_size

    stack, _ = simulate("small", n_positions=3, seed=9)
    camera = dict(camera_offset_adu=0.0, camera_gain_adu_per_photon=1.0)
    before = localize(stack, pixel_size_nm=47.0, **camera)
    direct = localize(stack, pixel_size_nm=TRUE_PIXEL_NM, **camera)
    moved = at_pixel_size(before, Parameters(pixel_size_nm=TRUE_PIXEL_NM, **camera))
    for column in ("x_nm", "y_nm", "x_se_nm", "y_se_nm", "sigma_nm", "precision_nm"):
        np.testing.assert_allclose(moved[column], direct[column], rtol=1e-12, err_msg=column)
    assert at_pixel_size(direct, Parameters(pixel_size_nm=TRUE_PIXEL_NM, **camera)) is direct


def test_fits_without_photons_keep_eq1_unknown_and_other_tools_tables_are_rescaled():
    from napari_mems_kin import localize
    from napari_mems_kin.config.parameters import Parameters
    from napari_mems_kin.localization.localizer import at_pixel_size

    stack, _ = simulate("small", n_positions=3, seed=9)
    adu = localize(stack, pixel_size_nm=47.0)  # no gain: photons in ADU, eq. (1) unknown
    later = Parameters(pixel_size_nm=TRUE_PIXEL_NM, camera_offset_adu=0.0, camera_gain_adu_per_photon=1.0)
    assert at_pixel_size(adu, later)["precision_nm"].isna().all()
    tool = adu.drop(columns=["ssr", "noise_scale"]).assign(precision_nm=7.0)  # another tool's own precision
    moved = at_pixel_size(tool, later)
    np.testing.assert_allclose(moved["precision_nm"], 7.0 * TRUE_PIXEL_NM / 47.0, rtol=1e-12)
    np.testing.assert_allclose(moved["x_nm"], tool["x_nm"] * TRUE_PIXEL_NM / 47.0, rtol=1e-12)
