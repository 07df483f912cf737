"""Readers verify what they read (issue 13, items 6, 10, 11 and 12): real TIFFs, damaged the way
real files are (cut short, pages of other shapes, channels, a header declaring a huge image), are
refused with one line naming what was found and what is expected; Ctrl-C ends every command with
exit 130 and one line; library warnings stay off stderr unless --verbose."""

import hashlib
import logging
import os
import signal
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import tifffile

from napari_mems_kin import InputError, simulate
from napari_mems_kin.cli import main
from napari_mems_kin.io import stacks as mio
from napari_mems_kin.io.ome import write_ome_tiff
from napari_mems_kin.io.stacks import open_stack

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)
SRC = str(Path(__file__).resolve().parents[2] / "src")


@pytest.fixture(scope="module")
def stack():
    data, _ = simulate("small", n_positions=20, seed=12, **QUIET)
    return data  # (40, 227, 247) uint16


def cli(argv, capsys):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def cut(path, fraction):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


# --- the bad files, each written the way a real one is made ----------------------------------------


def truncated_ome(path, stack):
    write_ome_tiff(path, stack, stack.shape, stack.dtype, PIXEL_NM)
    cut(path, 0.9)


def truncated_ome_at_a_third(path, stack):
    write_ome_tiff(path, stack, stack.shape, stack.dtype, PIXEL_NM)
    cut(path, 1 / 3)


def truncated_plain(path, stack):
    tifffile.imwrite(path, stack)
    cut(path, 0.9)


def truncated_compressed(path, stack):
    tifffile.imwrite(path, stack, compression="zlib", metadata={"axes": "TYX"})
    cut(path, 0.9)


def truncated_imagej(path, stack):
    tifffile.imwrite(path, stack, imagej=True, metadata={"axes": "TYX"})
    cut(path, 0.95)


def last_page_runs_past_the_end(path, stack):
    """Every page header intact, but the last page's data declared to run past the end of the file."""
    tifffile.imwrite(path, stack, compression="zlib", rowsperstrip=stack.shape[1], metadata={"axes": "TYX"})
    with tifffile.TiffFile(path) as tif:
        tag = tif.pages[-1].tags["StripByteCounts"]
        dtype, valueoffset, size = int(tag.dtype), tag.valueoffset, tif.filehandle.size
    data = bytearray(path.read_bytes())
    fmt = {3: "<H", 4: "<I", 16: "<Q"}[dtype]
    data[valueoffset : valueoffset + struct.calcsize(fmt)] = struct.pack(fmt, min(size, 65000))
    path.write_bytes(bytes(data))


def alternating_shapes(path, stack):
    with tifffile.TiffWriter(path) as tif:
        for i, frame in enumerate(stack):
            tif.write(frame if i % 2 == 0 else frame[:-3], contiguous=False)


def shape_changes_half_way(path, stack):
    with tifffile.TiffWriter(path) as tif:
        for i, frame in enumerate(stack):
            tif.write(frame if i < 30 else frame[:, :-5], metadata=None)


def one_page_of_other_shape(path, stack):
    with tifffile.TiffWriter(path) as tif:
        for i, frame in enumerate(stack):
            tif.write(frame if i != 17 else frame[:200, :200], metadata=None, compression="zlib")


def cyx_imagej(path, stack):
    tifffile.imwrite(path, stack[:2], imagej=True, metadata={"axes": "CYX"})


def cyx_ome(path, stack):
    tifffile.imwrite(path, stack[:2], ome=True, metadata={"axes": "CYX"})


def tcyx_imagej(path, stack):
    tifffile.imwrite(path, np.stack([stack[:5], stack[5:10]], axis=1), imagej=True, metadata={"axes": "TCYX"})


def yxs_two_samples(path, stack):
    tifffile.imwrite(
        path,
        np.stack([stack[0], stack[1]], axis=-1),
        photometric="minisblack",
        planarconfig="contig",
        metadata={"axes": "YXS"},
    )


def tyxs_two_samples(path, stack):
    tifffile.imwrite(
        path,
        np.stack([stack[:6], stack[6:12]], axis=-1),
        photometric="minisblack",
        planarconfig="contig",
        metadata={"axes": "TYXS"},
    )


def stack_of_stacks(path, stack):
    tifffile.imwrite(path, stack.reshape(4, 10, *stack.shape[1:]), metadata={"axes": "TZYX"})


