"""Hostile tables, YAML, protocols and parameter files (issue 26): each is refused early, in one line
and exit 2, or read as it should be; nothing hangs, nothing blows up memory, no number is silently
wrong. Every file is built in the test."""

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_tables import PICASSO_DTYPE, write_picasso_by_hand  # the same directory (rootdir-relative import)

from napari_mems_kin.cli import main
from napari_mems_kin.errors import InputError
from napari_mems_kin.io.files import available_memory_bytes
from napari_mems_kin.io.tables import BYTES_PER_ROW
from napari_mems_kin.untrusted import safe_yaml_documents, shown

HEADER = '"id","frame","x [nm]","y [nm]","sigma [nm]","intensity [photon]","offset [photon]","uncertainty [nm]"\n'
SRC = str(Path(__file__).resolve().parents[2] / "src")
ROW = (0, 10.0, 20.0, 1500.0, 1.2, 1.2, 30.0, 0.05, 0.04, 0.0, 4000.0)


def csv_table(path: Path, rows) -> Path:
    path.write_text(HEADER + "".join(",".join(map(str, (i + 1, *row))) + "\n" for i, row in enumerate(rows)))
    return path


def refused(capsys, argv, words) -> None:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("napari-mems-kin:")]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err[-2000:]
    assert words in lines[0], lines[0]


def analyze_argv(table, tmp_path, *extra):
    return ["analyze", table, "--out", tmp_path / "out", "--no-figures", *extra]


GOOD = [(1, 1000.0, 2000.0, 150.0, 900.0, 10.0, 5.0), (2, 1010.0, 2000.0, 150.0, 900.0, 10.0, 5.0)]


@pytest.mark.parametrize(
    "row, words",
    [
        ((1e12, 1000.0, 2000.0, 150.0, 900.0, 10.0, 5.0), "frames"),  # np.arange of 1e12 frames: 7.3 TiB
        ((1e9, 1000.0, 2000.0, 150.0, 900.0, 10.0, 5.0), "frames"),
        ((1e19, 1000.0, 2000.0, 150.0, 900.0, 10.0, 5.0), "frames"),  # beyond int64
        ((1e300, 1000.0, 2000.0, 150.0, 900.0, 10.0, 5.0), "frames"),
        ((1, 1e300, 2000.0, 150.0, 900.0, 10.0, 5.0), "beyond"),  # the ROI boxes overflowed int64
        ((1, 1000.0, 2000.0, 1e300, 900.0, 10.0, 5.0), "beyond"),  # sigma
        ((1, 1000.0, 1e306 * 1000, 150.0, 900.0, 10.0, 5.0), "no finite y"),  # inf
    ],
)
def test_thunderstorm_values_no_camera_has_are_refused(tmp_path, capsys, row, words):
    table = csv_table(tmp_path / "t.csv", [GOOD[0], row])
    refused(capsys, analyze_argv(table, tmp_path, "--pixel-size", "100"), words)


