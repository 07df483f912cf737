"""The inputs real users produce, fed to the whole pipeline: a clear message or a flagged, still
correct result, and nothing the user made is modified."""

import dataclasses
import hashlib
import json
import math
import re

import numpy as np
import pandas as pd
import pytest
import tifffile

from napari_mems_kin import (
    InputError,
    analyze,
    displacement_precision,
    fit_rois,
    localization_precision,
    localize,
    simulate,
)
from napari_mems_kin.cli import main
from napari_mems_kin.io.ome import write_ome_tiff
from napari_mems_kin.io.transactions import atomic_write_text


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
    with pytest.raises(InputError, match="saturated.*absolute_threshold"):
        analyze(data, pixel_size_nm=PIXEL_NM, threshold="global")
    for options in (dict(absolute_threshold=15 + 3500 / 4), {}):  # the local threshold finds them as they are
        result = analyze(data, pixel_size_nm=PIXEL_NM, **options)
        flagged = result.localizations[result.localizations["flags"].str.contains("saturated")]
        assert len(flagged) == stack.shape[0] and (flagged["particle"] == -1).all()
        assert result.summary["n_device_particles"] == truth.parameters.n_particles - 1
        assert result.summary["step_mean_nm"] == pytest.approx(true_step_mean(truth), abs=1.0)


def test_a_particle_that_bleaches_and_one_that_leaves_the_field():
    stack, truth = simulate(
        "small",
        n_positions=30,
        seed=4,
        bleach_particles=(1,),
        bleach_start_frame=20,
        bleach_time_constant_frames=2.0,
        **QUIET,
    )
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


@pytest.mark.parametrize(
    "options, words",
    [
        (dict(k=0), "k = 0"),
        (dict(min_area=0), "min_area"),
        (dict(connectivity=6), "connectivity"),
        (dict(estimator="bayes"), "estimator"),
        (dict(frames_per_position=0), "frames_per_position"),
        (dict(max_link_distance_nm=-5), "max_link_distance_nm"),
        (dict(camera_gain_adu_per_photon=0), "gain"),
        (dict(frames=(30, 10)), "frames"),
        (dict(margin_px=-1), "margin"),
        (dict(first_n=0), "first_n"),
    ],
)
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


@pytest.mark.parametrize(
    "call, words",
    [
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
    ],
)
def test_the_api_refuses_nonsense_numbers(call, words):
    with pytest.raises(InputError, match=words):
        call()


def test_the_api_still_takes_good_numbers():
    assert fit_rois(ROIS)["status"].notna().all()
    assert localization_precision(160, 46.82, 257000, 15) == pytest.approx(0.42, abs=0.01)
    assert localization_precision(160, 46.82, [257000, 1e4], 15, n_particles=10).shape == (2,)


@pytest.mark.parametrize(
    "content, words",
    [
        (b"kind,distance_nm\nstep,abc\nstep,def\n", "distance_nm 'abc' in data row 1 is not a number"),
        (b"kind,distance_nm\n", "at least 2 steps"),
        (b"", "is empty"),
        (bytes(range(256)) * 8, "not a text file"),
        (b"\xff\xfe\x00k", "not a text file"),
        (b"kind,distance_nm\nstep,inf\nstep,5\nstep,6\n", "distance_nm inf nm in data row 1 is not a step"),
        (b"kind,distance_nm\nstep,5\nstep,1e308\nstep,6\n", "distance_nm 1e\\+308 nm in data row 2"),
        (b"a,b\n1,2\n", "lacks the kind and distance_nm columns"),
        (b'kind,distance_nm\n"open\n', "not a steps table"),
    ],
)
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


# -- fuzz: parameter files, flag values and simulation settings (issue 13) ------------------------
# Every call either succeeds with finite parameters or is refused: InputError in-process, exit 2
# and exactly one stderr line without a traceback from the command line.