def huge_header(path, stack):
    """A one-pixel TIFF whose header is patched to declare 2^31 x 2^31 pixels."""
    tifffile.imwrite(path, np.zeros((1, 1), np.uint8))
    data = bytearray(path.read_bytes())
    with tifffile.TiffFile(path) as tif:
        tags = [tif.pages[0].tags[name] for name in ("ImageWidth", "ImageLength")]
        places = [(int(tag.dtype), tag.offset, tag.valueoffset) for tag in tags]
    for dtype, offset, valueoffset in places:
        if dtype == 3:  # SHORT: make it a LONG
            data[offset + 2 : offset + 12] = struct.pack("<HII", 4, 1, 2**31)
        else:
            data[valueoffset : valueoffset + 4] = struct.pack("<I", 2**31)
    path.write_bytes(bytes(data))


def broken_ome_xml(path, stack):
    write_ome_tiff(path, stack, stack.shape, stack.dtype, PIXEL_NM)
    data = bytearray(path.read_bytes())
    at = data.find(b"<Pixels")
    data[at : at + 7] = b"<Pixelz"
    path.write_bytes(bytes(data))


def broken_imagej_metadata(path, stack):
    tifffile.imwrite(path, stack, imagej=True, metadata={"axes": "TYX"})
    data = bytearray(path.read_bytes())
    at = data.find(b"images=40")
    data[at : at + 9] = b"images=4x"
    path.write_bytes(bytes(data))


