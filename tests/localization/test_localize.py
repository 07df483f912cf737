"""Steps 1-3 on whole stacks: precision at the limit, flags, and bad input."""

import numpy as np
import pandas as pd
import pytest
import tifffile
from scipy.spatial import cKDTree

from napari_mems_kin import InputError, localization_precision, localize, simulate
from napari_mems_kin.cli import main
from napari_mems_kin.localization.schema import LOCALIZATION_COLUMNS

QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)


def errors_nm(table, truth):
    """Fitted minus true positions, nm, matching each fit to its nearest true particle."""
    out = []
    for frame, group in table.groupby("frame"):
        true = truth.particles[truth.particles["frame"] == frame][["x_nm", "y_nm"]].to_numpy()
        _, index = cKDTree(true).query(group[["x_nm", "y_nm"]].to_numpy())
        out.append(group[["x_nm", "y_nm"]].to_numpy() - true[index])
    return np.concatenate(out)


@pytest.fixture(scope="module")
def paper_stack():
    return simulate("paper", n_positions=15, seed=11, **QUIET)


def test_columns_and_every_particle_found(paper_stack):
    stack, truth = paper_stack
    table = localize(stack, pixel_size_nm=46.82)
    assert list(table.columns[: len(LOCALIZATION_COLUMNS)]) == LOCALIZATION_COLUMNS
    assert len(table) == len(truth.particles)
    assert (table["status"] == "converged").all()
    assert table["frame"].nunique() == stack.shape[0]


@pytest.mark.parametrize("estimator", ["lsq", "mle"])
def test_precision_at_the_limit_with_a_margin(paper_stack, estimator):
    stack, truth = paper_stack
    table = localize(
        stack,
        pixel_size_nm=46.82,
        margin_px=4,
        estimator=estimator,
        camera_gain_adu_per_photon=1.0,
        camera_offset_adu=0.0,
    )
    error = errors_nm(table, truth)
    limit = localization_precision(160.0, 46.82, 257000.0, 15.0, estimator=estimator)
    assert np.std(error) == pytest.approx(limit, rel=0.10)
    assert np.abs(error.mean(axis=0)).max() < 0.05
    np.testing.assert_allclose(table["precision_nm"].median(), limit, rtol=0.05)


def test_precision_at_low_signal():
    """N = 2000, sigma = 1 px: lsq within 15 % of Mortensen's formula. At sigma = 1 px only ~9
    pixels clear a quarter of the peak, so the area opening keeps components of 4 pixels."""
    stack, truth = simulate(
        "paper", n_positions=60, seed=3, photons=2000.0, sigma_nm=46.82, min_separation_nm=800.0, **QUIET
    )
    table = localize(stack, pixel_size_nm=46.82, margin_px=3, min_area=4)
    assert len(table) == len(truth.particles)
    assert (table["status"] == "converged").all()
    error = errors_nm(table, truth)
    limit = localization_precision(46.82, 46.82, 2000.0, 15.0)
    assert np.std(error) == pytest.approx(limit, rel=0.15)
    assert np.abs(error.mean(axis=0)).max() < 0.1


def test_bad_fits_are_flagged_not_dropped():
    stack, truth = simulate("small", n_positions=2, photons=2e6, bit_depth=12, **QUIET)
    table = localize(stack, pixel_size_nm=46.82)
    assert len(table) == len(truth.particles)
    assert table["flags"].str.contains("saturated").all()
    assert not (table["status"] == "converged").any()
    assert table["status"].str.startswith("flagged:saturated").any()


def test_nan_pixels_constant_and_empty_frames():
    stack, _ = simulate("small", n_positions=2, **QUIET)
    data = stack.astype(np.float64)
    data[1] = np.nan  # a blank NaN frame
    data[2] = 7.0  # an all-constant frame
    table = localize(data, pixel_size_nm=46.82)
    assert set(table["frame"]) == {0, 3}
    with_hole = stack.astype(np.float64)
    row = localize(stack[:1], 46.82).iloc[0]
    with_hole[0, int(row.y_px), int(row.x_px)] = np.inf
    flagged = localize(with_hole[:1], pixel_size_nm=46.82)
    assert flagged["status"].str.contains("nonfinite").sum() == 1
    empty = localize(np.zeros((3, 32, 32)), pixel_size_nm=46.82)
    assert empty.empty and list(empty.columns[:3]) == ["frame", "x_px", "y_px"]


