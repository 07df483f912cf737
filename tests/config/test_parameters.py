"""The one parameter model: every field declared once, and every door checks it the same way."""

import dataclasses
import json
import re

import numpy as np
import pytest

from napari_mems_kin import InputError, Parameters, analyze, localize, simulate
from napari_mems_kin.cli import build_parser, main
from napari_mems_kin.config.parameters import GROUPS, read_parameter_file, spec_of
from napari_mems_kin.io.ome import write_ome_tiff

FIELDS = [f.name for f in dataclasses.fields(Parameters)]
WIDGETS = {"calibration", "detect", "fit", "constellation", "inspector", "trajectory"}

#: a value other than the default for every field, valid on a 3-frames-per-position stack
NON_DEFAULT = dict(
    pixel_size_nm=46.8,
    pixel_size_uncertainty_nm=0.2,
    camera_offset_adu=1.5,
    camera_gain_adu_per_photon=1.1,
    calibration="calib.json",
    channel="gray",
    threshold="global",
    significance=7.0,
    background_tile_px=24,
    k=4.5,
    min_area=8,
    connectivity=4,
    background="mean",
    absolute_threshold=None,
    margin_px=3,
    exclude_edge=True,
    hot_pixel_factor=None,
    estimator="wlsq",
    psf="integrated",
    xtol=2e-6,
    ftol=2e-6,
    max_iterations=80,
    frames=(3, 57),
    saturation_adu=60000.0,
    sigma_tolerance=0.6,
    merged_area_factor=2.5,
    batch_frames=7,
    frames_per_position=3,
    phase=0,
    device_roi=None,
    roi_frame=5,
    reference_rois=(),
    bodies=(("shuttle", (1.0, 2.0, 30.0, 40.0)), ("arm", ((0.0, 0.0), (9.0, 0.0), (9.0, 9.0)))),
    substrate="arm",
    relative=(("arm", "shuttle"),),
    registration="icp",
    reference_correction="rigid",
    weighting="none",
    max_link_distance_nm=450.0,
    mode="actuator",
    frame_interval_s=0.25,
    first_n=12,
    transient_fraction=0.4,
    transient_min_steps=3,
    excluded_fits=((9, 1, 2, 3, 4),),
)


def test_every_field_is_declared_with_its_spec():
    assert set(NON_DEFAULT) == set(FIELDS)
    flags = set()
    for name in FIELDS:
        spec = spec_of(name)
        assert spec.group in GROUPS and spec.widget in WIDGETS, name
        assert spec.flag.startswith("--") and spec.label and spec.help, name
        flags.add(spec.flag)
    assert len(flags) == len(FIELDS)  # one flag per field


@pytest.mark.parametrize("name", FIELDS)
def test_every_field_has_a_flag_in_the_help_of_analyze_and_batch(name, capsys):
    spec = spec_of(name)
    for command in ("analyze", "batch"):
        with pytest.raises(SystemExit):
            build_parser().parse_args([command, "--help"])
        assert spec.flag in capsys.readouterr().out, (command, name)


@pytest.mark.parametrize("name", FIELDS)
def test_text_round_trips_defaults_and_other_values(name):
    spec = spec_of(name)
    default = getattr(Parameters(), name)
    other = NON_DEFAULT[name]
    for value in (default, other):
        assert spec.from_text(name, spec.to_text(value)) == spec.check(name, value)


def test_non_default_values_are_all_accepted_and_differ():
    params = Parameters(**NON_DEFAULT)
    changed = set(params.changed())
    # absolute_threshold and the regions keep their defaults here (a stack-specific value)
    assert changed == set(FIELDS) - {"absolute_threshold", "device_roi", "reference_rois"}
    assert Parameters.from_mapping(json.loads(json.dumps(params.to_dict()))) == params