from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from napari_mems_kin.cli import _parameters, _simulation_overrides, build_parser  # noqa: E402
from napari_mems_kin.config.parameters import GROUPS, Parameters, read_parameter_file, spec_of  # noqa: E402
from napari_mems_kin.simulation.parameters import SIMULATION_SPECS, SimulationParameters, simulation_parameters  # noqa: E402

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
NAMES = Parameters.names()
HOSTILE_WORDS = [
    "nan",
    "NaN",
    "inf",
    "-inf",
    "Infinity",
    "1e308",
    "-1e308",
    "1e-300",
    "1e999",
    "9",
    "abc",
    "",
    "auto",
    "none",
    "null",
    "true",
    "0",
    "-1",
    "99999999999999999999",
    "0x10",
    "1_000",
    " 5 ",
    "[1,2]",
    "[[1,2],[3,4],[5,6]]",
    "1,2,3,4",
    "4,4,1,1",
    "0:",
    ":5",
    "5:2",
    "a\nb",
    "\u2028",
    "[" * 50,
    "{}",
    "[nan, 1]",
]
HOSTILE = st.recursive(
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(2**70), 2**70),
        st.booleans(),
        st.none(),
        st.text(max_size=8),
        st.sampled_from(HOSTILE_WORDS),
    ),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=12,
)


def plausible(spec):
    """Values of the kind and range of ``spec`` (or near it), so that successes are drawn too."""
    low = -1e6 if spec.low is None else spec.low
    high = 1e6 if spec.high is None else spec.high
    if spec.kind in ("float", "pair"):
        number = st.floats(low, high, exclude_min=spec.low_open, exclude_max=spec.high_open)
        return number if spec.kind == "float" else st.tuples(number, number)
    if spec.kind in ("int", "shape", "indices"):
        whole = st.integers(int(math.ceil(low)), int(min(high, 10**6)))
        return {"int": whole, "shape": st.tuples(whole, whole), "indices": st.lists(whole, max_size=3)}[spec.kind]
    if spec.kind == "choice":
        return st.sampled_from(spec.choices)
    if spec.kind == "bool":
        return st.booleans()
    if spec.kind == "frames":
        return st.tuples(st.integers(-5, 50), st.none() | st.integers(-5, 50))
    if spec.kind == "phase":
        return st.sampled_from(["auto", 0, 1, 2])
    if spec.kind == "fits":
        return st.lists(st.tuples(*[st.integers(0, 300)] * 5), max_size=3)
    if spec.kind == "name":
        return NAME
    if spec.kind == "bodies":
        return st.lists(st.tuples(NAME, RECTANGLE), max_size=3, unique_by=lambda body: body[0])
    if spec.kind == "pairs":
        return st.lists(st.tuples(NAME, NAME), max_size=3)
    return RECTANGLE if spec.kind == "region" else st.lists(RECTANGLE, max_size=3)


RECTANGLE = st.tuples(*[st.floats(-10, 300)] * 4)
NAME = st.sampled_from(["device", "substrate", "arm", "body2", "a b", ""])


def is_finite(value):
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, (tuple, list)):
        return all(is_finite(v) for v in value)
    return True


def assert_all_finite(params):
    for f in dataclasses.fields(params):
        assert is_finite(getattr(params, f.name)), (f.name, getattr(params, f.name))


def assert_one_line(message):
    assert len(message.splitlines()) == 1 and "Traceback" not in message, message


@st.composite
def parameter_files(draw):
    if draw(st.integers(0, 9)) == 0:  # now and then not JSON at all
        return draw(st.binary(max_size=64))
    keys = draw(
        st.lists(
            st.sampled_from(NAMES + ["frames_per_postion", "pixel_size", "K", "", "phase_used"]),
            max_size=6,
            unique=True,
        )
    )
    values = {key: draw(plausible(spec_of(key)) if key in NAMES and draw(st.booleans()) else HOSTILE) for key in keys}
    document = {"version": "0", "parameters": values} if draw(st.booleans()) else values
    return json.dumps(document, allow_nan=True).encode()


