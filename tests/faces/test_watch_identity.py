"""``watch`` is bound to the file it began with: a file replaced, cut short or rewritten under it is a
clear stop with the frames read before saved as partial (or a restart with
``--restart-on-replace``), never a mix of two files; a page chain that loops is refused, and a
frame too large for memory is refused as ``analyze`` refuses it."""

import json
import os
import struct
import threading

import numpy as np
import pandas as pd
import pytest
import tifffile

from napari_mems_kin import simulate
from napari_mems_kin.cli import main
from napari_mems_kin.io.growing import GrowingTiff, SourceChanged
from napari_mems_kin.results import stack_sha256
from napari_mems_kin.watch import LiveAnalysis

PIXEL_NM = 46.82
POLL = 0.02


@pytest.fixture(scope="module")
def stacks():
    first, _ = simulate("small", n_positions=5, seed=3)  # 10 frames
    second, _ = simulate("small", n_positions=20, seed=4)  # 40 frames, another device
    return first, second


def pages(path, frames) -> None:
    with tifffile.TiffWriter(path) as tw:
        for frame in frames:
            tw.write(frame, contiguous=False, metadata=None)


def test_a_file_replaced_by_another_stops_with_the_old_frames_only(tmp_path, stacks):
    first, second = stacks
    path, other = tmp_path / "acq.tif", tmp_path / "other.tif"
    pages(path, first)
    pages(other, second)
    live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
    live.poll()
    assert live.n_frames == 10
    os.replace(other, path)
    assert live.follow(poll_s=POLL, idle_timeout_s=5.0) == "changed"
    assert "replaced by another file after 10 frames read" in str(live.changed)
    result = live.finish()
    assert result.localizations["frame"].max() == 9 and live.n_frames == 10  # none of the new file's
    assert result.summary["input_sha256"] == stack_sha256(first)  # the pixels read, not the new file
    assert any(message.startswith("partial: ") for message in result.messages)


def test_a_file_cut_short_stops_and_keeps_its_frames_read_before(tmp_path, stacks):
    _, second = stacks
    path = tmp_path / "acq.tif"
    pages(path, second[:20])
    live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
    live.poll()
    assert live.n_frames == 20
    with open(path, "r+b") as handle:  # cut in place: the inode stays
        handle.truncate(os.path.getsize(path) // 3)
    assert live.follow(poll_s=POLL, idle_timeout_s=5.0) == "changed"
    assert "cut from" in str(live.changed) and "after 20 frames read" in str(live.changed)
    assert live.finish().localizations["frame"].max() == 19


def test_a_file_rewritten_in_place_is_seen(tmp_path, stacks):
    first, second = stacks
    path = tmp_path / "acq.tif"
    pages(path, first)
    source = GrowingTiff(path)
    assert len(source.poll()) == 10
    rewritten = tmp_path / "rewritten.tif"
    pages(rewritten, second[:10])  # the same shape and type: the same header, other pixels
    with open(path, "r+b") as handle:
        handle.write(rewritten.read_bytes())
    with pytest.raises(SourceChanged, match="rewritten in place after 10 frames read"):
        source.poll()


def _watch(tmp_path, path, *extra):
    return main(
        [
            "watch",
            str(path),
            "--out",
            str(tmp_path / "out"),
            "--pixel-size",
            str(PIXEL_NM),
            "--poll",
            str(POLL),
            "--idle-timeout",
            "3",
            "--no-figures",
            *extra,
        ]
    )


class _Replacer:
    """Replaces ``path`` by ``other`` once the watch has read ``path``'s frames (a spy on the poll,
    so the test does not depend on the machine's speed)."""

    def __init__(self, monkeypatch, path, other, frames: int) -> None:
        self.done = threading.Event()
        original = GrowingTiff.poll

        def poll(source, limit=None, max_bytes=None, reuse=False):
            got = original(source, limit, max_bytes, reuse)
            if source.n_taken >= frames and not self.done.is_set():
                os.replace(other, path)
                self.done.set()
            return got

        monkeypatch.setattr(GrowingTiff, "poll", poll)


def test_cli_watch_saves_a_partial_result_and_exits_2_in_one_line(tmp_path, stacks, monkeypatch, capsys):
    first, second = stacks
    path, other = tmp_path / "acq.tif", tmp_path / "other.tif"
    pages(path, first)
    pages(other, second)
    replacer = _Replacer(monkeypatch, path, other, 10)
    code = _watch(tmp_path, path)
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("napari-mems-kin:")]
    assert replacer.done.is_set()  # (the result's notes, printed as analyze prints them, come before)
    assert code == 2 and len(err) == 1 and "replaced by another file" in err[0] and "saved as partial" in err[0], err
    saved = pd.read_csv(tmp_path / "out" / "localizations.csv")
    assert saved["frame"].max() == 9
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["input_sha256"] == stack_sha256(first)


def test_cli_watch_restarts_on_replace_and_ends_as_analyze_on_the_new_file(tmp_path, stacks, monkeypatch, capsys):
    first, second = stacks
    path, other, copy = tmp_path / "acq.tif", tmp_path / "other.tif", tmp_path / "copy.tif"
    pages(path, first)
    pages(other, second)
    pages(copy, second)
    _Replacer(monkeypatch, path, other, 10)
    assert _watch(tmp_path, path, "--restart-on-replace") == 0, capsys.readouterr().err
    assert "starting over" in capsys.readouterr().out
    argv = ["analyze", str(copy), "--out", str(tmp_path / "batch"), "--pixel-size", str(PIXEL_NM), "--no-figures"]
    assert main(argv) == 0
    for name in ("localizations.csv", "poses.csv", "steps.csv"):
        assert (tmp_path / "out" / name).read_bytes() == (tmp_path / "batch" / name).read_bytes(), name


@pytest.mark.parametrize("target", ["first", "itself"])
def test_a_page_chain_that_loops_is_refused_in_one_line(tmp_path, stacks, capsys, target):
    first, _ = stacks
    path = tmp_path / "loop.tif"
    pages(path, first[:4])
    with tifffile.TiffFile(path) as tif:
        offsets = [page.offset for page in tif.pages]
        tiff = tif.tiff
    # the last IFD's next pointer, patched to the first page or to itself
    with open(path, "r+b") as handle:
        handle.seek(offsets[-1])
        (tagno,) = struct.unpack(tiff.tagnoformat, handle.read(tiff.tagnosize))
        handle.seek(offsets[-1] + tiff.tagnosize + tagno * tiff.tagsize)
        handle.write(struct.pack(tiff.offsetformat, offsets[0] if target == "first" else offsets[-1]))
    code = _watch(tmp_path, path)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "points back to an earlier page" in err[0], err


def test_watch_refuses_a_frame_too_large_for_memory_as_analyze_does(tmp_path, capsys):
    path = tmp_path / "huge.tif"
    tifffile.imwrite(path, shape=(65535, 65535), dtype=np.uint16)  # a header; the pixels never written
    code = _watch(tmp_path, path)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "65535" in err[0] and "working memory" in err[0], err
