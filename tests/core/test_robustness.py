"""The inputs real users produce, fed to the whole pipeline: a clear message or a flagged, still
correct result, and nothing the user made is modified."""

import hashlib
import re

import numpy as np
import pandas as pd
import pytest
import tifffile

from napari_mems_kin import InputError, analyze, displacement_precision, fit_rois, localization_precision, localize, simulate
from napari_mems_kin.cli import main
from napari_mems_kin.io import atomic_write_text, write_ome_tiff


def write_stack(path, stack):
    write_ome_tiff(path, stack, stack.shape, stack.dtype, PIXEL_NM)

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)


@pytest.fixture(scope="module")
def run():
    return simulate("small", n_positions=20, seed=12, **QUIET)


def true_step_mean(truth):
    return truth.steps.loc[truth.steps["kind"] == "step", "distance_nm"].mean()


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def cli(argv, capsys):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_truncated_and_non_image_files(tmp_path, run, capsys):
    stack, _ = run
    good = tmp_path / "stack.tif"
    write_stack(good, stack)
    truncated = tmp_path / "truncated.tif"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 3])
    text = tmp_path / "notes.tif"
    text.write_text("this is not an image")
    for path in (truncated, text):
        before = digest(path)
        code, _, err = cli(["analyze", path, "--out", tmp_path / f"out-{path.stem}"], capsys)
        assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
        assert digest(path) == before and not (tmp_path / f"out-{path.stem}" / "summary.json").exists()