def test_a_frame_with_more_localizations_than_a_field_holds_is_refused(tmp_path, capsys):
    rows = [(1, 1000.0 + i % 1000, 2000.0 + i // 1000, 150.0, 900.0, 10.0, 5.0) for i in range(100_001)]
    refused(capsys, analyze_argv(csv_table(tmp_path / "t.csv", rows), tmp_path, "--pixel-size", "100"), "frame 0 holds")


def _run(argv, timeout=120):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run(
        [sys.executable, "-m", "napari_mems_kin.cli", *map(str, argv)],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,  # a hang fails here instead of holding the suite
        check=False,
    )


@pytest.mark.parametrize("kind", ["fifo", "dev_zero"])
def test_a_protocol_that_is_a_fifo_or_dev_zero_is_never_read(tmp_path, kind):
    table = csv_table(tmp_path / "t.csv", GOOD)
    protocol = tmp_path / "t-protocol.txt"
    if kind == "fifo":
        os.mkfifo(protocol)
    else:
        protocol.symlink_to("/dev/zero")
    given = _run(["analyze", table, "--out", tmp_path / "given", "--pixel-size", "100"])  # ends: no hang
    assert given.returncode in (0, 2) and "Traceback" not in given.stderr and "protocol" not in given.stderr, (
        given.stderr[-2000:]
    )
    asked = _run(["analyze", table, "--out", tmp_path / "out"])
    lines = [line for line in asked.stderr.splitlines() if line.startswith("napari-mems-kin:")]
    assert asked.returncode == 2 and len(lines) == 1 and "pixel" in lines[0], asked.stderr[-2000:]


def test_a_protocol_pixel_size_of_true_is_not_1_nm(tmp_path, capsys):
    table = csv_table(tmp_path / "t.csv", GOOD)
    (tmp_path / "t-protocol.txt").write_text('ThunderSTORM\n{"cameraSettings": {"pixelSize": true}}\n')
    refused(capsys, analyze_argv(table, tmp_path), "carries no pixel size")


YAML_FRAMES = "Frames: {frames}\nPixelsize: 100\n"


@pytest.mark.parametrize("frames", ["1000000000000", "1000000000", "true", "1e400", "10.5"])
def test_picasso_frames_that_cannot_be_are_refused(tmp_path, capsys, frames):
    path = write_picasso_by_hand(tmp_path, [ROW], yaml_text=YAML_FRAMES.format(frames=frames))
    refused(capsys, analyze_argv(path, tmp_path), "Frames")


def test_picasso_pixelsize_true_is_not_1_nm(tmp_path, capsys):
    path = write_picasso_by_hand(tmp_path, [ROW], yaml_text="Frames: 10\nPixelsize: true\n")
    refused(capsys, analyze_argv(path, tmp_path), "is not a number")


def test_yaml_nested_20000_deep_and_a_billion_laughs_are_refused_at_once(tmp_path, capsys):
    deep = write_picasso_by_hand(tmp_path, [ROW], yaml_text="Frames: " + "[" * 20000 + "]" * 20000 + "\n", name="deep")
    refused(capsys, analyze_argv(deep, tmp_path), "nested")
    laughs = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    laughs += [f"{chr(98 + i)}: &{chr(98 + i)} [*{chr(97 + i)}" + f",*{chr(97 + i)}" * 8 + "]" for i in range(8)]
    bomb = write_picasso_by_hand(tmp_path, [ROW], yaml_text="\n".join(laughs) + "\nPixelsize: *i\nFrames: 10\n")
    refused(capsys, analyze_argv(bomb, tmp_path), "alias")


def test_a_refused_value_is_never_formatted_whole():
    assert len(shown("x" * 10**7)) <= 60 and len(shown(list(range(10**6)))) < 40
    with pytest.raises(InputError, match="alias"):
        safe_yaml_documents("a: &a [1, 2]\nb: *a\n", "test.yaml")


def _picasso_with_field(tmp_path, name: str, dtype) -> Path:
    fields = [(n, dtype if n == name else t) for n, t in PICASSO_DTYPE]
    rows = np.zeros(2, dtype=fields)
    rows["x"] = 10.0 if name != "x" else rows["x"]
    rows["y"] = 20.0
    path = tmp_path / "odd_locs.hdf5"
    with h5py.File(path, "w") as handle:
        handle.create_dataset("locs", data=rows)
    (tmp_path / "odd_locs.yaml").write_text("Frames: 10\nPixelsize: 100\n")
    return path


@pytest.mark.parametrize("dtype, words", [(("<f4", (2,)), "expected one real number"), ("<c16", "<c16")])
def test_picasso_fields_that_are_not_one_real_number_are_refused(tmp_path, capsys, dtype, words):
    refused(capsys, analyze_argv(_picasso_with_field(tmp_path, "x", dtype), tmp_path), words)


def test_a_picasso_frame_beyond_int64_is_refused(tmp_path, capsys):
    path = _picasso_with_field(tmp_path, "frame", "<u8")
    with h5py.File(path, "r+") as handle:
        locs = handle["locs"][()]
        locs["frame"][1] = 2**63 + 5
        locs["x"] = 10.0
        handle["locs"][...] = locs
    refused(capsys, analyze_argv(path, tmp_path), "frames")


def test_a_picasso_bomb_of_unwritten_chunks_is_refused_before_it_is_read(tmp_path, capsys):
    path = tmp_path / "bomb_locs.hdf5"
    with h5py.File(path, "w") as handle:
        handle.create_dataset("locs", shape=(10**8,), dtype=PICASSO_DTYPE, chunks=(1000,), compression="gzip")
    (tmp_path / "bomb_locs.yaml").write_text("Frames: 10\nPixelsize: 100\n")
    assert path.stat().st_size < 100_000
    available = available_memory_bytes()
    if available is None or 10**8 * BYTES_PER_ROW < available:
        pytest.skip("this machine could hold 1e8 rows")
    refused(capsys, analyze_argv(path, tmp_path), "declares 100000000 localizations")


def test_a_picasso_yaml_that_is_a_fifo_is_refused_without_blocking(tmp_path):
    path = write_picasso_by_hand(tmp_path, [ROW], yaml_text=None, name="fifo")
    os.mkfifo(tmp_path / "fifo.yaml")
    done = _run(["analyze", path, "--out", tmp_path / "out"])
    lines = [line for line in done.stderr.splitlines() if line.startswith("napari-mems-kin:")]
    assert done.returncode == 2 and len(lines) == 1 and "not a regular file" in lines[0], done.stderr[-2000:]


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "huge"])
def test_params_that_are_a_fifo_a_device_or_huge_are_refused(tmp_path, kind):
    params = tmp_path / "params.json"
    if kind == "fifo":
        os.mkfifo(params)
    elif kind == "dev_zero":
        params.symlink_to("/dev/zero")
    else:
        params.write_text('{"k": 3, "pad": "' + "x" * (2 << 20) + '"}')
    table = csv_table(tmp_path / "t.csv", GOOD)
    done = _run(["analyze", table, "--out", tmp_path / "out", "--pixel-size", "100", "--params", params])
    lines = [line for line in done.stderr.splitlines() if line.startswith("napari-mems-kin:")]
    assert done.returncode == 2 and len(lines) == 1, done.stderr[-2000:]
    assert ("not a regular file" if kind != "huge" else "more than a parameter file holds") in lines[0], lines[0]