def test_rgb_single_frame_and_channel_choice():
    stack, truth = simulate("small", n_positions=1, rgb=True, **QUIET)
    green = localize(stack, pixel_size_nm=46.82)
    assert len(green) == 2 * truth.parameters.n_particles
    single = localize(stack[0, ..., 1], pixel_size_nm=46.82)
    assert len(single) == truth.parameters.n_particles and (single["frame"] == 0).all()
    with pytest.raises(InputError, match="RGB"):
        localize(stack, pixel_size_nm=46.82, channel="gray")


@pytest.mark.parametrize("shape", [(10,), (1, 2, 3, 4, 5)])
def test_wrong_dimensions_are_clear_errors(shape):
    with pytest.raises(InputError, match="dimension"):
        localize(np.zeros(shape), pixel_size_nm=46.82)


def test_nonsense_options():
    with pytest.raises(InputError, match="unknown parameter 'kk' here; did you mean 'k'"):
        localize(np.zeros((2, 20, 20)), pixel_size_nm=46.82, kk=3)
    with pytest.raises(InputError, match="unknown parameter 'first_n' here"):  # an analysis option
        localize(np.zeros((2, 20, 20)), pixel_size_nm=46.82, first_n=3)
    with pytest.raises(InputError, match=r"k = 0: expected a number, 1 < value <= 1000"):
        localize(np.zeros((2, 20, 20)), pixel_size_nm=46.82, k=0)
    with pytest.raises(InputError, match="outside the stack"):
        localize(np.zeros((2, 20, 20)), pixel_size_nm=46.82, frames=(1, 9))


def test_cli_localize(tmp_path, capsys):
    stack, truth = simulate("small", n_positions=2, **QUIET)
    path = tmp_path / "plain.tif"
    tifffile.imwrite(path, stack, photometric="minisblack")  # no pixel size in the file
    out = tmp_path / "loc.csv"
    assert main(["localize", str(path), "--out", str(out)]) == 2
    assert "--pixel-size" in capsys.readouterr().err
    assert main(["localize", str(path), "--out", str(out), "--pixel-size", "46.82", "--frames", "1:3"]) == 0
    table = pd.read_csv(out)
    assert set(table["frame"]) == {1, 2} and len(table) == 2 * truth.parameters.n_particles
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not an image")
    assert main(["localize", str(junk), "--out", str(tmp_path / "j.csv"), "--pixel-size", "40"]) == 2
    assert "not a readable TIFF" in capsys.readouterr().err


