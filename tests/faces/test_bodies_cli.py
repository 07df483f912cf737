"""Bodies from the command line (issue 23): `--body NAME=REGION`, `--substrate NAME` and
`--relative A:B` on a ThunderSTORM table of two devices beside references, and the files they
write (bodies.csv, body_poses.csv, body_steps.csv, relative_poses.csv)."""

import json

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin.cli import main
from napari_mems_kin.io.tables import write_thunderstorm_csv
from napari_mems_kin.simulation import motion_cases as mc


def _box(case, body: str, pad_px: float = 5.0) -> str:
    """A rectangle X0,Y0,X1,Y1 (px) around a body's particles on the first frame."""
    first = case.table[(case.table["frame"] == 0) & (case.table["true_body"] == body)]
    x0, y0 = first[["x_px", "y_px"]].min() - pad_px
    x1, y1 = first[["x_px", "y_px"]].max() + pad_px
    return f"{x0:.1f},{y0:.1f},{x1:.1f},{y1:.1f}"


@pytest.fixture(scope="module")
def two_devices(tmp_path_factory):
    case = mc.two_devices_case(step_nm=(3.0, 2.0), seed=7)
    folder = tmp_path_factory.mktemp("two")
    columns = [c for c in case.table.columns if c not in ("true_body", "true_particle")]
    csv = write_thunderstorm_csv(case.table[columns], folder / "two.csv", case.pixel_size_nm)
    return case, csv


def test_named_bodies_and_their_relative_pose(two_devices, tmp_path, capsys):
    """Both devices drawn and named; `--relative left:right` gives right's pose in left's frame,
    whose steps are right's own minus left's."""
    case, csv = two_devices
    out = tmp_path / "out"
    argv = ["analyze", str(csv), "--out", str(out), "--pixel-size", "100", "--no-figures"]
    argv += ["--body", f"left={_box(case, 'device')}", "--body", f"right={_box(case, 'device2')}"]
    argv += ["--relative", "left:right"]
    assert main(argv) == 0
    bodies = pd.read_csv(out / "bodies.csv").set_index("body")
    assert set(bodies.index) == {"left", "right", "substrate"}
    assert bodies.loc["substrate", "role"] == "substrate"
    assert (bodies.loc[["left", "right"], "role"] == "moving").all()
    assert bodies.loc["left", "particles"] == 5 and bodies.loc["right", "particles"] == 5
    poses = pd.read_csv(out / "body_poses.csv")
    assert set(poses["body"]) == {"left", "right"}
    relative = pd.read_csv(out / "relative_poses.csv")
    assert set(relative["reference_body"]) == {"left"} and set(relative["body"]) == {"right"}
    # right's travel in left's frame: right's own (2 nm x 39 along y) less left's (3 nm x 39 along x)
    start, end = relative[["x_nm", "y_nm"]].iloc[:4].mean(), relative[["x_nm", "y_nm"]].iloc[-4:].mean()
    travel = np.hypot(*(end - start))
    assert travel == pytest.approx(np.hypot(3.0 * 39, 2.0 * 39), rel=0.1)
    summary = json.loads((out / "summary.json").read_text())
    assert [name for name, _ in summary["parameters"]["bodies"]] == ["left", "right"]
    assert set(summary["bodies"]) == {"left", "right", "substrate"}


def test_substrate_by_name_and_refusals(two_devices, tmp_path, capsys):
    """`--substrate` names a drawn body; a name drawn nowhere, or a `--relative` to no body, is
    refused in one line with exit 2 and no traceback."""
    case, csv = two_devices
    out = tmp_path / "out"
    base = ["analyze", str(csv), "--out", str(out), "--pixel-size", "100", "--no-figures"]
    drawn = ["--body", f"left={_box(case, 'device')}", "--body", f"right={_box(case, 'device2')}"]
    assert main([*base, *drawn, "--substrate", "left"]) == 0  # right measured against left
    bodies = pd.read_csv(out / "bodies.csv").set_index("body")
    assert bodies.loc["left", "role"] == "substrate" and bodies.loc["right", "role"] == "moving"
    everything = ["--reference-roi", "0,0,1000,1000"]  # the whole field: nothing left to measure
    capsys.readouterr()
    assert main([*base, "--force", *everything]) == 2
    assert "nothing is left to measure" in capsys.readouterr().err
    capsys.readouterr()
    assert main([*base, "--force", "--substrate", "nowhere"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--substrate nowhere names no body drawn" in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert main([*base, "--force", "--relative", "device:ghost"]) == 2
    err = capsys.readouterr().err.strip()
    assert "ghost is no body of this run" in err and "--relative" in err
    assert main([*base, "--force", "--body", "a b=1,2,3,4"]) == 2