@pytest.mark.parametrize(
    "values, words",
    [
        ({"frames_per_postion": 2}, "unknown parameter 'frames_per_postion'; did you mean 'frames_per_position'"),
        ({"k": "abc"}, r"k = 'abc': expected a number, 1 < value <= 1000"),
        ({"min_area": "9"}, "min_area = '9': expected a whole number, 1 <= value <= 1e\\+06 px"),
        ({"min_area": 2.5}, "min_area = 2.5: expected a whole number"),
        ({"k": 0.5}, "k = 0.5: expected a number, 1 < value"),
        ({"pixel_size_nm": 1e308}, "pixel_size_nm = 1e\\+308: expected a number, 0.1 <= value <= 100000 nm, or null"),
        ({"k": None}, "k = null: expected a number"),
        ({"connectivity": 6}, "connectivity = 6: expected one of 8, 4"),
        ({"exclude_edge": "yes"}, "exclude_edge = 'yes': expected true or false"),
        ({"frames": 5}, "frames = 5: expected a frame range"),
        ({"device_roi": "abc"}, "device_roi = 'abc': expected a rectangle"),
        ({"device_roi": [5, 5, 1, 1]}, "X1 > X0"),
        ({"reference_rois": 5}, "reference_rois = 5: expected a list of rectangles"),
        ({"excluded_fits": [[1, 2, 3]]}, "each fit is"),
        ({"phase": 2}, "phase = 2: expected auto or a frame index from 0 to 1"),
        ({"max_link_distance_nm": float("nan")}, "max_link_distance_nm = nan"),
    ],
)
def test_a_bad_parameter_file_is_one_line_naming_the_key_and_nothing_changes(tmp_path, capsys, values, words):
    stack, _ = simulate("small", n_positions=3, seed=1)
    write_ome_tiff(tmp_path / "stack.ome.tif", stack, stack.shape, stack.dtype, 46.82)
    (tmp_path / "params.json").write_text(json.dumps(values))
    out = tmp_path / "out"
    assert (
        main(["analyze", str(tmp_path / "stack.ome.tif"), "--out", str(out), "--params", str(tmp_path / "params.json")])
        == 2
    )
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert re.search(words, err), err
    assert not out.exists()
    with pytest.raises(InputError, match=words):
        read_parameter_file(tmp_path / "params.json")


def test_files_that_are_not_parameter_files(tmp_path):
    cases = {
        "binary.json": b"\xff\xfe\x00k",
        "deep.json": b"[" * 100000 + b"]" * 100000,
        "list.json": b"[1, 2]",
        "broken.json": b'{"k": 4',
        "nested.json": b'{"k": {"value": 4}}',
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError) as caught:
            read_parameter_file(tmp_path / name)
        assert name in str(caught.value) and "\n" not in str(caught.value)


def test_flags_are_checked_like_the_file(capsys, tmp_path):
    for flags, words in (
        ([["--k", "abc"]], "k = 'abc'"),
        ([["--pixel-size", "inf"]], "pixel_size_nm = inf"),
        ([["--camera-gain", "nan"]], "camera_gain_adu_per_photon = nan"),
        ([["--absolute-threshold", "nan"]], "absolute_threshold = nan"),
        ([["--pixel-size-uncertainty", "inf"]], "pixel_size_uncertainty_nm = inf"),
    ):
        assert main(["analyze", "nofile.tif", "--out", str(tmp_path / "o"), *flags[0]]) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, err


