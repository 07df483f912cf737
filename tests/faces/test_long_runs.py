"""Long runs of small frames are visibly alive and not slow (issue 26): on a terminal ``analyze``
draws its bar and then says what it does next; in a pipe it prints only its results."""

import os
import pty
import subprocess
import sys
from pathlib import Path

import numpy as np
import tifffile

SRC = str(Path(__file__).resolve().parents[2] / "src")


def _tiny_tiff(path: Path, n_frames: int) -> Path:
    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[:12, :12]
    spot = 800 * np.exp(-((xx - 5.5) ** 2 + (yy - 6.2) ** 2) / (2 * 1.4**2))
    tifffile.imwrite(path, rng.poisson(100 + spot, size=(n_frames, 12, 12)).astype(np.uint16))
    return path


def _analyze(stack: Path, out: Path, terminal: bool) -> tuple[int, str]:
    argv = [sys.executable, "-m", "napari_mems_kin.cli", "analyze", str(stack), "--pixel-size", "100"]
    argv += ["--out", str(out)]
    env = {**os.environ, "PYTHONPATH": SRC}
    if not terminal:
        done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
        return done.returncode, done.stderr
    parent, child = pty.openpty()
    process = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=child)
    os.close(child)
    chunks = []
    while True:
        try:
            chunk = os.read(parent, 65536)
        except OSError:  # the process closed its end
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(parent)
    return process.wait(timeout=300), b"".join(chunks).decode(errors="replace")


def test_analyze_of_many_small_frames_shows_its_progress_and_stages_on_a_terminal(tmp_path):
    stack = _tiny_tiff(tmp_path / "tiny.tif", 3000)
    code, shown = _analyze(stack, tmp_path / "on_terminal", terminal=True)
    assert code == 0, shown
    lines = [line for line in shown.replace("\r", "\n").splitlines() if line.strip()]
    bars = [line for line in lines if line.startswith("analyze [")]
    assert bars[-1].endswith("3000/3000 frames")
    after = lines[lines.index(bars[-1]) + 1 :]
    assert after[0].startswith("analyze: tracks, bodies, poses, steps and their uncertainties ...")
    assert any(line.startswith(f"analyze: writing {tmp_path / 'on_terminal'} ...") for line in after)
    code, logged = _analyze(stack, tmp_path / "in_a_pipe", terminal=False)
    assert code == 0
    assert "analyze [" not in logged and "analyze: " not in logged  # a log gets the notes only
    assert logged.strip().splitlines() == [line for line in lines[-len(logged.strip().splitlines()) :]]