# builder, words the one line must hold (what was found, what is expected)
BAD_FILES = {
    "truncated_ome": (truncated_ome, ["truncated", "complete file"]),
    "truncated_ome_at_a_third": (truncated_ome_at_a_third, ["truncated", "complete file"]),
    "truncated_plain": (truncated_plain, ["truncated", "complete file"]),
    "truncated_compressed": (truncated_compressed, ["truncated", "36 page(s) readable of 40×227×247", "complete"]),
    "truncated_imagej": (truncated_imagej, ["truncated", "complete"]),
    "last_page_runs_past_the_end": (last_page_runs_past_the_end, ["truncated", "bytes", "complete file"]),
    "alternating_shapes": (
        alternating_shapes,
        ["different shapes", "20 page(s) of 227×247", "20 page(s) of 224×247", "one shape"],
    ),
    "shape_changes_half_way": (
        shape_changes_half_way,
        ["different shapes", "30 page(s) of 227×247", "10 page(s) of 227×242"],
    ),
    "one_page_of_other_shape": (one_page_of_other_shape, ["different shapes", "200×200", "one shape"]),
    "cyx_imagej": (cyx_imagej, ["channel axis C of 2", "axes CYX", "one channel"]),
    "cyx_ome": (cyx_ome, ["channel axis C of 2", "axes CYX", "one channel"]),
    "tcyx_imagej": (tcyx_imagej, ["channel axis C of 2", "axes TCYX", "one channel"]),
    "yxs_two_samples": (yxs_two_samples, ["2 samples per pixel", "axes YXS", "3 or 4 samples"]),
    "tyxs_two_samples": (tyxs_two_samples, ["2 samples per pixel", "axes TYXS", "3 or 4 samples"]),
    "stack_of_stacks": (stack_of_stacks, ["axes TZYX", "4×10×227×247", "expected frames"]),
    "huge_header": (huge_header, ["2147483648×2147483648 px", "PiB", "available"]),
    "broken_ome_xml": (broken_ome_xml, ["metadata cannot be read", "axes are unknown"]),
    "broken_imagej_metadata": (broken_imagej_metadata, ["not a readable TIFF"]),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_a_bad_file_is_refused_in_one_line(tmp_path, stack, capsys, name):
    build, words = BAD_FILES[name]
    path = tmp_path / f"{name}.tif"
    build(path, stack)
    before = digest(path)
    out = tmp_path / "out"
    code, stdout, err = cli(["analyze", path, "--out", out, "--pixel-size", PIXEL_NM], capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("napari-mems-kin: error: "), err
    assert "Traceback" not in err and "tifffile." not in err and "<" not in err.split(":", 2)[2][:1]
    for word in words:
        assert word in err, (word, err)
    assert stdout == "" and not out.exists() and digest(path) == before
    with pytest.raises(InputError):  # the API refuses it the same way
        open_stack(path)
    code, _, err = cli(["localize", path, "--out", tmp_path / "loc.csv", "--pixel-size", PIXEL_NM], capsys)
    assert code == 2 and err.count("\n") == 1 and not (tmp_path / "loc.csv").exists()


def test_good_layouts_read_as_frames(tmp_path, stack):
    """What a reader must keep accepting: grey stacks of every kind of metadata, RGB interleaved
    or planar (samples moved last), one frame, compressed pages."""
    rgb = np.zeros(stack.shape[:3] + (3,), stack.dtype)
    rgb[..., 1] = stack
    cases = {
        "ome.tif": (lambda p: write_ome_tiff(p, stack, stack.shape, stack.dtype, PIXEL_NM), stack),
        "imagej.tif": (lambda p: tifffile.imwrite(p, stack, imagej=True, metadata={"axes": "TYX"}), stack),
        "imagej_z.tif": (lambda p: tifffile.imwrite(p, stack, imagej=True, metadata={"axes": "ZYX"}), stack),
        "plain.tif": (lambda p: tifffile.imwrite(p, stack), stack),
        "pages.tif": (lambda p: [tifffile.imwrite(p, f, append=True, metadata=None) for f in stack], stack),
        "zlib.tif": (lambda p: tifffile.imwrite(p, stack, compression="zlib", metadata={"axes": "TYX"}), stack),
        "frame.tif": (lambda p: tifffile.imwrite(p, stack[0]), stack[0]),
        "rgb.ome.tif": (lambda p: write_ome_tiff(p, rgb, rgb.shape, rgb.dtype, PIXEL_NM), rgb),
        "rgb_planar.tif": (
            lambda p: tifffile.imwrite(
                p, np.moveaxis(rgb, -1, 1), photometric="rgb", planarconfig="separate", metadata={"axes": "TSYX"}
            ),
            rgb,
        ),
        "rgb_zlib.tif": (
            lambda p: tifffile.imwrite(p, rgb, photometric="rgb", compression="zlib", metadata={"axes": "TYXS"}),
            rgb,
        ),
    }
    for name, (write, expected) in cases.items():
        path = tmp_path / name
        write(path)
        data, _ = open_stack(path)
        assert tuple(data.shape) == expected.shape, name
        assert np.array_equal(np.asarray(data), expected), name


def test_memory_is_estimated_before_a_frame_is_read(tmp_path, stack, monkeypatch, capsys):
    path = tmp_path / "stack.ome.tif"
    write_ome_tiff(path, stack, stack.shape, stack.dtype, PIXEL_NM)
    monkeypatch.setattr(mio, "available_memory_bytes", lambda: 1_000_000)
    code, _, err = cli(["analyze", path, "--out", tmp_path / "out"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "227×247 px" in err and "976.6 KiB available" in err and not (tmp_path / "out").exists()


def test_device_region_outside_the_image_or_empty(tmp_path, stack, capsys):
    path = tmp_path / "stack.ome.tif"
    write_ome_tiff(path, stack, stack.shape, stack.dtype, PIXEL_NM)
    for flag, region, words in [
        ("--device-roi", "1000,1000,1100,1100", ["lies outside the image", "247×227 px"]),
        ("--device-roi", "-50,-50,-1,-1", ["lies outside the image", "247×227 px"]),
        ("--reference-roi", "300,0,400,10", ["--reference-roi 300,0,400,10 lies outside the image"]),
        ("--device-roi", "0,0,5,5", ["holds no particle", "particle tracks found start within"]),
    ]:
        out = tmp_path / f"out{region}"
        code, _, err = cli(["analyze", path, "--out", out, f"{flag}={region}", "--no-figures"], capsys)
        assert code == 2 and err.count("\n") == 1 and "longest" not in err, err
        assert all(word in err for word in words), err
        assert not out.exists()


# --- batch at the door --------------------------------------------------------------------------


@pytest.mark.parametrize("address", ["foo://bar:::", "tcp://bar:::", "", "tcp://[::1"])
def test_batch_unusable_scheduler_address(tmp_path, stack, capsys, address):
    path = tmp_path / "stack.ome.tif"
    write_ome_tiff(path, stack, stack.shape, stack.dtype, PIXEL_NM)
    code, _, err = cli(["batch", path, "--out", tmp_path / "out", "--scheduler", address], capsys)
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "--scheduler" in err and "you trust" in err


def test_batch_undecodable_file_name(tmp_path, stack, capsys):
    path = Path(os.fsdecode(os.fsencode(tmp_path) + b"/b\xff.tif"))
    write_ome_tiff(path, stack, stack.shape, stack.dtype, PIXEL_NM)
    out = tmp_path / "out"
    code, stdout, err = cli(["batch", path, "--out", out], capsys)
    assert code == 2 and err.count("\n") == 1 and "b\\xff.tif" in err and "not valid UTF-8" in err, err
    assert not out.exists()


def test_scheduler_help_warns_of_pickle(capsys):
    with pytest.raises(SystemExit):
        main(["batch", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "pickle on the wire" in text and "you trust" in text and "TLS across machines" in text


# --- library warnings ---------------------------------------------------------------------------


def test_library_warnings_stay_off_stderr_unless_verbose(tmp_path, stack, capsys, monkeypatch):
    """A library that warns while the command runs (numpy's RuntimeWarning, a logger's warning)
    adds no line; --verbose shows them."""
    import napari_mems_kin.pipeline as pipeline

    original = pipeline.analyze_stack

    def noisy(*args, **kwargs):
        np.nanmean(np.full(3, np.nan))  # RuntimeWarning: Mean of empty slice
        warnings.warn("a library's deprecation", FutureWarning, stacklevel=2)
        logging.getLogger("distributed.worker").warning("a library's log message")
        return original(*args, **kwargs)

    path = tmp_path / "stack.ome.tif"
    write_ome_tiff(path, stack, stack.shape, stack.dtype, PIXEL_NM)
    code, _, quiet = cli(["analyze", path, "--out", tmp_path / "a", "--no-figures"], capsys)
    assert code == 0
    monkeypatch.setattr(pipeline, "analyze_stack", noisy)
    code, _, err = cli(["analyze", path, "--out", tmp_path / "b", "--no-figures"], capsys)
    assert code == 0 and err == quiet
    code, _, err = cli(["analyze", path, "--out", tmp_path / "c", "--no-figures", "--verbose"], capsys)
    assert code == 0 and "Mean of empty slice" in err and "a library's deprecation" in err
    assert "a library's log message" in err


def test_tifffile_log_lines_become_the_one_line(tmp_path, stack, capfd):
    """tifffile logs a damaged file's details on stderr; they are read into our one line."""
    path = tmp_path / "cut.tif"
    truncated_compressed(path, stack)
    for verbose in ([], ["--verbose"]):
        code = main(["analyze", str(path), "--out", str(tmp_path / "out"), "--pixel-size", "46.82", *verbose])
        err = capfd.readouterr().err
        assert code == 2 and err.count("\n") == 1 and "invalid page offset" in err


def test_the_api_keeps_its_names():
    """The package imports its API lazily (the command line starts fast and takes a Ctrl-C from
    the start); the names stay the functions even after their submodules are imported, in the
    package and in the sub-packages that re-export them."""
    import napari_mems_kin
    import napari_mems_kin.localization.localizer  # noqa: F401
    import napari_mems_kin.simulation.simulator  # noqa: F401
    from napari_mems_kin import localization, simulation

    assert callable(napari_mems_kin.localize) and napari_mems_kin.localize.__name__ == "localize"
    assert callable(napari_mems_kin.simulate) and napari_mems_kin.simulate.__name__ == "simulate"
    assert localization.localize is napari_mems_kin.localize and simulation.simulate is napari_mems_kin.simulate
    for name in napari_mems_kin.__all__:
        assert getattr(napari_mems_kin, name) is not None


# --- Ctrl-C -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def long_stack(tmp_path_factory):
    """A stack that takes several seconds to analyze (800 frames, ~7 s on 2 cores), so that every
    delay below falls while it runs, the later ones while its frames are fitted; and a copy of it."""
    import shutil

    data, _ = simulate("small", n_positions=400, seed=3, **QUIET)
    folder = tmp_path_factory.mktemp("long")
    write_ome_tiff(folder / "stack.ome.tif", data, data.shape, data.dtype, PIXEL_NM)
    shutil.copyfile(folder / "stack.ome.tif", folder / "copy.ome.tif")
    return folder / "stack.ome.tif"


def _loading_numpy(pid: int) -> bool:
    """Whether process ``pid`` has begun loading numpy's compiled core: the command line is in its
    imports, past its own first lines (a sign from the process, not a guess at its speed)."""
    try:
        with open(f"/proc/{pid}/maps") as maps:
            return "_multiarray_umath" in maps.read()
    except OSError:
        return False


def interrupted(argv, delay, group=False):
    """Run the command line, press Ctrl-C after ``delay`` s (or, for ``"imports"``, once it is loading
    numpy), and return its exit status and stderr."""
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    process = subprocess.Popen(
        [sys.executable, "-m", "napari_mems_kin.cli", *map(str, argv)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    if delay == "imports":
        end = time.monotonic() + 60
        while not _loading_numpy(process.pid) and time.monotonic() < end:
            time.sleep(0.002)
    else:
        time.sleep(delay)
    if group:  # as a terminal's Ctrl-C does: every process of the group (dask's workers too)
        os.killpg(process.pid, signal.SIGINT)
    else:
        process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    return process.returncode, err.decode()


@pytest.mark.parametrize("delay", ["imports", 1.0, 1.5, 2.0, 2.6])
def test_ctrl_c_during_analyze(tmp_path, long_stack, delay):
    out = tmp_path / "out"
    code, err = interrupted(["analyze", long_stack, "--out", out], delay, group=delay != "imports" and delay > 2)
    assert code == 130 and err == "napari-mems-kin: interrupted\n", (delay, err[-2000:])
    assert not (out / "summary.json").exists()


@pytest.mark.parametrize("delay", [1.5, 4.5])  # while the local cluster starts; while a stack is analysed
def test_ctrl_c_during_batch(tmp_path, long_stack, delay):
    out = tmp_path / "out"
    stacks = [long_stack, long_stack.with_name("copy.ome.tif")]  # one after the other, ~12 s
    code, err = interrupted(["batch", *stacks, "--out", out, "--workers", "1"], delay, group=True)
    assert code == 130 and err == "napari-mems-kin: interrupted\n", err[-2000:]


def test_ctrl_c_in_a_kernel_loop_is_taken_between_frames(stack, monkeypatch):
    """Inside the frame loop a Ctrl-C only sets a flag; the KeyboardInterrupt comes between
    frames, never out of a numba kernel as a SystemError: in one thread, the frame in progress
    ends and no other begins; with the detection pool, the frames already in flight end and no
    other is queued."""
    import numba

    from napari_mems_kin import interrupt, localize

    module = sys.modules["napari_mems_kin.localization.localizer"]
    calls = []

    def pressing(cut):
        def cut_and_press(*args):
            calls.append(1)
            if len(calls) == 3:
                os.kill(os.getpid(), signal.SIGINT)  # arrives while a frame is being detected
            return cut(*args)

        return cut_and_press

    # a frame's cut, or a task's frames' in one compiled call (the default; here a frame a task)
    for name in ("_cut", "_cut_block"):
        monkeypatch.setattr(module, name, pressing(getattr(module, name)))
    threads = numba.get_num_threads()
    assert stack.shape[0] > 3 + 2 * threads
    try:
        for n_threads in sorted({1, threads}):
            numba.set_num_threads(n_threads)
            calls.clear()
            with interrupt.sigint_handler():
                with pytest.raises(KeyboardInterrupt):
                    localize(stack, pixel_size_nm=PIXEL_NM)
                assert interrupt.received()
            if n_threads == 1:
                assert len(calls) == 3  # the frame in progress ended; no other began
            else:
                assert 3 <= len(calls) <= 3 + 2 * n_threads  # only the frames in flight
    finally:
        numba.set_num_threads(threads)


@pytest.mark.parametrize("command", ["simulate", "localize", "demo"])
def test_ctrl_c_ends_every_command(tmp_path, long_stack, command):
    argv = {
        "simulate": ["simulate", "--preset", "small", "--positions", "400", "--out", tmp_path / "sim"],
        "localize": ["localize", long_stack, "--out", tmp_path / "loc.csv"],
        "demo": ["demo", "--out", tmp_path / "demo"],
    }[command]
    code, err = interrupted(argv, 1.5, group=True)
    assert code == 130 and err == "napari-mems-kin: interrupted\n", err[-2000:]
    assert not (tmp_path / "loc.csv").exists()
