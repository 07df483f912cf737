"""The command line: simulate end to end, and one-line errors with exit status 2."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin.cli import main
from napari_mems_kin.io.stacks import open_stack


def run(argv, capsys):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_simulate_small_writes_stack_and_truth(tmp_path, capsys):
    out = tmp_path / "sim"
    code, stdout, stderr = run(
        ["simulate", "--preset", "small", "--positions", "5", "--seed", "3", "--out", out], capsys
    )
    assert code == 0, stderr
    assert "stack.ome.tif" in stdout
    stack, pixel_size_nm = open_stack(out / "stack.ome.tif")
    assert stack.shape[0] == 10 and stack.dtype == np.uint16
    assert pixel_size_nm == pytest.approx(46.82)
    poses = pd.read_csv(out / "truth_poses.csv")
    steps = pd.read_csv(out / "truth_steps.csv")
    particles = pd.read_csv(out / "truth_particles.csv")
    assert list(poses.columns[:5]) == ["frame", "position", "x_nm", "y_nm", "theta_urad"]
    assert {"camera_dx_nm", "camera_dy_nm", "camera_dtheta_urad"} <= set(poses.columns)
    assert list(steps.columns[:9]) == [
        "interval",
        "frame_a",
        "frame_b",
        "kind",
        "dx_nm",
        "dy_nm",
        "distance_nm",
        "along_nm",
        "dtheta_urad",
    ]
    assert len(particles) == 10 * 6 and len(steps) == 9
    assert (out / "truth_parameters.json").is_file()


def test_simulate_flags_and_set_reach_the_parameters(tmp_path, capsys):
    out = tmp_path / "rgb"
    code, _, stderr = run(
        [
            "simulate",
            "--preset",
            "small",
            "--positions",
            "2",
            "--rgb",
            "--references",
            "2",
            "--set",
            "read_noise_e=1.5",
            "--set",
            "drift_nm_per_frame=[1, 0]",
            "--out",
            out,
        ],
        capsys,
    )
    assert code == 0, stderr
    stack, _ = open_stack(out / "stack.ome.tif")
    assert stack.shape[-1] == 3 and stack.shape[0] == 4
    particles = pd.read_csv(out / "truth_particles.csv")
    assert (particles["role"] == "reference").sum() == 2 * 4


def test_existing_results_are_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "sim"
    assert run(["simulate", "--preset", "small", "--positions", "2", "--out", out], capsys)[0] == 0
    before = (out / "stack.ome.tif").read_bytes()
    code, _, stderr = run(["simulate", "--preset", "small", "--positions", "2", "--seed", "9", "--out", out], capsys)
    assert code == 2 and "--force" in stderr and len(stderr.strip().splitlines()) == 1
    assert (out / "stack.ome.tif").read_bytes() == before
    assert (
        run(["simulate", "--preset", "small", "--positions", "2", "--seed", "9", "--out", out, "--force"], capsys)[0]
        == 0
    )
    assert (out / "stack.ome.tif").read_bytes() != before


@pytest.mark.parametrize(
    "argv, words",
    [
        (["simulate", "--preset", "small", "--photons", "-5"], "photons"),
        (["simulate", "--preset", "small", "--particles", "0"], "n_particles"),
        (["simulate", "--preset", "small", "--set", "field_shape_px=[40,40]"], "do not fit"),
        (["simulate", "--preset", "small", "--set", "bogus"], "NAME=VALUE"),
        (["simulate", "--preset", "tiny"], "invalid choice"),
        (["simulate", "--preset", "small", "--positions", "many"], "invalid int"),
        (["simulate", "--preset", "small"], "--out"),
        (["analyze", "stack.tif", "--out", "x"], "no such file"),
        (["analyze", "stack.tif", "--out", "x", "--device-roi", "1,2,3"], "X0,Y0,X1,Y1"),
        (["analyze", "stack.tif", "--out", "x", "--phase", "first"], "--phase"),
        (["batch", "stack.tif"], "--out"),
        (["localize", "missing.tif", "--out", "x.csv"], "no such file"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, words, tmp_path, capsys):
    if "--out" not in argv and argv[0] == "simulate" and words != "--out":
        argv = argv + ["--out", tmp_path / "o"]
    code, stdout, stderr = run(argv, capsys)
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in stderr
    assert not (tmp_path / "o" / "stack.ome.tif").exists()


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    target = tmp_path / "file.txt"
    target.write_text("mine")
    code, _, stderr = run(["simulate", "--preset", "small", "--positions", "2", "--out", target], capsys)
    assert code == 2 and "is a file" in stderr
    assert target.read_text() == "mine"


def test_console_script_is_installed_and_runs(tmp_path):
    beside_python = Path(sys.executable).parent / "napari-mems-kin"
    exe = str(beside_python) if beside_python.exists() else shutil.which("napari-mems-kin")
    assert exe, "the console script napari-mems-kin is not on PATH"
    done = subprocess.run(
        [exe, "simulate", "--preset", "small", "--positions", "2", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    bad = subprocess.run(
        [exe, "simulate", "--preset", "small", "--photons", "-1", "--out", str(tmp_path / "b")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_demo_runs_and_prints_side_by_side(tmp_path, capsys):
    code, stdout, stderr = run(["demo", "--out", tmp_path / "demo"], capsys)
    assert code == 0, stderr
    assert "true" in stdout and "recovered" in stdout
    rows = {line.split()[0]: line.split()[1:] for line in stdout.splitlines() if len(line.split()) in (3, 4)}
    for key, tolerance in [
        ("step_mean_nm", 0.01),
        ("displacement_uncertainty_nm", 0.1),
        ("localization_precision_nm", 0.05),
    ]:
        true, recovered = map(float, rows[key][:2])
        assert recovered == pytest.approx(true, rel=tolerance), key
    # the curvature within its printed standard uncertainty's 95 % interval (its SE is ~15 %: a
    # 60-position path is short, the device rocks)
    true, recovered, u = map(float, rows["curvature_rad_per_mm"])
    assert abs(recovered - true) <= 2 * u and u < 0.3 * abs(true)
    assert (tmp_path / "demo" / "stack.ome.tif").is_file()
    assert (tmp_path / "demo" / "analysis" / "summary.json").is_file()