def test_an_ome_tiff_declaring_a_billion_planes_is_refused_before_they_are_listed(tmp_path, capsys):
    import tifffile

    path = tmp_path / "one_page.ome.tif"
    tifffile.imwrite(path, np.zeros((1, 32, 32), np.uint16), ome=True)
    with tifffile.TiffFile(path) as tif:
        xml = tif.ome_metadata
    assert 'SizeT="1"' in xml
    tifffile.tiffcomment(path, xml.replace('SizeT="1"', 'SizeT="1000000000"').encode())
    refused(capsys, ["analyze", path, "--out", tmp_path / "out", "--pixel-size", "100"], "declares 1000000000 planes")


def test_a_picasso_frame_holding_more_than_a_field_is_refused_before_the_other_fields_are_read(tmp_path):
    """100 001 localizations in frame 0 (unwritten chunks read as zeros), each row carrying 8 kB of
    another field: the frame numbers are read and refused alone, never the 800 MB of rows."""
    path = tmp_path / "dense_locs.hdf5"
    wide = np.dtype([*PICASSO_DTYPE, ("pad", "<f4", (2000,))])
    with h5py.File(path, "w") as handle:
        handle.create_dataset("locs", shape=(100_001,), dtype=wide, chunks=(64,), compression="gzip")
    (tmp_path / "dense_locs.yaml").write_text("Frames: 10\nPixelsize: 100\n")
    # the child's own peak: VmHWM of its memory after exec (getrusage's maxrss would also count the
    # parent's pages at the fork, the whole test process)
    script = (
        "import sys; from napari_mems_kin.cli import main; "
        f"code = main(['analyze', {str(path)!r}, '--out', {str(tmp_path / 'out')!r}, '--no-figures']); "
        "peak = [line.split()[1] for line in open('/proc/self/status') if line.startswith('VmHWM:')][0]; "
        "print('peak_kB', peak); sys.exit(code)"
    )
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "frame 0 holds 100001 localizations" in done.stderr, done.stderr[-2000:]
    peak_mb = int(done.stdout.split("peak_kB")[1]) / 1024
    assert peak_mb < 600, f"{peak_mb:.0f} MB: the rows were read"
