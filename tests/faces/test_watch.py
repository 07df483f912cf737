"""Live mode: ``watch`` follows a TIFF being written, or a folder receiving TIFFs, and ends with
exactly ``analyze``'s result on the finished stack."""

import io
import json
import os
import signal
import sys
import threading
import time

import numpy as np
import pandas as pd
import pytest
import tifffile

from napari_mems_kin import analyze, simulate
from napari_mems_kin.cli import main
from napari_mems_kin.io.files import file_sha256
from napari_mems_kin.io.growing import GrowingTiff, TiffFolder
from napari_mems_kin.io.stacks import open_stack
from napari_mems_kin.results.result import stack_sha256
from napari_mems_kin.watch import LiveAnalysis, UpdateSchedule, status_line

PIXEL_NM = 46.82  # the small preset's pixel
POLL = 0.02


@pytest.fixture(scope="module")
def stack():
    frames, _ = simulate("small", n_positions=15, seed=3)
    return frames  # 30 frames of 227x246 uint16


def tiff_bytes(frames, bigtiff=False) -> bytes:
    """A TIFF of one page per frame, as an acquisition appends them (no shaped metadata)."""
    buffer = io.BytesIO()
    with tifffile.TiffWriter(buffer, bigtiff=bigtiff) as tw:
        for frame in frames:
            tw.write(frame, contiguous=False, metadata=None)
    return buffer.getvalue()


class Writer(threading.Thread):
    """Appends the frames to ``path`` one page at a time, flushed, at ``fps``; records when each
    page was complete on disk."""

    def __init__(self, path, frames, fps=100.0, after=None):
        super().__init__(daemon=True)
        self.path, self.frames, self.period, self.after = path, frames, 1.0 / fps, after
        self.written = []

    def run(self):
        with tifffile.TiffWriter(self.path) as tw:
            for index, frame in enumerate(self.frames):
                tw.write(frame, contiguous=False, metadata=None)
                tw.filehandle.flush()
                self.written.append(time.monotonic())
                if self.after is not None:
                    self.after(index)
                time.sleep(self.period)


def assert_same_result(live, batch, ignore=()):
    for name in ("localizations", "poses", "steps"):
        pd.testing.assert_frame_equal(getattr(live, name), getattr(batch, name))
    ours = {k: v for k, v in live.summary.items() if k not in ignore}
    theirs = {k: v for k, v in batch.summary.items() if k not in ignore}
    assert json.dumps(ours, sort_keys=True, default=str) == json.dumps(theirs, sort_keys=True, default=str)


def batch_analyze(path):
    pixels, _ = open_stack(path)
    return analyze(pixels, pixel_size_nm=PIXEL_NM, source=str(path), source_sha256=file_sha256(path))


def test_growing_tiff_is_followed_and_ends_as_analyze(tmp_path, stack):
    path = tmp_path / "acquisition.tif"
    path.touch()  # the acquisition has opened its file
    writer = Writer(path, stack, fps=100)
    live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
    updates = []
    writer.start()
    why = live.follow(
        poll_s=POLL,
        idle_timeout_s=0.5,
        update_interval_s=0.05,
        on_update=lambda lv, result: updates.append((lv.n_analysed, status_line(lv, result))),
    )
    writer.join()
    assert why == "idle"
    result = live.finish()
    assert_same_result(result, batch_analyze(path))
    assert len(updates) >= 2 and updates[0][0] < len(stack)  # provisional results while it was written
    assert "steps: mean" in updates[-1][1] and "sigma_x" in updates[-1][1]
    # latency from page written (the writer's clock) to pose known, and from page seen complete
    timing = live.timing
    assert len(timing) == len(stack)
    from_written = timing["pose_s"].to_numpy() - np.asarray(writer.written)
    latency = live.latency_s()
    assert np.isfinite(from_written).all() and (from_written >= 0).all()
    assert latency["n"] == len(stack) and 0 <= latency["median"] <= latency["max"] < 10
    print(
        f"\nlatency page written -> pose known: median {np.median(from_written):.3f} s, max "
        f"{from_written.max():.3f} s; seen complete -> pose known: median {latency['median']:.3f} s"
    )