@pytest.mark.parametrize("dtype", [np.uint8, np.int32, np.float32, np.float64])
def test_other_dtypes_give_the_same_answer(run, dtype):
    stack, truth = run
    data = (stack // 16).astype(dtype) if dtype == np.uint8 else stack.astype(dtype)
    result = analyze(data, pixel_size_nm=PIXEL_NM)
    assert result.summary["step_mean_nm"] == pytest.approx(true_step_mean(truth), abs=1.0)
    with pytest.raises(InputError, match="cannot be localized"):
        analyze(stack.astype(np.complex64), pixel_size_nm=PIXEL_NM)
    with pytest.raises(InputError, match="cannot be localized"):
        analyze(stack.astype("U5"), pixel_size_nm=PIXEL_NM)


def test_nan_blank_frames_and_a_hot_pixel(run):
    stack, truth = run
    data = stack.astype(np.float64)
    data[5] = np.nan  # a dropped frame
    data[9] = np.median(stack[0])  # a blank frame
    data[:, 3, 3] = 60000.0  # a hot pixel in every frame: one pixel, opened away by min-area 9
    result = analyze(data, pixel_size_nm=PIXEL_NM)
    assert result.poses.loc[result.poses["frame"].isin([5, 9]), "x_nm"].isna().all()
    assert result.summary["n_frames_without_pose"] == 2
    assert result.summary["n_device_particles"] == truth.parameters.n_particles
    assert result.summary["step_mean_nm"] == pytest.approx(true_step_mean(truth), abs=1.0)


def test_saturated_particle_is_flagged_and_left_out(run):
    stack, truth = run
    data = stack.copy()
    first = truth.particles[truth.particles["particle"] == 0]
    for row in first.itertuples():  # one particle clipped at the 16-bit top in every frame
        y, x = int(round(row.y_px)), int(round(row.x_px))
        data[row.frame, y - 2 : y + 3, x - 2 : x + 3] = 65535
    # the clipped peak sets m, so the paper's global threshold hides the others: said, with the way out
    with pytest.raises(InputError, match="saturated.*--absolute-threshold"):
        analyze(data, pixel_size_nm=PIXEL_NM, threshold="global")
    for options in (dict(absolute_threshold=15 + 3500 / 4), {}):  # the local threshold finds them as they are
        result = analyze(data, pixel_size_nm=PIXEL_NM, **options)
        flagged = result.localizations[result.localizations["flags"].str.contains("saturated")]
        assert len(flagged) == stack.shape[0] and (flagged["particle"] == -1).all()
        assert result.summary["n_device_particles"] == truth.parameters.n_particles - 1
        assert result.summary["step_mean_nm"] == pytest.approx(true_step_mean(truth), abs=1.0)


def test_a_particle_that_bleaches_and_one_that_leaves_the_field():
    stack, truth = simulate("small", n_positions=30, seed=4, bleach_particles=(1,), bleach_start_frame=20,
                            bleach_time_constant_frames=2.0, **QUIET)
    result = analyze(stack, pixel_size_nm=PIXEL_NM)
    assert result.poses["x_nm"].notna().all()
    assert result.summary["step_mean_nm"] == pytest.approx(true_step_mean(truth), abs=1.0)
    # a particle leaving the field: crop so that the rightmost particle is cut off half way
    stack, truth = simulate("small", n_positions=30, seed=4, **QUIET)
    right = truth.particles.loc[truth.particles["frame"] == 0, "x_px"].max()
    cropped = np.ascontiguousarray(stack[:, :, : int(right) + 1])
    result = analyze(cropped, pixel_size_nm=PIXEL_NM)
    assert result.localizations["flags"].str.contains("edge").any()
    assert result.summary["step_mean_nm"] == pytest.approx(true_step_mean(truth), abs=1.5)


def test_two_particles_merging_are_flagged():
    stack, truth = simulate("small", n_positions=10, seed=6, **QUIET)
    data = stack.astype(np.float64)
    track = truth.particles[truth.particles["particle"] == 0]
    for row in track.itertuples():  # a copy of particle 0, 6 px to its right: one component
        y, x = int(round(row.y_px)), int(round(row.x_px))
        patch = stack[row.frame, y - 12 : y + 13, x - 12 : x + 13].astype(np.float64) - 15.0
        data[row.frame, y - 12 : y + 13, x - 6 : x + 19] += np.clip(patch, 0, None)
    table = localize(data, pixel_size_nm=PIXEL_NM)
    merged = table[table["flags"].str.contains("merged")]
    assert len(merged) == stack.shape[0]  # one merged fit a frame, flagged, not dropped
    assert (merged["status"].str.startswith("flagged")).all()
    assert (table.groupby("frame").size() == truth.parameters.n_particles).all()


def test_one_frame_and_an_odd_number_of_frames(run):
    stack, truth = run
    one = analyze(stack[:1], pixel_size_nm=PIXEL_NM)
    assert one.summary["n_steps"] == 0 and any("no steps" in m for m in one.messages)
    odd = analyze(stack[:-1], pixel_size_nm=PIXEL_NM)  # 39 frames, 2 per position: the last one alone
    assert odd.summary["n_frames"] == stack.shape[0] - 1
    assert odd.summary["n_steps"] == truth.parameters.n_positions - 1
    assert odd.summary["step_mean_nm"] == pytest.approx(true_step_mean(truth), abs=1.0)


def test_rgb_with_the_signal_in_another_channel(run):
    stack, truth = run
    rgb = np.zeros(stack.shape + (3,), stack.dtype)
    rgb[..., 0] = stack  # signal in red; green holds nothing
    with pytest.raises(InputError, match="no particles"):
        analyze(rgb, pixel_size_nm=PIXEL_NM)  # auto reads green, the paper's channel
    result = analyze(rgb, pixel_size_nm=PIXEL_NM, channel="red")
    assert result.summary["step_mean_nm"] == pytest.approx(true_step_mean(truth), abs=1.0)


@pytest.mark.parametrize("options, words", [
    (dict(k=0), "k = 0"), (dict(min_area=0), "min_area"), (dict(connectivity=6), "connectivity"),
    (dict(estimator="bayes"), "estimator"), (dict(frames_per_position=0), "frames_per_position"),
    (dict(max_link_distance_nm=-5), "max_link_distance_nm"), (dict(camera_gain_adu_per_photon=0), "gain"),
    (dict(frames=(30, 10)), "frames"), (dict(margin_px=-1), "margin"), (dict(first_n=0), "first_n"),
])
def test_nonsense_parameters(run, options, words):
    stack, _ = run
    with pytest.raises(InputError, match=words):
        analyze(stack, pixel_size_nm=PIXEL_NM, **options)


def test_results_are_written_atomically(tmp_path, monkeypatch):
    target = tmp_path / "poses.csv"
    target.write_text("earlier results\n")

    class Interrupted(Exception):
        pass

    def crash(self, data):  # the disk fills half way through the write
        with open(self, "wb") as handle:
            handle.write(data[: len(data) // 2])
        raise Interrupted

    monkeypatch.setattr("pathlib.Path.write_bytes", crash)
    with pytest.raises(Interrupted):
        atomic_write_text(target, pd.DataFrame({"x": range(1000)}).to_csv())
    monkeypatch.undo()
    assert target.read_text() == "earlier results\n"  # the old file whole, no half file
    assert [p.name for p in tmp_path.iterdir()] == ["poses.csv"]


def test_the_input_file_is_never_modified(tmp_path, run, capsys):
    stack, _ = run
    path = tmp_path / "stack.ome.tif"
    write_stack(path, stack)
    before = digest(path)
    assert cli(["analyze", path, "--out", tmp_path / "out"], capsys)[0] == 0
    assert cli(["localize", path, "--out", tmp_path / "loc.csv"], capsys)[0] == 0
    assert digest(path) == before
    assert tifffile.imread(path).shape == stack.shape


# -- issue 13: every number checked at the door, in the API too -----------------------------------

ROIS = np.random.default_rng(0).poisson(10.0, (3, 9, 9)).astype(np.float64)


@pytest.mark.parametrize("call, words", [
    (lambda: fit_rois(ROIS, max_iterations=0), "max_iterations = 0: expected a whole number, 1 <="),
    (lambda: fit_rois(ROIS, xtol=float("nan")), "xtol = nan: expected a number"),
    (lambda: fit_rois(ROIS, ftol=float("inf")), "ftol = inf"),
    (lambda: fit_rois(ROIS, max_iterations=True), "max_iterations = True"),
    (lambda: fit_rois(ROIS, max_iterations="9"), "max_iterations = '9'"),
    (lambda: fit_rois(ROIS, estimator="bayes"), "estimator = 'bayes'"),
    (lambda: fit_rois(ROIS.astype(np.complex128)), "rois holds complex values .* real part"),
    (lambda: fit_rois(ROIS.astype(bool)), "rois holds boolean values"),
    (lambda: fit_rois(ROIS.astype("U5")), "rois holds text values"),
    (lambda: fit_rois(ROIS, initial=np.full((3, 5), np.nan)), "initial holds NaN"),
    (lambda: localization_precision(160, 46.82, -100, 15), "photons = -100.0: expected a finite number > 0"),
    (lambda: localization_precision(160, 46.82, [1e4, np.nan], 15), "photons = nan"),
    (lambda: localization_precision(np.inf, 46.82, 1e4, 15), "sigma_nm = inf"),
    (lambda: localization_precision(160, 0.0, 1e4, 15), "pixel_nm = 0.0: expected a finite number > 0 nm"),
    (lambda: localization_precision(160, 46.82, 1e4, -1), "background_photons = -1.0"),
    (lambda: localization_precision(160, 46.82, 1e4, 15, n_particles=0), "n_particles = 0.0"),
    (lambda: localization_precision("160", 46.82, 1e4, 15), "sigma_nm = '160': expected a real number"),
    (lambda: localization_precision(160 + 1j, 46.82, 1e4, 15), "sigma_nm = .*expected a real number"),
    (lambda: localization_precision(160, 46.82, 1e4, 15, estimator="x"), "estimator = 'x'"),
    (lambda: localization_precision([1, 2], 46.82, [1, 2, 3], 15), "do not broadcast"),
    (lambda: displacement_precision(160, 46.82, -5, 15), "photons = -5.0"),
])
def test_the_api_refuses_nonsense_numbers(call, words):
    with pytest.raises(InputError, match=words):
        call()


def test_the_api_still_takes_good_numbers():
    assert fit_rois(ROIS)["status"].notna().all()
    assert localization_precision(160, 46.82, 257000, 15) == pytest.approx(0.42, abs=0.01)
    assert localization_precision(160, 46.82, [257000, 1e4], 15, n_particles=10).shape == (2,)


@pytest.mark.parametrize("content, words", [
    (b"kind,distance_nm\nstep,abc\nstep,def\n", "distance_nm 'abc' in data row 1 is not a number"),
    (b"kind,distance_nm\n", "at least 2 steps"),
    (b"", "is empty"),
    (bytes(range(256)) * 8, "not a text file"),
    (b"\xff\xfe\x00k", "not a text file"),
    (b"kind,distance_nm\nstep,inf\nstep,5\nstep,6\n", "distance_nm inf nm in data row 1 is not a step"),
    (b"kind,distance_nm\nstep,5\nstep,1e308\nstep,6\n", "distance_nm 1e\\+308 nm in data row 2"),
    (b"a,b\n1,2\n", "lacks the kind and distance_nm columns"),
    (b'kind,distance_nm\n"open\n', "not a steps table"),
])
def test_compare_refuses_a_bad_steps_table_in_one_line(tmp_path, capsys, content, words):
    good, bad = tmp_path / "a", tmp_path / "b"
    good.mkdir(), bad.mkdir()
    (good / "steps.csv").write_text("kind,distance_nm\n" + "".join(f"step,{47 + i % 3}\n" for i in range(20)))
    (bad / "steps.csv").write_bytes(content)
    code, out, err = cli(["compare", good, bad], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err and out == "", err
    assert re.search(words, err), err


def test_compare_checks_first_n_like_analyze(tmp_path, capsys):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "steps.csv").write_text("kind,distance_nm\n" + "step,47\nstep,48\n" * 5)
    for value in ("99999999999999999999", "0", "-1", "nan", "abc"):
        code, _, err = cli(["compare", tmp_path / "a", tmp_path / "b", "--first-n", value], capsys)
        assert code == 2 and len(err.splitlines()) == 1 and "--first-n" in err and "Traceback" not in err, err
    assert cli(["compare", tmp_path / "a", tmp_path / "b", "--first-n", "3"], capsys)[0] == 0