@FUZZ
@given(data=parameter_files())
def test_fuzz_parameter_files(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "params.json"
    path.write_bytes(data)
    try:
        values = read_parameter_file(path)
    except InputError as error:
        event("refused")
        assert_one_line(str(error))
        return
    event("accepted")
    assert_all_finite(Parameters.from_mapping(values))  # what was read is accepted, and finite


@st.composite
def flag_values(draw):
    name = draw(st.sampled_from(NAMES))
    spec = spec_of(name)
    if draw(st.booleans()):  # of its kind and range (or near it)
        if spec.kind == "regions":  # one region per flag
            text = ",".join(repr(v) for v in draw(RECTANGLE))
        elif spec.kind == "fits":  # one fit per flag
            text = ",".join(str(v) for v in draw(st.tuples(*[st.integers(0, 300)] * 5)))
        elif spec.kind == "bodies":  # one body per flag
            text = f"{draw(NAME)}=" + ",".join(repr(v) for v in draw(RECTANGLE))
        elif spec.kind == "pairs":  # one pair per flag
            text = f"{draw(NAME)}:{draw(NAME)}"
        else:
            text = spec.to_text(draw(plausible(spec)))
    else:
        text = draw(st.sampled_from(HOSTILE_WORDS) | st.text(max_size=10) | st.floats().map(repr))
    return spec.flag, text


@FUZZ
@given(flags=st.lists(flag_values(), min_size=1, max_size=3))
def test_fuzz_flag_values(tmp_path_factory, capsys, flags):
    out = tmp_path_factory.mktemp("fuzz") / "out"
    argv = ["analyze", "missing.tif", "--out", str(out), *(f"{flag}={text}" for flag, text in flags)]
    try:  # the parse and check layer: a refusal or finite parameters
        params = _parameters(build_parser().parse_args(argv), GROUPS)
    except InputError as error:
        event("refused")
        assert_one_line(str(error))
    else:
        event("accepted")
        assert_all_finite(params)
    capsys.readouterr()
    assert main(argv) == 2  # and from the command line: the stack is missing, so always refused
    captured = capsys.readouterr()
    assert_one_line(captured.err)
    assert captured.out == "" and not out.exists()


SIM_NAMES = sorted(SIMULATION_SPECS)


@st.composite
def simulation_settings(draw):
    name = draw(st.sampled_from(SIM_NAMES + ["photns", "n_position"]))
    if name in SIMULATION_SPECS and draw(st.booleans()):
        value = draw(plausible(SIMULATION_SPECS[name]))
        text = json.dumps(list(value) if isinstance(value, tuple) else value)
    else:
        text = draw(st.sampled_from(HOSTILE_WORDS) | st.text(max_size=10) | HOSTILE.map(json.dumps))
    return f"{name}={text}"


@FUZZ
@given(items=st.lists(simulation_settings(), min_size=1, max_size=3))
def test_fuzz_simulation_settings(tmp_path_factory, items):
    argv = ["simulate", "--preset", "small", "--out", str(tmp_path_factory.mktemp("fuzz") / "out")]
    for item in items:
        argv += ["--set", item]
    try:  # the check layer only: an accepted setting may legitimately take minutes to render
        params = simulation_parameters("small", **_simulation_overrides(build_parser().parse_args(argv)))
    except InputError as error:
        event("refused")
        assert_one_line(str(error))
    else:
        event("accepted")
        assert isinstance(params, SimulationParameters)
        assert_all_finite(params)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    k=st.floats(1.5, 8.0),
    significance=st.floats(3.0, 12.0),
    uncertainty=st.floats(0.0, 2.0),
    gain=st.none() | st.floats(0.5, 5.0),
)
def test_fuzz_end_to_end_good_values_give_finite_results(
    tmp_path_factory, run, capsys, k, significance, uncertainty, gain
):
    folder = tmp_path_factory.mktemp("e2e")
    stack, _ = run
    write_stack(folder / "stack.tif", stack[:12])
    flags = [f"--k={k!r}", f"--significance={significance!r}", f"--pixel-size-uncertainty={uncertainty!r}"]
    if gain is not None:
        flags += [f"--camera-gain={gain!r}", "--camera-offset=100"]
    code, _, err = cli(["analyze", folder / "stack.tif", "--out", folder / "out", "--no-figures", *flags], capsys)
    event(f"exit {code}")
    if code != 0:
        assert code == 2
        assert_one_line(err)
        return
    summary = json.loads((folder / "out" / "summary.json").read_text())
    assert all(is_finite(v) for v in summary["parameters"].values())
    assert math.isfinite(summary["pixel_size_nm"]) and summary["parameters"]["k"] == pytest.approx(k)
