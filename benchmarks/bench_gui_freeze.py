"""How long the GUI freezes: a real viewer driven through the whole workflow and through Follow
acquisition, with a 10 ms timer counting the longest gap without a tick per action.

Run under a display, e.g.::

    xvfb-run -a -s "-screen 0 1280x1024x24" .venv/bin/python benchmarks/bench_gui_freeze.py \
        [--src OLD_SRC] [--positions 150] [--size 2048x2048] [--follow-frames 400] [--follow-fps 20] \
        [--follow-size 340x460]

Each code (this tree's ``src`` and, with ``--src``, another checkout's, e.g. a ``git worktree`` of
an earlier commit) runs in its own child process, one after the other in one run, on the same
stacks; the table prints the longest freeze per action side by side. A freeze is the longest
interval between two ticks of a ``QTimer`` at 10 ms while the action runs (from the click until its
result is shown: the layers, the plots or the file written), so a freeze of 0.2 s is 0.2 s in which
the window could not repaint or take a click. The first action of a kind is timed warm (the
numba kernels and imports are loaded before, as a second click would find them).

Actions: open the workspace, open the stack, Fit, Automatic roles, Analyze, open the plots,
Export, Export report, Follow acquisition (a writer thread appends ``--follow-frames`` pages of
``--follow-size`` at ``--follow-fps`` to a TIFF while the Fit tab follows it; then Stop and the
final analysis). ``--size`` and a ``--follow-size`` larger than the paper's frames set its frames in
the middle of a larger field of background (e.g. 2048x2048, a large sCMOS sensor).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
PIXEL_NM = 46.82
LIMIT_S = 0.2


class FreezeMeter:
    """Ticks of a 10 ms QTimer; :meth:`longest` is the longest gap since :meth:`start`."""

    def __init__(self) -> None:
        from qtpy.QtCore import QTimer

        self.ticks: list[float] = []
        self.timer = QTimer()
        self.timer.setInterval(10)
        self.timer.timeout.connect(lambda: self.ticks.append(time.perf_counter()))
        self.timer.start()

    def start(self) -> None:
        self.ticks = [time.perf_counter()]

    def longest(self) -> float:
        ticks = [*self.ticks, time.perf_counter()]
        return max((b - a for a, b in zip(ticks[:-1], ticks[1:], strict=True)), default=0.0)


def settle(seconds: float) -> None:
    from qtpy.QtWidgets import QApplication

    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        QApplication.processEvents()
        time.sleep(0.002)


def wait_until(condition, timeout_s: float = 600.0) -> float:
    """Process events until ``condition()``; seconds taken."""
    from qtpy.QtWidgets import QApplication

    start = time.perf_counter()
    while not condition():
        if time.perf_counter() - start > timeout_s:
            raise TimeoutError("the action did not finish")
        QApplication.processEvents()
        time.sleep(0.002)
    return time.perf_counter() - start


def timed(meter: FreezeMeter, rows: dict, name: str, action, done) -> None:
    """Run ``action()`` then process events until ``done()``; the longest freeze and the total."""
    settle(0.3)
    meter.start()
    start = time.perf_counter()
    action()
    wait_until(done)
    settle(0.1)  # what the result's arrival queued (layer and plot redraws) is part of the action
    rows[name] = {"freeze_s": meter.longest(), "total_s": time.perf_counter() - start}
    print(f"  {name:28s} longest freeze {rows[name]['freeze_s']:6.3f} s of {rows[name]['total_s']:6.2f} s", flush=True)


def _busy(widget) -> bool:
    """Whether a widget still works: a worker of its own, or (in code that has them) any job or
    redraw of the plugin's waiting."""
    try:
        from napari_mems_kin._widgets._common import idle
    except ImportError:  # older code: its long actions ran on the GUI thread, bar the fit's worker
        return getattr(widget, "worker", None) is not None
    return not idle() or getattr(widget, "worker", None) is not None