def test_update_schedule_stretches_the_interval_of_slow_updates():
    now = [0.0]
    schedule = UpdateSchedule(1.0, clock=lambda: now[0])
    assert schedule.due()

    def taking(seconds):
        return lambda: now.__setitem__(0, now[0] + seconds)

    schedule.run(taking(0.1))  # quick: the next result 1 s after this one
    assert schedule.interval == 1.0 and schedule.next_due == pytest.approx(0.1 + 0.9 - 0.1)
    now[0] = 2.0
    schedule.run(taking(0.6))  # one slow update (a cold cache's, say) does not stretch it
    assert schedule.interval == 1.0 and schedule.next_due == pytest.approx(2.6 + 0.9 - 0.6)
    now[0] = 3.0
    schedule.run(taking(0.6))  # two do: the next starts 2.4 s after this one did, 0.6 s a quarter of it
    assert schedule.interval == pytest.approx(0.6 / (0.9 * 0.25))
    assert schedule.next_due - 3.0 == pytest.approx(0.6 / 0.25)
    assert schedule.sleep_s(5.0, now=4.0) == pytest.approx(schedule.next_due - 4.0)
    assert schedule.sleep_s(0.2, now=4.0) == 0.2 and schedule.sleep_s(0.2, now=10.0) == 0.0
    # an update in a thread of its own: begun, then seen ended; what it took is its CPU, given
    schedule = UpdateSchedule(1.0, clock=lambda: now[0])
    for start in (20.0, 30.0):
        now[0] = start
        schedule.begin()
        now[0] = start + 2.0  # seen ended 2 s later, beside the polls
        schedule.end(took_s=0.5)
    # stretched by its CPU, due on its wall time (the next result within the interval of the last)
    assert schedule.interval == pytest.approx(0.5 / (0.9 * 0.25)) and schedule.next_due == pytest.approx(
        32.0 + 0.9 * schedule.interval - 2.0
    )
    schedule.begin()
    now[0] += 0.1
    schedule.end(float("nan"))  # unknown: the time since begin
    assert schedule.interval == 1.0  # 0.1 s: quick again
    for share in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="max_share"):
            UpdateSchedule(1.0, max_share=share)


def _follow_model(max_share: float, seconds: float = 120.0) -> np.ndarray:
    """The follow loop on a model clock: 50 frames/s arrive, each costs 10 ms to read and localize,
    an update 0.4 ms per frame so far (as on 2048² pages); the lag from each frame's arrival to
    its reading, s."""
    now = [0.0]
    schedule = UpdateSchedule(1.0, clock=lambda: now[0], max_share=max_share)
    read = 0
    lags = []

    def update():
        now[0] += 4e-4 * read

    while now[0] < seconds:
        arrived = int(now[0] * 50)
        batch = min(arrived - read, 8)  # a poll reads at most 8 pages
        for k in range(batch):
            lags.append(now[0] - (read + k) / 50)
        read += batch
        now[0] += 0.010 * batch
        if batch and schedule.due():
            schedule.run(update)
        if not batch:
            now[0] += min(0.2, max(0.0, schedule.next_due - now[0])) or 0.02
    return np.asarray(lags)


def test_stretched_updates_keep_the_reading_up_with_a_long_acquisition():
    """Updates once a second whose cost grows with the frames leave the reading ever further
    behind; taking at most a quarter of the time, they leave behind only the frames that arrive
    during one update (the reading lags at most an update's duration)."""
    kept = _follow_model(0.25)
    left = _follow_model(1.0)  # stretched only once an update takes longer than the interval
    last_update_s = 4e-4 * len(kept)
    assert kept[-500:].max() < last_update_s + 0.1
    assert len(left) < 0.5 * len(kept) and left[-500:].min() > 5 * last_update_s  # ever further behind


def test_cli_watch_follows_a_growing_tiff(tmp_path, stack, capsys):
    path = tmp_path / "acquisition.tif"
    path.touch()
    writer = Writer(path, stack, fps=60)
    writer.start()
    code = main(
        [
            "watch",
            str(path),
            "--out",
            str(tmp_path / "live"),
            "--pixel-size",
            str(PIXEL_NM),
            "--poll",
            str(POLL),
            "--idle-timeout",
            "0.5",
            "--no-figures",
        ]
    )
    writer.join()
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "frames" in captured.out and "latency" in captured.out and "median" in captured.out
    assert (
        main(["analyze", str(path), "--out", str(tmp_path / "batch"), "--pixel-size", str(PIXEL_NM), "--no-figures"])
        == 0
    )
    for name in ("steps.csv", "poses.csv", "localizations.csv", "summary.json"):
        assert (tmp_path / "live" / name).read_bytes() == (tmp_path / "batch" / name).read_bytes(), name
    steps = pd.read_csv(tmp_path / "live" / "steps.csv")
    pd.testing.assert_frame_equal(steps, pd.read_csv(tmp_path / "batch" / "steps.csv"))
    assert len(steps) == len(stack) - 1


