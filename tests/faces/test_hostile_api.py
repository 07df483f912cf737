"""Hostile input on the API and the command line's file outputs (issue 26): a mask is not pixels,
``compare_devices`` says what a steps table needs, ``first_n`` is a count, and two ``localize``
runs on one file cannot both write it."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin import InputError, localize, simulate
from napari_mems_kin.io.ome import write_ome_tiff
from napari_mems_kin.kinematics.compare import compare_devices

PIXEL_NM = 46.82
SRC = str(Path(__file__).resolve().parents[2] / "src")


def test_localize_refuses_a_mask_as_analyze_and_fit_rois_do():
    mask = np.zeros((3, 32, 32), bool)
    mask[:, 10:13, 10:13] = True
    with pytest.raises(InputError, match="pixels of type bool cannot be localized"):
        localize(mask, pixel_size_nm=PIXEL_NM)


def steps(n: int = 20, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    return pd.DataFrame({"kind": ["step"] * n, "step_nm": 50 + rng.normal(0, 2, n)})


@pytest.mark.parametrize(
    "a, words",
    [
        ([1.0, 2.0, 3.0], "not list"),
        (None, "not NoneType"),
        (pd.DataFrame({"x": [1.0, 2.0]}), "needs the columns kind and step_nm"),
    ],
)
def test_compare_devices_says_what_a_steps_table_is(a, words):
    with pytest.raises(InputError, match=words):
        compare_devices(a, steps())
    with pytest.raises(InputError, match=words):
        compare_devices(steps(), a)


@pytest.mark.parametrize("first_n", [-1, 0, 1, 2.5, True])
def test_first_n_is_a_count_of_at_least_two_steps(first_n):
    with pytest.raises(InputError, match="first_n"):
        compare_devices(steps(), steps(seed=1), first_n=first_n)
    full = compare_devices(steps(), steps(seed=1), first_n=19)
    assert full == compare_devices(steps().iloc[:19], steps(seed=1).iloc[:19])  # the first 19: none dropped


def test_two_localize_runs_on_one_file_cannot_both_write_it(tmp_path):
    data, _ = simulate("small", n_positions=150, seed=3)
    stack = tmp_path / "stack.ome.tif"
    write_ome_tiff(stack, data, data.shape, data.dtype, PIXEL_NM)
    out = tmp_path / "fits.csv"
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    command = [sys.executable, "-m", "napari_mems_kin.cli", "localize", str(stack), "--out", str(out)]
    first = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lock = tmp_path / ".fits.csv.lock"
    end = time.monotonic() + 120
    while not lock.exists() and first.poll() is None and time.monotonic() < end:  # the first holds the lock
        time.sleep(0.01)
    assert lock.exists(), first.communicate()
    second = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120, check=False)
    first_out, first_err = first.communicate(timeout=300)
    assert first.returncode == 0, first_err[-2000:]
    lines = [line for line in second.stderr.splitlines() if line.startswith("napari-mems-kin:")]
    assert second.returncode == 2 and len(lines) == 1, second.stderr[-2000:]
    assert "another run" in lines[0] or "already exists" in lines[0], lines[0]
    assert pd.read_csv(out)["frame"].nunique() == 300  # the first's, whole