def sized(stack, size: str, seed: int):
    """``stack`` (frames, y, x) at ``size`` ("HEIGHTxWIDTH" px): cut to it, or set in the middle of
    frames that large whose other pixels are the stack's background with its shot noise (a large
    sensor's field around the paper's device)."""
    import numpy as np

    height, width = (int(v) for v in size.split("x"))
    if height <= stack.shape[1] and width <= stack.shape[2]:
        return stack[:, :height, :width]
    rng = np.random.default_rng(seed)
    background = float(np.median(stack[0]))
    frames = np.empty((len(stack), height, width), stack.dtype)
    y0, x0 = max(0, (height - stack.shape[1]) // 2), max(0, (width - stack.shape[2]) // 2)
    inner = stack[:, :height, :width]
    for index, frame in enumerate(inner):
        frames[index] = rng.poisson(background, (height, width))
        frames[index, y0 : y0 + frame.shape[0], x0 : x0 + frame.shape[1]] = frame
    return frames


def child(args) -> dict:
    import napari
    import tifffile

    from napari_mems_kin import localize, simulate

    folder = Path(tempfile.mkdtemp(prefix="freeze_"))
    stack, _ = simulate("paper", n_positions=args.positions, seed=11)
    stack = sized(stack, args.size, 11) if args.size else stack
    stack_path = folder / "stack.tif"
    tifffile.imwrite(stack_path, stack)
    localize(stack[:4], pixel_size_nm=PIXEL_NM)  # numba's first use, outside the timing
    follow_stack, _ = simulate("paper", n_positions=args.follow_frames // 2, seed=12)
    follow_stack = sized(follow_stack, args.follow_size, 12)
    del stack

    viewer = napari.Viewer(show=True)
    viewer.window._qt_window.resize(1280, 1024)
    meter = FreezeMeter()
    rows: dict = {}
    settle(1.0)
    holder: dict = {}

    def open_dock():
        holder["workspace"] = viewer.window.add_plugin_dock_widget("napari-mems-kin", "MEMS Kinematics")[1]

    # napari's own costs on this machine, with nothing of ours running: the floor of any action that
    # changes the canvas (a repaint) or adds a layer
    def pan():
        viewer.camera.center = (viewer.camera.center[0], viewer.camera.center[1] + 1.0)

    import numpy as np

    timed(
        meter,
        rows,
        "napari: add a 340x460 image",
        lambda: viewer.add_image(np.zeros((340, 460)), name="probe"),
        lambda: True,
    )
    timed(meter, rows, "napari: pan the canvas", pan, lambda: True)
    timed(meter, rows, "napari: remove a layer", lambda: viewer.layers.remove("probe"), lambda: True)
    timed(meter, rows, "open the workspace", open_dock, lambda: "workspace" in holder)
    workspace = holder["workspace"]
    settle(2.5)  # the workspace's warm-up (a second after it opens) is done
    # napari's floor once warm, for the layers our actions add: one frame of the analysed stack's size
    # with a time axis, and a Points layer
    frame_shape = tuple(int(v) for v in args.size.split("x")) if args.size else (340, 460)
    timed(
        meter,
        rows,
        "napari: add a stack (warm)",
        lambda: viewer.add_image(np.zeros((4, *frame_shape), np.uint16), name="probe"),
        lambda: True,
    )
    timed(meter, rows, "napari: remove it", lambda: viewer.layers.remove("probe"), lambda: True)
    timed(
        meter,
        rows,
        "napari: add 2000 points (warm)",
        lambda: viewer.add_points(np.random.default_rng(0).uniform(0, 300, (2000, 3)), name="probe"),
        lambda: True,
    )
    timed(meter, rows, "napari: remove them", lambda: viewer.layers.remove("probe"), lambda: True)
    timed(meter, rows, "open the stack", lambda: viewer.open(str(stack_path), plugin="napari-mems-kin"), lambda: True)
    workspace.calibration.parameters.set("pixel_size_nm", str(PIXEL_NM))
    workspace.tabs.setCurrentIndex(2)
    fit = workspace.fit
    timed(meter, rows, "Fit", fit.start, lambda: not _busy(fit) and workspace.model.localizations is not None)
    workspace.tabs.setCurrentIndex(3)
    roles = workspace.constellation
    roles.automatic()  # warm: the first use loads the roles' code
    wait_until(lambda: not _busy(roles))
    before = workspace.model.result
    model = workspace.model
    timed(meter, rows, "Automatic roles", roles.automatic, lambda: not _busy(roles) and model.result is not before)
    workspace.tabs.setCurrentIndex(5)
    trajectory = workspace.trajectory
    before = model.result
    timed(meter, rows, "Analyze", trajectory.run, lambda: not _busy(trajectory) and model.result is not before)
    timed(meter, rows, "open the plots", workspace.show_plots, lambda: True)
    out = folder / "export"
    trajectory.folder.value = out

    def pressed_until_done(press, written):
        """Press, and once more where the result is flagged implausible and Export asks to confirm."""

        def action():
            press()
            if "again" in trajectory.status.value:
                press()

        return action, lambda: not _busy(trajectory) and written()

    timed(meter, rows, "Export", *pressed_until_done(trajectory.export, (out / "summary.json").exists))
    timed(meter, rows, "Export report", *pressed_until_done(trajectory.export_report, (out / "report.html").exists))

    live_path = folder / "acquisition.tif"
    live_path.touch()
    workspace.tabs.setCurrentIndex(2)
    follow = fit.follow
    follow.path.value = live_path
    period = 1.0 / args.follow_fps
    written = threading.Event()

    def write():
        with tifffile.TiffWriter(live_path) as tw:
            start = time.perf_counter()
            for index, frame in enumerate(follow_stack):
                tw.write(frame, contiguous=False, metadata=None)
                tw.filehandle.flush()
                delay = start + (index + 1) * period - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
        written.set()

    live_layer = f"live: {live_path.name}"

    def shown_all() -> bool:
        layers = viewer.layers
        return written.is_set() and live_layer in layers and layers[live_layer].data.shape[0] == len(follow_stack)

    def start_follow():
        threading.Thread(target=write, daemon=True).start()
        follow.toggle.native.click()

    timed(meter, rows, "Follow acquisition", start_follow, shown_all)
    timed(
        meter,
        rows,
        "Stop following (final)",
        follow.toggle.native.click,
        lambda: not follow.following and not _busy(fit),
    )
    viewer.close()
    return rows


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", type=Path, help="another checkout's src, run beside this one")
    parser.add_argument("--positions", type=int, default=150, help="positions of the analysed stack (2 frames each)")
    parser.add_argument("--follow-frames", type=int, default=400)
    parser.add_argument("--follow-fps", type=float, default=20.0)
    parser.add_argument("--size", help="HEIGHTxWIDTH px of the analysed stack's frames (default: the paper's)")
    parser.add_argument("--follow-size", default="340x460", help="HEIGHTxWIDTH px of the followed pages")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print("RESULT " + json.dumps(child(args)), flush=True)
        return 0
    codes = {"this tree": SRC}
    if args.src:
        codes = {"other": args.src.resolve(), **codes}
    results = {}
    for name, src in codes.items():
        print(f"{name} ({src}):", flush=True)
        env = {**os.environ, "PYTHONPATH": str(src)}
        forwarded = [a for a in argv if a != "--src" and a != str(args.src)]
        done = subprocess.run(
            [sys.executable, __file__, "--child", *forwarded], env=env, capture_output=True, text=True, check=False
        )
        sys.stdout.write("".join(line + "\n" for line in done.stdout.splitlines() if not line.startswith("RESULT ")))
        lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
        if not lines:
            sys.stderr.write(done.stderr[-4000:])
            return 1
        results[name] = json.loads(lines[-1][len("RESULT ") :])
    names = list(results)
    actions = list(results[names[-1]])
    print(f"\nlongest freeze per action (s; the limit is {LIMIT_S} s)")
    print(f"{'action':28s}" + "".join(f"{n:>12s}" for n in names))
    for action in actions:
        freezes = [results[n].get(action, {}).get("freeze_s", float("nan")) for n in names]
        print(f"{action:28s}" + "".join(f"{value:12.3f}" for value in freezes))
    worst = max(row["freeze_s"] for action, row in results[names[-1]].items() if not action.startswith("napari:"))
    print(
        f"this tree: the longest freeze of an action of ours is {worst:.3f} s "
        f"({'within' if worst <= LIMIT_S else 'over'} the limit)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
