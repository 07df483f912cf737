"""Results as transactions, run as a user runs them: real ``napari-mems-kin`` processes, killed
at precise moments (the test-only hook ``NAPARI_MEMS_KIN_TEST_PAUSE``), run side by side, fed
planted symlinks, hostile file names and outputs that must not be written.

Afterwards a folder holds the old or the new complete result set, never a mix, and nothing is
left behind after the next run; no file outside ``--out`` changes; every refusal is exit 2 and
one stderr line.
"""

import hashlib
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

import napari_mems_kin
from napari_mems_kin.io import transactions as io
from napari_mems_kin.results.result import BODY_FILES, FIGURES, RESULT_FILES
from napari_mems_kin.simulation.simulator import SIMULATION_FILES

SRC = str(Path(napari_mems_kin.__file__).resolve().parents[1])
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (SRC, os.environ.get("PYTHONPATH")) if p)}
ENV.pop(io.TEST_PAUSE_VARIABLE, None)
CALIBRATED = ["--camera-gain", "2", "--camera-offset", "100"]  # no 'uncalibrated' warning on stderr


class Run:
    """A ``napari-mems-kin`` process; its stderr read by a thread, so a test can wait for a line."""

    def __init__(self, args, pause=None, cwd=None):
        env = dict(ENV)
        if pause is not None:
            env[io.TEST_PAUSE_VARIABLE] = pause
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "napari_mems_kin.cli", *map(str, args)],
            env=env,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.pid = self.proc.pid
        self.lines = queue.Queue()
        self.err = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.proc.stderr:
            self.err.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def paused(self, moment, timeout=120):
        """Wait until the run reports that it paused at ``moment``."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(deadline - time.monotonic(), 0.01))
            except queue.Empty:
                line = None
            if line is None:
                self.proc.kill()
                raise AssertionError(f"the run never paused at {moment}: {''.join(self.err)}")
            if line.startswith(f"test-pause: {moment}"):
                return

    def wait(self, timeout=300):
        """Exit status, stdout and stderr (without the test hook's line)."""
        out = self.proc.stdout.read()
        code = self.proc.wait(timeout=timeout)
        self.reader.join(timeout)
        return code, out, "".join(line for line in self.err if not line.startswith("test-pause:"))


def command(args, pause=None, cwd=None):
    return Run(args, pause, cwd)


def cli(args, cwd=None):
    return command(args, cwd=cwd).wait()


def one_line_refusal(code, err):
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err and lines[0].startswith("napari-mems-kin: error:"), err


def hashes(folder):
    """SHA-256 of every file under ``folder`` (hidden ones and links included), by relative path."""
    folder = Path(folder)
    found = {}
    for path in sorted(folder.rglob("*")):
        rel = str(path.relative_to(folder))
        if path.is_symlink():
            found[rel] = "-> " + os.readlink(path)
        elif path.is_file():
            found[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
        elif path.is_dir():
            found[rel] = "dir"
    return found


def result_set(folder):
    return {*RESULT_FILES, "figures", *(f"figures/{name}" for name in FIGURES)}


def leftovers(folder):
    """Our temporary siblings and lock files beside ``folder``."""
    folder = Path(folder)
    return sorted(p.name for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}."))


def assert_consistent(folder):
    """The summary was made from the tables beside it."""
    summary = json.loads((Path(folder) / "summary.json").read_text())
    steps = pd.read_csv(Path(folder) / "steps.csv")
    poses = pd.read_csv(Path(folder) / "poses.csv")
    moved = steps.loc[steps["kind"] == "step", "step_nm"]
    assert summary["n_steps"] == len(moved) and summary["n_frames"] == len(poses)
    assert summary["step_mean_nm"] == pytest.approx(moved.mean(), rel=1e-9)
    return summary


@pytest.fixture(scope="module")
def stacks(tmp_path_factory):
    """Two small simulated stacks and the result folder of each, analysed once."""
    root = tmp_path_factory.mktemp("tx")
    made = {}
    for seed in (1, 2):
        sim = root / f"sim{seed}"
        assert cli(["simulate", "--preset", "small", "--positions", "10", "--seed", seed, "--out", sim])[0] == 0
        res = root / f"res{seed}"
        code, _, err = cli(["analyze", sim / "stack.ome.tif", "--out", res, *CALIBRATED])
        assert code == 0, err
        made[seed] = (sim / "stack.ome.tif", hashes(res))
    return root, made


def earlier_results(tmp_path, stacks, seed=1):
    root, made = stacks
    out = tmp_path / "res"
    shutil.copytree(root / f"res{seed}", out)
    return out


# --- interrupted runs ----------------------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
@pytest.mark.parametrize("moment", ["after-first-file", "before-swap", "after-carry", "after-swap"])
def test_interrupted_analyze_force_leaves_a_whole_set(tmp_path, stacks, sig, moment):
    _, made = stacks
    out = earlier_results(tmp_path, stacks)
    (out / "notes.txt").write_text("the user's own notes\n")  # not ours: carried over, never lost
    (out / "mine").mkdir()
    (out / "mine" / "data.bin").write_bytes(b"\x00\x01")
    old = hashes(out)
    new_stack, new_set = made[2]
    proc = command(["analyze", new_stack, "--out", out, "--force", *CALIBRATED], pause=moment)
    proc.paused(moment)
    proc.proc.send_signal(sig)
    code, _, err = proc.wait(timeout=60)
    if sig == signal.SIGINT:
        assert code == 130 and err.strip().splitlines() == ["napari-mems-kin: interrupted"], err
        assert leftovers(out) == []  # an interrupted run cleans up after itself
    else:
        assert code == -signal.SIGKILL
    now = hashes(out)
    if moment == "after-swap":  # the new set is whole; only the old one was still to delete
        assert now == {**new_set, "notes.txt": old["notes.txt"], "mine": "dir", "mine/data.bin": old["mine/data.bin"]}
    elif moment == "after-carry" and sig == signal.SIGKILL:  # the user's files wait in the new set
        assert {k: v for k, v in now.items() if k in result_set(out)} == {
            k: v for k, v in old.items() if k in result_set(out)
        }
    else:
        assert now == old
    # the next run recognises what a killed run left and cleans it up; nothing of the user's is lost
    code, _, err = cli(["analyze", new_stack, "--out", out, "--force", *CALIBRATED])
    assert code == 0, err
    assert leftovers(out) == []
    assert hashes(out) == {
        **new_set,
        "notes.txt": old["notes.txt"],
        "mine": "dir",
        "mine/data.bin": old["mine/data.bin"],
    }


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
@pytest.mark.parametrize("moment", ["after-first-file", "before-swap"])
def test_interrupted_simulate_force_keeps_the_stack_with_its_truth(tmp_path, stacks, sig, moment):
    root, _ = stacks
    out = tmp_path / "sim"
    shutil.copytree(root / "sim1", out)
    old = hashes(out)
    proc = command(
        ["simulate", "--preset", "small", "--positions", "10", "--seed", "7", "--out", out, "--force"], pause=moment
    )
    proc.paused(moment)
    proc.proc.send_signal(sig)
    assert proc.wait(timeout=60)[0] == (130 if sig == signal.SIGINT else -signal.SIGKILL)
    assert hashes(out) == old
    code, _, err = cli(["simulate", "--preset", "small", "--positions", "10", "--seed", "7", "--out", out, "--force"])
    assert code == 0, err
    assert leftovers(out) == [] and set(hashes(out)) == set(SIMULATION_FILES)
    assert hashes(out)["stack.ome.tif"] != old["stack.ome.tif"]
    assert hashes(out)["truth_poses.csv"] != old["truth_poses.csv"]


def dead_pid():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_an_old_set_caught_between_the_two_renames_is_put_back(tmp_path, stacks):
    """Where renameat2 is missing, the swap is two renames; killed between them, the folder's name
    is absent and the old set sits in a temporary sibling: the next run puts it back."""
    out = earlier_results(tmp_path, stacks)
    old = hashes(out)
    pid = dead_pid()
    os.rename(out, tmp_path / f".res.{pid}.old.abcd1234")
    (tmp_path / f".res.{pid}.new.wxyz5678").mkdir()  # the new set, half written
    (tmp_path / f".res.{pid}.new.wxyz5678" / "localizations.csv").write_text("half\n")
    (tmp_path / ".res.lock").write_text(f"{pid}\n")  # the killed run's stale lock
    with io.output_lock(out):
        pass
    assert hashes(out) == old and leftovers(out) == []


def test_the_two_rename_fallback_swaps_whole_sets(tmp_path, stacks, monkeypatch):
    out = earlier_results(tmp_path, stacks)
    (out / "notes.txt").write_text("kept\n")
    monkeypatch.setattr(io, "_renameat2", False)
    with io.folder_transaction(out, (*RESULT_FILES, *BODY_FILES, "figures")) as tmp:
        for name in RESULT_FILES:
            (tmp / name).write_text("new\n")
    assert hashes(out) == {
        **{name: hashlib.sha256(b"new\n").hexdigest() for name in RESULT_FILES},
        "notes.txt": hashlib.sha256(b"kept\n").hexdigest(),
    }
    assert leftovers(out) == []


# --- concurrent runs -----------------------------------------------------------------------------


def test_a_second_run_on_a_folder_being_written_is_refused_naming_the_first(tmp_path, stacks):
    _, made = stacks
    out = tmp_path / "new"
    first = command(["analyze", made[1][0], "--out", out, *CALIBRATED], pause="after-first-file")
    first.paused("after-first-file")
    code, _, err = cli(["analyze", made[2][0], "--out", out, *CALIBRATED])
    one_line_refusal(code, err)
    assert f"pid {first.pid}" in err
    code, _, err = cli(["analyze", made[2][0], "--out", out, "--force", *CALIBRATED])
    one_line_refusal(code, err)
    first.proc.send_signal(signal.SIGINT)
    assert first.wait(timeout=60)[0] == 130
    assert not out.exists() and leftovers(out) == []  # a new folder: nothing, not half a set


def test_two_runs_on_the_same_new_folder_exactly_one_succeeds(tmp_path, stacks):
    _, made = stacks
    out = tmp_path / "new"
    procs = [command(["analyze", made[seed][0], "--out", out, *CALIBRATED]) for seed in (1, 2)]
    results = [p.wait()[::2] for p in procs]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2], results
    one_line_refusal(*next(r for r in results if r[0] == 2))
    winner = [seed for seed, (code, _) in zip((1, 2), results) if code == 0][0]
    assert hashes(out) == made[winner][1] and leftovers(out) == []
    assert_consistent(out)


def test_two_forced_runs_serialise_or_one_refuses_never_a_mix(tmp_path, stacks):
    _, made = stacks
    out = earlier_results(tmp_path, stacks)
    procs = [command(["analyze", made[seed][0], "--out", out, "--force", *CALIBRATED]) for seed in (2, 1)]
    results = [p.wait()[::2] for p in procs]
    for code, err in results:
        if code != 0:
            one_line_refusal(code, err)
    assert 0 in [code for code, _ in results]
    assert hashes(out) in (made[1][1], made[2][1]) and leftovers(out) == []
    assert_consistent(out)


# --- planted symlinks ----------------------------------------------------------------------------


def test_planted_symlinks_at_predictable_names_are_never_followed(tmp_path, stacks):
    _, made = stacks
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    before = hashlib.sha256(victim.read_bytes()).hexdigest()
    out = earlier_results(tmp_path, stacks)
    names = [
        tmp_path / "res.partial",
        out / "localizations.csv.partial",
        out / "summary.json.partial",
        out / "figures" / "trajectory.png.partial",
        tmp_path / "loc.csv.partial",
        tmp_path / ".res.new",
        tmp_path / ".res.tmp",
        tmp_path / "sim" / "stack.ome.tif.partial",
    ]
    (tmp_path / "sim").mkdir()
    for link in names:
        link.symlink_to(victim)
    assert cli(["analyze", made[2][0], "--out", out, "--force", *CALIBRATED])[0] == 0
    assert cli(["localize", made[2][0], "--out", tmp_path / "loc.csv"])[0] == 0
    assert cli(["simulate", "--preset", "small", "--positions", "3", "--out", tmp_path / "sim", "--force"])[0] == 0
    assert hashlib.sha256(victim.read_bytes()).hexdigest() == before
    # a link planted at the lock's name is refused, not followed
    (tmp_path / ".res.lock").symlink_to(victim)
    code, _, err = cli(["analyze", made[1][0], "--out", out, "--force", *CALIBRATED])
    one_line_refusal(code, err)
    assert hashlib.sha256(victim.read_bytes()).hexdigest() == before
    assert {k: v for k, v in hashes(out).items() if not k.endswith(".partial")} == made[2][1]


# --- batch with hostile names --------------------------------------------------------------------


def test_batch_hostile_names_stay_inside_out_each_in_its_own_folder(tmp_path, stacks):
    _, made = stacks
    inputs = tmp_path / "in"
    names = ["...tif", "-x.tif", "=cmd.tif", "x/stack.tif", "y/stack.tif", "stack-2.tif", "@sum.tif"]
    for name in names:
        (inputs / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(made[1][0], inputs / name)
    (tmp_path / "sentinel.txt").write_text("outside\n")
    out = tmp_path / "work" / "out"
    outside = {k: v for k, v in hashes(tmp_path).items() if not k.startswith("work")}
    args = ["batch", "--out", out, "--workers", "1", *CALIBRATED, "--", *names]
    code, stdout, err = cli(args, cwd=inputs)
    assert code == 0, err
    assert {k: v for k, v in hashes(tmp_path).items() if not k.startswith("work")} == outside
    table = pd.read_csv(out / "batch_summary.csv", keep_default_na=False)
    assert list(table["status"]) == ["done"] * len(names)
    assert len(set(table["subfolder"])) == len(names)
    for sub in table["subfolder"]:
        sub = sub.lstrip("'")
        assert "/" not in sub and not sub.startswith((".", "-")) and (out / sub).parent == out
        assert set(RESULT_FILES) <= set(os.listdir(out / sub))
    by_input = dict(zip(table["input"], table["subfolder"]))
    assert by_input["x/stack.tif"] == "stack" and by_input["stack-2.tif"] == "stack-2"
    assert by_input["y/stack.tif"] == "stack-3" and by_input["...tif"] == "stack-4"
    assert by_input["'-x.tif"] == "x" and by_input["'=cmd.tif"] == "'=cmd" and by_input["'@sum.tif"] == "'@sum"
    for cell in (c for column in table.columns for c in table[column] if isinstance(c, str)):
        assert not cell.startswith(("=", "+", "-", "@", "\t", "\r")), cell
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [*(s.lstrip("'") for s in table["subfolder"]), "batch_summary.csv"]
    )
    # the same stacks again: the same sub-folders, found current and skipped
    code, stdout, err = cli(args, cwd=inputs)
    assert code == 0, err
    assert f"0 analysed, {len(names)} current and skipped" in stdout
    assert list(pd.read_csv(out / "batch_summary.csv")["status"]) == ["skipped"] * len(names)


# --- outputs that must not be written ------------------------------------------------------------


@pytest.mark.parametrize(
    "case",
    [
        "analyze-input",
        "analyze-holds-input",
        "analyze-empty",
        "analyze-devnull",
        "localize-input",
        "localize-empty",
        "localize-devnull",
        "localize-fifo",
        "simulate-empty",
        "simulate-devnull",
        "batch-input",
        "batch-empty",
    ],
)
def test_outputs_never_an_input_a_special_file_or_empty(tmp_path, stacks, case):
    _, made = stacks
    stack = tmp_path / "sim" / "stack.ome.tif"
    stack.parent.mkdir()
    shutil.copyfile(made[1][0], stack)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    command_name, what = case.split("-", 1)
    out = {"input": stack, "holds-input": stack.parent, "empty": "", "devnull": os.devnull, "fifo": fifo}[what]
    before = hashes(tmp_path)
    args = {
        "analyze": ["analyze", stack, "--out", out, "--force"],
        "localize": ["localize", stack, "--out", out, "--force"],
        "simulate": ["simulate", "--preset", "small", "--positions", "3", "--out", out, "--force"],
        "batch": ["batch", stack, "--out", out, "--force"],
    }[command_name]
    code, _, err = cli(args, cwd=tmp_path)
    one_line_refusal(code, err)
    assert hashes(tmp_path) == before


# --- the pieces, in process ----------------------------------------------------------------------


def test_sub_folder_names_are_safe_unique_and_independent_of_the_order():
    from napari_mems_kin.batch import _escape_formulas, _folder_names

    stacks = [
        Path(p)
        for p in [
            "x/stack.tif",
            "y/stack.tif",
            "stack-2.tif",
            "...tif",
            "-x.tif",
            "=cmd.tif",
            "a/b\x01\x1bc.ome.tiff",
            "batch_summary.csv.tif",
            "z/STACK.TIF",
            " .-.tif",
        ]
    ]
    names = _folder_names(stacks)
    assert len({n.casefold() for n in names}) == len(names)
    assert all(n and "/" not in n and not n.startswith((".", "-", " ")) and n.isprintable() for n in names)
    assert names[6] == "bc" and names[7] == "batch_summary.csv_"
    by_path = dict(zip(stacks, names))
    assert dict(zip(stacks[::-1], _folder_names(stacks[::-1]))) == by_path
    table = pd.DataFrame({"input": ["=1+1", "+a", "-b", "@c", "\tt", "\rr", "ok"], "n": [-1, 2, 3, 4, 5, 6, 7]})
    escaped = _escape_formulas(table)
    assert list(escaped["input"]) == ["'=1+1", "'+a", "'-b", "'@c", "'\tt", "'\rr", "ok"]
    assert list(escaped["n"]) == list(table["n"])


def test_a_lock_no_run_holds_is_taken_over_and_a_planted_one_refused(tmp_path):
    out = tmp_path / "res"
    (tmp_path / ".res.lock").write_text(f"{os.getpid()}\n")  # a pid alive, but nothing holds the lock
    with io.output_lock(out):
        assert (tmp_path / ".res.lock").read_text() == f"{os.getpid()}\n"
        with io.output_lock(out):  # the same thread may nest
            pass
    assert not (tmp_path / ".res.lock").exists()
    os.mkfifo(tmp_path / ".res.lock")
    with pytest.raises(napari_mems_kin.InputError, match="not a lock file"):
        with io.output_lock(out):
            pass


def test_cleanup_touches_only_this_folders_leftovers_of_dead_runs(tmp_path):
    pid = dead_pid()
    keep = [
        tmp_path / f".res.2.{pid}.new.abcd1234",  # another folder's (res.2)
        tmp_path / f".res.{os.getpid()}.new.abcd1234",  # a live run's
        tmp_path / ".res.new.abcd1234",
    ]  # not ours at all
    for path in keep:
        path.mkdir()
    (tmp_path / f".res.{pid}.new.efgh5678").mkdir()
    (tmp_path / "res.csv").write_text("x\n")
    (tmp_path / f".res.csv.{pid}.abcd1234.partial").write_text("half\n")
    with io.output_lock(tmp_path / "res"):
        pass
    io.atomic_write_text(tmp_path / "res.csv", "y\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*(p.name for p in keep), "res.csv"])