@pytest.mark.parametrize("bigtiff", [False, True], ids=["tiff", "bigtiff"])  # past 4 GB, a BigTIFF
@pytest.mark.parametrize("where", ["in the IFD", "after the IFD", "in the pixels", "one byte short"])
def test_a_half_written_last_page_is_waited_for(tmp_path, stack, where, bigtiff):
    frames = stack[:4]
    data = tiff_bytes(frames, bigtiff)
    with tifffile.TiffFile(io.BytesIO(data)) as tif:
        last = tif.pages[3]
        ifd, start, count = last.offset, last.dataoffsets[0], last.databytecounts[0]
    cut = {
        "in the IFD": ifd + 20,
        "after the IFD": start,
        "in the pixels": start + count // 2,
        "one byte short": start + count - 1,
    }[where]
    path = tmp_path / "growing.tif"
    path.write_bytes(data[:cut])
    source = GrowingTiff(path)
    got = source.poll()
    assert len(got) == 3 and all(np.array_equal(a, b) for a, b in zip(got, frames))
    assert source.poll() == [] and source.poll() == []  # still incomplete: never read half-written
    with open(path, "ab") as handle:
        handle.write(data[cut:])
    (page,) = source.poll()
    assert np.array_equal(page, frames[3])
    assert source.poll() == []


def test_a_truncated_first_page_and_an_empty_file_give_nothing_yet(tmp_path, stack):
    data = tiff_bytes(stack[:1])
    path = tmp_path / "growing.tif"
    path.write_bytes(b"")
    source = GrowingTiff(path)
    assert source.poll() == []
    path.write_bytes(data[:100])
    assert source.poll() == []
    path.write_bytes(data)
    (frame,) = source.poll()
    assert np.array_equal(frame, stack[0])


@pytest.mark.parametrize("kind", ["tiff", "folder"])
def test_frames_read_into_reused_arrays_are_the_pixels_and_all_are_hashed(tmp_path, stack, kind, monkeypatch):
    """``reuse``: frames are read into arrays used again (no fresh 8 MB pages for the kernel to
    clear), each only once the frame before in it is hashed; a poll takes no more frames than
    there are arrays."""
    from napari_mems_kin.io import growing

    frames = stack[:12]
    monkeypatch.setattr(growing, "REUSE_BYTES", 5 * frames[0].nbytes)  # five arrays
    if kind == "tiff":
        path = tmp_path / "growing.tif"
        path.write_bytes(tiff_bytes(frames))
        source = GrowingTiff(path)
    else:
        path = tmp_path / "folder"
        path.mkdir()
        for index, frame in enumerate(frames):
            tifffile.imwrite(path / f"img_{index:02d}.tif", frame)
        source = TiffFolder(path)
        source.poll()  # sizes first seen
    got, memory, sizes = [], set(), []
    while len(got) < len(frames):
        polled = source.poll(limit=8, reuse=True)
        assert polled, "the frames stopped coming"
        sizes.append(len(polled))
        got.extend(frame.copy() for frame in polled)
        memory.update(frame.__array_interface__["data"][0] for frame in polled)
    assert sizes == [5, 5, 2]
    assert all(np.array_equal(a, b) for a, b in zip(got, frames))
    assert len(memory) == 5
    assert source.pixels_sha256() == stack_sha256(frames)
    assert source._ring_capacity(2 * 12 * 12) == growing.REUSE_ARRAYS  # tiny frames: not 400 000 arrays


def test_the_frame_hashing_thread_runs_at_a_low_priority(tmp_path, stack):
    """On Linux the hashing takes mostly the CPU the detection leaves (its result is needed at the end)."""
    from napari_mems_kin.io import growing

    if not sys.platform.startswith("linux"):
        pytest.skip("a thread's own priority is Linux's")
    native = growing._hashing().submit(threading.get_native_id).result()
    assert os.getpriority(os.PRIO_PROCESS, native) >= growing.HASHING_NICE  # (higher if the process runs so)