def _tiny_stack(n_frames: int, seed: int = 1) -> np.ndarray:
    """Frames of 12 x 12 px, one particle each, some with two, one blank, one saturated."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:12, :12]
    spot = 800 * np.exp(-((xx - 5.5) ** 2 + (yy - 6.2) ** 2) / (2 * 1.4**2))
    stack = rng.poisson(100 + spot, size=(n_frames, 12, 12)).astype(np.uint16)
    stack[3::7, 1:3, 8:10] += 600  # a second, small spot
    stack[5] = 100
    stack[9, 5:8, 4:7] = 65535
    return stack


def test_small_frames_go_many_to_a_batch_and_give_the_frame_by_frame_table(monkeypatch):
    from napari_mems_kin.localization import localizer

    stack = _tiny_stack(2500)
    params = localizer.localize_parameters(100.0, {})
    assert localizer.frames_per_batch(params, stack.shape) == -(-localizer.MIN_BATCH_PIXELS // 144) > 2500 // 2
    assert localizer.frames_per_batch(params, (340, 460)) == params.batch_frames  # large frames: as set
    assert localizer.TASK_PIXELS // 144 > 1  # several frames a thread's task
    batched = localize(stack, pixel_size_nm=100.0)
    monkeypatch.setattr(localizer, "MIN_BATCH_PIXELS", 1)  # batches of batch_frames (64), a frame a task
    monkeypatch.setattr(localizer, "TASK_PIXELS", 1)
    assert localizer.frames_per_batch(params, stack.shape) == params.batch_frames
    pd.testing.assert_frame_equal(batched, localize(stack, pixel_size_nm=100.0), check_exact=True)
    assert batched["frame"].nunique() == 2499  # every frame but the blank one
    assert batched.loc[batched["frame"] == 9, "status"].str.contains("saturated").all()


def test_frame_medians_are_pandas_groupby_medians():
    from napari_mems_kin.localization.localizer import _frame_medians

    rng = np.random.default_rng(0)
    for trial in range(200):
        n = int(rng.integers(1, 60))
        frame = rng.integers(0, 8, n)
        if trial % 2:
            frame = np.sort(frame)
        values = rng.normal(size=n)
        values[rng.random(n) < 0.3] = np.nan  # failed fits
        if trial % 5 == 0:
            values = np.round(values)  # ties
        table = pd.DataFrame({"frame": frame, "value": values})
        medians, counts = _frame_medians(frame, values)
        grouped = table.groupby("frame")["value"]
        np.testing.assert_array_equal(medians, grouped.transform("median").to_numpy())
        np.testing.assert_array_equal(counts, grouped.transform("size").to_numpy())


def _plain_flags(table, params):
    """The flags written the plain pandas way (one reason at a time, groupby medians)."""
    by_frame = table.groupby("frame")
    median_sigma, median_area = by_frame["sigma_px"].transform("median"), by_frame["area_px"].transform("median")
    count = by_frame["frame"].transform("size")
    width, height = table["_box_width"], table["_box_height"]
    long, short = np.maximum(width, height), np.minimum(width, height)
    reasons = {
        "nonfinite": table["_nonfinite"],
        "saturated": table["_saturated"],
        "edge": table["_edge"],
        "merged": ((count >= 3) & (table["area_px"] > params.merged_area_factor * median_area))
        | ((short >= 5) & (long >= 1.3 * short) & ~table["_edge"]),
        "outside_roi": ~(
            (table["x_px"] >= table["roi_x0"] - 0.5)
            & (table["x_px"] <= table["roi_x1"] - 0.5)
            & (table["y_px"] >= table["roi_y0"] - 0.5)
            & (table["y_px"] <= table["roi_y1"] - 0.5)
        ),
        "amplitude": ~(table["amplitude"] > 0),
        "sigma": (count >= 3) & ((table["sigma_px"] / median_sigma - 1).abs() > params.sigma_tolerance),
    }
    flags = [",".join(name for name, hit in reasons.items() if hit.iloc[i]) for i in range(len(table))]
    status = [f"flagged:{f}" if s == "converged" and f else s for s, f in zip(table["status"], flags, strict=True)]
    return flags, status


def test_flags_are_the_plain_computation():
    """Every reason, alone and together, on fits with NaN, edges and unequal frames."""
    from napari_mems_kin.localization.localizer import _flag, localize_parameters

    rng = np.random.default_rng(3)
    n = 3000
    frame = np.sort(rng.integers(0, 400, n))
    x0, y0 = rng.integers(0, 100, n), rng.integers(0, 100, n)
    side = rng.integers(3, 12, n)
    table = pd.DataFrame(
        {
            "frame": frame,
            "x_px": x0 + rng.uniform(-2, side + 2),
            "y_px": y0 + rng.uniform(-2, side + 2),
            "amplitude": np.where(rng.random(n) < 0.03, np.nan, rng.normal(100, 60, n)),
            "sigma_px": np.where(rng.random(n) < 0.03, np.nan, rng.gamma(20, 0.1, n)),
            "status": rng.choice(["converged", "converged", "max_iterations", "singular"], n),
            "roi_x0": x0,
            "roi_y0": y0,
            "roi_x1": x0 + side,
            "roi_y1": y0 + side,
            "area_px": rng.integers(1, 60, n),
        }
    )
    for name, p in (("_edge", 0.05), ("_saturated", 0.03), ("_nonfinite", 0.03)):
        table[name] = rng.random(n) < p
    table["_box_width"], table["_box_height"] = rng.integers(1, 12, n), rng.integers(1, 12, n)
    params = localize_parameters(100.0, {})
    flags, status = _plain_flags(table, params)
    flagged = _flag(table.copy(), params)
    assert flagged["flags"].tolist() == flags
    assert flagged["status"].tolist() == status
    assert flagged["status"].dtype == table["status"].dtype and flagged["flags"].dtype == object
    assert not any(name.startswith("_") for name in flagged.columns)
    assert len(set(flags)) > 20  # many combinations of reasons


@pytest.mark.parametrize("given", [None, "ACTIVE"])
def test_openmp_threads_sleep_between_kernels_unless_told(given):
    """The fit's OpenMP threads wait passively (they had spun, taking CPU from the detection threads
    and from an acquisition's writer); a policy the user set is kept."""
    import os
    import subprocess
    import sys

    env = {key: value for key, value in os.environ.items() if key != "OMP_WAIT_POLICY"}
    if given is not None:
        env["OMP_WAIT_POLICY"] = given
    code = "import os, napari_mems_kin; print(os.environ['OMP_WAIT_POLICY'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == (given or "PASSIVE")