def test_every_parameter_of_a_file_is_used_and_recorded(tmp_path):
    """A file of k=5, connectivity=4, background=mean, hot_pixel_factor=null, transient_fraction=0.3
    passes on every value, and summary.json records every field."""
    stack, _ = simulate("small", n_positions=10, seed=4)
    write_ome_tiff(tmp_path / "stack.ome.tif", stack, stack.shape, stack.dtype, 46.82)
    given = {"k": 5, "connectivity": 4, "background": "mean", "hot_pixel_factor": None, "transient_fraction": 0.3}
    (tmp_path / "params.json").write_text(json.dumps(given))
    assert (
        main(
            [
                "analyze",
                str(tmp_path / "stack.ome.tif"),
                "--out",
                str(tmp_path / "a"),
                "--params",
                str(tmp_path / "params.json"),
                "--no-figures",
            ]
        )
        == 0
    )
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert set(FIELDS) <= set(summary["parameters"])
    for key, value in given.items():
        assert summary["parameters"][key] == value, key
    api = analyze(stack, pixel_size_nm=46.82, **given)
    assert api.summary["parameters"] == summary["parameters"]
    # a summary is a parameter file: the re-run records the same parameters
    assert (
        main(
            [
                "analyze",
                str(tmp_path / "stack.ome.tif"),
                "--out",
                str(tmp_path / "b"),
                "--params",
                str(tmp_path / "a" / "summary.json"),
                "--no-figures",
            ]
        )
        == 0
    )
    again = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert again["parameters"] == summary["parameters"]
    # flags given on the command line win over the file
    assert (
        main(
            [
                "analyze",
                str(tmp_path / "stack.ome.tif"),
                "--out",
                str(tmp_path / "c"),
                "--params",
                str(tmp_path / "params.json"),
                "--k",
                "6",
                "--connectivity",
                "8",
                "--no-figures",
            ]
        )
        == 0
    )
    flagged = json.loads((tmp_path / "c" / "summary.json").read_text())["parameters"]
    assert flagged["k"] == 6 and flagged["connectivity"] == 8 and flagged["background"] == "mean"


def test_excluded_fits_are_left_out_and_recorded():
    stack, _ = simulate("small", n_positions=8, seed=2)
    table = localize(stack, pixel_size_nm=46.82)
    keys = [tuple(int(v) for v in table.loc[i, ["frame", "roi_x0", "roi_y0", "roi_x1", "roi_y1"]]) for i in (3, 17)]
    result = analyze(stack, pixel_size_nm=46.82, excluded_fits=keys + [(999, 0, 0, 1, 1)])
    status = result.localizations["status"]
    assert (status == "excluded").sum() == 2
    assert sorted(map(tuple, result.summary["parameters"]["excluded_fits"])) == sorted(keys + [(999, 0, 0, 1, 1)])
    assert any("match no fit" in m for m in result.messages)
    assert np.isfinite(result.summary["step_mean_nm"])


def test_localize_takes_no_analysis_options():
    with pytest.raises(InputError, match="unknown parameter 'frames_per_position' here"):
        localize(np.zeros((2, 20, 20)), pixel_size_nm=46.82, frames_per_position=2)


def test_a_summary_read_back_works_and_its_nulls_are_explained(tmp_path, capsys):
    stack, _ = simulate("small", n_positions=3, seed=1)
    path = tmp_path / "stack.ome.tif"
    write_ome_tiff(path, stack, stack.shape, stack.dtype, 46.82)
    assert main(["analyze", str(path), "--out", str(tmp_path / "a"), "--no-figures", "--k", "5"]) == 0
    summary = tmp_path / "a" / "summary.json"
    assert read_parameter_file(summary)["k"] == 5.0  # the tool's own summary reads back
    data = json.loads(summary.read_text())
    data["parameters"]["pixel_size_uncertainty_nm"] = None  # what an older run wrote for a NaN
    (tmp_path / "old.json").write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["analyze", str(path), "--out", str(tmp_path / "b"), "--params", str(tmp_path / "old.json")]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1, err
    assert "pixel_size_uncertainty_nm is null in this summary's parameters" in err and "remove it" in err


@pytest.mark.parametrize("pixel_nm", [1e-300, 1e308])
def test_a_metadata_pixel_size_out_of_range_is_refused_naming_the_file(tmp_path, capsys, pixel_nm):
    stack, _ = simulate("small", n_positions=3, seed=1)
    path = tmp_path / "stack.ome.tif"
    write_ome_tiff(path, stack, stack.shape, stack.dtype, pixel_nm)
    assert main(["analyze", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "its metadata gives pixel_size_nm = " in err and "--pixel-size" in err, err
    assert main(["analyze", str(path), "--out", str(tmp_path / "o"), "--pixel-size", "46.82", "--no-figures"]) == 0