class FolderWriter(threading.Thread):
    """Writes one TIFF per frame into ``folder``: via a hidden temporary name and a rename, or
    (``chunks``) straight to its name in two chunks with a pause between them."""

    def __init__(self, folder, frames, period=0.01, chunks=False, pause=0.08):
        super().__init__(daemon=True)
        self.folder, self.frames, self.period, self.chunks, self.pause = folder, frames, period, chunks, pause

    def run(self):
        for index, frame in enumerate(self.frames):
            name = f"img_{index}.tif"  # unpadded: natural order puts img_10 after img_9
            data = tiff_bytes([frame])
            if self.chunks:
                with open(self.folder / name, "wb") as handle:
                    handle.write(data[: len(data) // 2])
                    handle.flush()
                    time.sleep(self.pause)  # several polls see the half file, its size unchanged
                    handle.write(data[len(data) // 2 :])
            else:
                temporary = self.folder / f".{name}.part"
                temporary.write_bytes(data)
                os.replace(temporary, self.folder / name)
            time.sleep(self.period)


@pytest.mark.parametrize("chunks", [False, True], ids=["rename", "two-chunks"])
def test_folder_of_one_tiff_per_frame(tmp_path, stack, chunks):
    frames = stack[:24] if chunks else stack
    folder = tmp_path / "frames"
    folder.mkdir()
    source = TiffFolder(folder)
    incomplete = []
    read = source._read

    def spy(path, size, reuse=False):
        frame = read(path, size, reuse)
        if frame is None:
            incomplete.append(path.name)
        return frame

    source._read = spy
    writer = FolderWriter(folder, frames, chunks=chunks)
    live = LiveAnalysis(source, pixel_size_nm=PIXEL_NM)
    writer.start()
    why = live.follow(poll_s=POLL, idle_timeout_s=0.5, update_interval_s=0.1)
    writer.join()
    assert why == "idle"
    result = live.finish()
    assert_same_result(result, analyze(np.asarray(frames), pixel_size_nm=PIXEL_NM), ignore=("input",))
    assert result.summary["input"] == str(folder)
    if chunks:
        assert incomplete  # half-written files were seen and left for later
    assert np.isfinite(live.latency_s()["median"])


def test_folder_refuses_a_file_of_another_shape_and_of_many_pages(tmp_path, stack, capsys):
    folder = tmp_path / "frames"
    folder.mkdir()
    (folder / "a_1.tif").write_bytes(tiff_bytes(stack[:1]))
    (folder / "a_2.tif").write_bytes(tiff_bytes([stack[1][:100]]))
    source = TiffFolder(folder)
    source.poll()  # sizes first seen
    with pytest.raises(Exception, match="one shape"):
        source.poll()
    (folder / "a_2.tif").write_bytes(tiff_bytes(stack[1:3]))
    code = main(
        [
            "watch",
            str(folder),
            "--out",
            str(tmp_path / "out"),
            "--pixel-size",
            str(PIXEL_NM),
            "--poll",
            str(POLL),
            "--idle-timeout",
            "0.3",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "more than one page" in err


def test_max_frames_and_idle_timeout(tmp_path, stack):
    path = tmp_path / "done.tif"
    path.write_bytes(tiff_bytes(stack))
    live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
    assert live.follow(poll_s=POLL, idle_timeout_s=5, max_frames=12) == "max_frames"
    assert live.n_frames == 12
    result = live.finish()
    assert_same_result(result, analyze(stack[:12], pixel_size_nm=PIXEL_NM), ignore=("input", "input_sha256"))

    empty = tmp_path / "empty.tif"
    empty.touch()
    live = LiveAnalysis(empty, pixel_size_nm=PIXEL_NM)
    start = time.monotonic()
    assert live.follow(poll_s=POLL, idle_timeout_s=0.2) == "idle"
    assert 0.2 <= time.monotonic() - start < 3
    with pytest.raises(Exception, match="no frame arrived"):
        live.finish()


def test_cli_watch_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    for argv, words in [
        (["watch", str(tmp_path / "missing.tif"), "--out", str(tmp_path / "o")], "no such file or folder"),
        (["watch", str(tmp_path), "--out", str(tmp_path / "o"), "--poll", "0"], "--poll"),
        (["watch", str(tmp_path), "--out", str(tmp_path / "o"), "--k", "abc"], "k"),
    ]:
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1 and words in err and "Traceback" not in err, err
    empty = tmp_path / "empty.tif"
    empty.touch()
    code = main(
        [
            "watch",
            str(empty),
            "--out",
            str(tmp_path / "o"),
            "--pixel-size",
            str(PIXEL_NM),
            "--poll",
            str(POLL),
            "--idle-timeout",
            "0.2",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no frame arrived" in err
    assert not (tmp_path / "o" / "steps.csv").exists()


def test_cli_watch_ctrl_c_saves_what_was_analysed(tmp_path, stack, capsys):
    path = tmp_path / "acquisition.tif"
    path.touch()

    def interrupt_half_way(index):
        if index == 20:
            time.sleep(0.3)  # frames 0-20 analysed by now
            os.kill(os.getpid(), signal.SIGINT)

    writer = Writer(path, stack, fps=50, after=interrupt_half_way)
    writer.start()
    code = main(
        [
            "watch",
            str(path),
            "--out",
            str(tmp_path / "live"),
            "--pixel-size",
            str(PIXEL_NM),
            "--poll",
            str(POLL),
            "--idle-timeout",
            "5",
            "--no-figures",
        ]
    )
    writer.join()
    captured = capsys.readouterr()
    assert code == 130, captured.err
    assert captured.err.strip().splitlines()[-1] == "napari-mems-kin: interrupted"
    assert "interrupted: saved the" in captured.out
    summary = json.loads((tmp_path / "live" / "summary.json").read_text())
    assert 10 <= summary["n_frames"] < len(stack)


def test_a_frame_range_is_taken_as_it_arrives(tmp_path, stack):
    path = tmp_path / "done.tif"
    path.write_bytes(tiff_bytes(stack))
    live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM, frames=(4, 26))
    assert live.follow(poll_s=POLL, idle_timeout_s=5) == "complete"
    assert live.n_frames == 22 and live.localizations["frame"].min() >= 4
    assert_same_result(
        live.finish(), analyze(stack, pixel_size_nm=PIXEL_NM, frames=(4, 26)), ignore=("input", "input_sha256")
    )
    with pytest.raises(Exception, match="counted from the end"):
        LiveAnalysis(path, pixel_size_nm=PIXEL_NM, frames=(0, -2))


def test_every_provisional_update_works_and_the_rest_uncertainty_grows_with_the_rests(tmp_path, stack):
    path = tmp_path / "done.tif"
    path.write_bytes(tiff_bytes(stack[:20]))
    live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
    rests = []
    while live.poll(limit=1):  # one frame at a time: an update after each
        result = live.update()
        assert result is not None or live.waiting, live.n_frames
        if result is not None:
            rests.append((result.summary["n_rests"], result.summary["sigma_x_nm"]))
    assert live.n_frames == 20
    counts = [n for n, _ in rests]
    assert counts == sorted(counts) and counts[-1] == 10
    assert all(np.isfinite(sigma) for n, sigma in rests if n >= 2)
    assert live.latency_s()["n"] == 20


def test_the_poses_are_extended_between_updates_and_the_next_update_replaces_them(tmp_path, stack):
    from napari_mems_kin import watch

    path = tmp_path / "done.tif"
    path.write_bytes(tiff_bytes(stack[:24]))
    now = [0.0]
    live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM, clock=lambda: now[0])
    live.poll(limit=12)
    assert live.extend() is None  # before the first update: nothing to extend
    updated = live.update()
    assert updated is not None and live.n_posed == 12
    assert live.extend(force=True) is None  # nothing new
    live.poll(limit=6)
    now[0] = 1.0
    extended = live.extend()
    assert extended is live.result and len(extended.poses) == 18 and extended.poses["frame"].tolist() == list(range(18))
    pd.testing.assert_frame_equal(extended.poses.iloc[:12], updated.poses)
    pd.testing.assert_frame_equal(extended.steps, updated.steps)
    assert extended.localizations is updated.localizations and extended.summary["n_steps"] == updated.summary["n_steps"]
    assert any("frames 12 to 17 are provisional" in m for m in extended.summary["messages"])
    assert not any("provisional" in m for m in updated.summary["messages"])  # the update's own is untouched
    assert live.n_posed == 18 and "steps: mean" in status_line(live, extended)
    live.poll(limit=2)
    now[0] = 1.0 + watch.PROVISIONAL_INTERVAL_S / 2
    assert live.extend() is None  # too soon after the last extension
    now[0] = 2.0
    assert len(live.extend().poses) == 20
    timing = live.timing
    assert (timing["pose_s"].to_numpy() == [0.0] * 12 + [1.0] * 6 + [2.0] * 2).all()
    assert (timing["analysed_s"].iloc[:12] == 0.0).all() and timing["analysed_s"].iloc[12:].isna().all()
    now[0] = 3.0
    full = live.update()  # the update replaces the provisional poses: they were within a fraction of an SE
    assert len(full.poses) == 20 and (live.timing["analysed_s"].iloc[12:] == 3.0).all()
    assert (live.timing["pose_s"].iloc[12:] < 3.0).all()  # known before, provisionally
    given, final = extended.poses.iloc[12:], full.poses.iloc[12:18]
    for column, se in (("x_nm", "x_se_nm"), ("y_nm", "y_se_nm")):
        assert ((given[column] - final[column]).abs() / final[se]).max() < 0.3


def test_following_extends_the_poses_between_slow_updates(tmp_path, stack):
    path = tmp_path / "acquisition.tif"
    path.touch()
    # the writer waits after 12 frames until the first update (of them) has ended: the frames
    # after it are posed by extensions, however slow the machine
    enough, updated = threading.Event(), threading.Event()

    def after(index):
        if index == 11:
            enough.set()
            assert updated.wait(timeout=60)

    writer = Writer(path, stack, fps=50, after=after)
    live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
    updates, extended = [], []

    def on_update(lv, result):
        updates.append((lv.n_analysed, result is not None))
        updated.set()

    writer.start()
    assert enough.wait(timeout=30)
    live.follow(
        poll_s=POLL,
        idle_timeout_s=0.5,
        update_interval_s=60.0,  # one update only, as soon as the kinematics can be computed
        on_update=on_update,
        on_poses=lambda lv, result: extended.append(len(result.poses)),
    )
    writer.join()
    assert updates == [(12, True)]
    assert extended and extended == sorted(extended) and extended[-1] == len(stack)
    timing = live.timing
    assert timing["pose_s"].notna().all() and timing["analysed_s"].isna().any()  # posed, not all analysed
    assert_same_result(live.finish(), batch_analyze(path))
    assert live.timing["analysed_s"].notna().all()


def test_an_update_runs_in_the_background_while_the_polls_go_on(tmp_path, stack):
    blank = tmp_path / "blank.tif"
    blank.write_bytes(tiff_bytes(np.full((3, 64, 64), 100, np.uint16)))
    empty = LiveAnalysis(blank, pixel_size_nm=PIXEL_NM)
    empty.poll(limit=2)
    assert empty.start_update() and empty.updating and not empty.start_update()  # one at a time
    assert empty.collect(wait=True) == (True, None) and "no particles" in empty.waiting
    assert not empty.start_update()  # not again on the same frames
    empty.poll()
    assert empty.start_update() and empty.collect(wait=True) == (True, None)
    path = tmp_path / "done.tif"
    path.write_bytes(tiff_bytes(stack[:24]))
    live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
    release = threading.Event()
    analyze_now = live._analyze

    def held(*args):  # the update waits until the polls below are done
        assert release.wait(timeout=60)
        return analyze_now(*args)

    live._analyze = held
    live.poll(limit=12)
    assert live.start_update()
    live.poll(limit=6)  # read and localized while the update of the first 12 runs
    assert live.updating and live.collect() == (False, None)
    release.set()
    ended, result = live.collect(wait=True)
    assert ended and not live.updating and live.n_analysed == 12 and live.collect() == (False, None)
    assert len(result.poses) == 18 and any("frames 12 to 17 are provisional" in m for m in result.messages)
    alone = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
    alone.poll(limit=12)
    pd.testing.assert_frame_equal(result.poses.iloc[:12], alone.update().poses)  # the update of its 12 frames
    timing = live.timing
    assert timing["analysed_s"].iloc[:12].notna().all() and timing["analysed_s"].iloc[12:].isna().all()
    assert timing["pose_s"].notna().all()
    release.clear()
    live.poll(limit=3)
    assert live.start_update()  # of 21 frames, held
    live.poll(limit=3)
    assert len(live.extend(force=True).poses) == 24  # extended from the update of 12 meanwhile
    release.set()
    ended, result = live.collect(wait=True)
    assert ended and live.n_analysed == 21 and len(result.poses) == 24  # the frames posed stay posed
    assert any("frames 21 to 23 are provisional" in m for m in result.messages)
    assert live.start_update()
    final = live.finish()  # waits for the update running, then analyses every frame read
    assert not live.updating and live.n_analysed == 24
    assert_same_result(final, batch_analyze(path), ignore=("input_sha256", "input"))
