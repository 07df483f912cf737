"""``analyze`` on the ``paper`` preset with a stage breakdown, and the kinematics alone.

Run: ``.venv/bin/python benchmarks/bench_analyze.py [--positions 500] [--compare OTHER/src]``

1. ``analyze(stack, pixel_size_nm=46.82)`` on the ``paper`` preset (2 frames per position,
   388 x 882 px), numba's cache warm (a first run on a few frames), the best of ``--repeats``;
   the time of each stage (detection, fitting and flagging inside localization; the stack's
   SHA-256; linking and roles; registration; steps; uncertainties and summary), measured by
   wrapping the pipeline's own functions with timers, and the peak resident memory that analyze
   adds above the stack (Linux's ``VmHWM``, reset after the warm-up, less ``VmRSS`` then).
2. :func:`~napari_mems_kin.pipeline.analyze_localizations` alone (what the live mode's
   :meth:`~napari_mems_kin.watch.LiveAnalysis.update` recomputes once a second) on the fits of
   the first 100, 250, 500 and all frames, and ``device_poses`` (the registration) alone.

With ``--compare OTHER/src`` every measurement runs once with this checkout's code and once
with the other's (e.g. ``main``'s ``src``), each in its own process on the same stack, and the
two are printed side by side with their ratio.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PIXEL_NM = 46.82
HERE = Path(__file__).resolve().parents[1] / "src"

#: (label, where) wrapped with a timer; nested stages are indented under theirs. ``where`` lists
#: (module, function) as the package is laid out now and as it was before issue 22's sub-packages
#: (for ``--compare`` with older code): the first that exists is timed.
STAGES = [
    ("localize", (("pipeline", "localize_stack"), ("pipeline", "localize"))),
    ("  detection", (("localization.localizer", "detect_frame"), ("localize", "detect_frame"))),
    ("  fit", (("localization.localizer", "_fit_gathered"), ("localize", "_fit_gathered"))),
    ("  flag", (("localization.localizer", "_flag"), ("localize", "_flag"))),
    ("stack SHA-256", (("pipeline", "stack_sha256"),)),
    ("link + bodies", (("pipeline", "_link_and_find_bodies"), ("pipeline", "_link_and_assign_roles"))),
    ("registration", (("pipeline", "device_poses"),)),
    ("steps", (("pipeline", "_label_steps"),)),
    ("uncertainty + summary", (("pipeline", "build_summary"),)),
]


def _found(where):
    """The (module, function name) of the first place of ``where`` that exists in the code on the path."""
    import importlib

    for module_name, name in where:
        try:
            module = importlib.import_module(f"napari_mems_kin.{module_name}")
        except ImportError:
            continue
        if hasattr(module, name):
            return module, name
    raise LookupError(f"none of {where} exists")


def kinematics(table, frame_index):
    """``analyze_localizations`` of the fits, with its signature now (one Parameters) or before
    issue 22 (the pixel size and keywords)."""
    import inspect

    from napari_mems_kin.pipeline import analyze_localizations

    if "params" in inspect.signature(analyze_localizations).parameters:
        from napari_mems_kin import Parameters

        return analyze_localizations(table, Parameters(pixel_size_nm=PIXEL_NM), frame_index)
    return analyze_localizations(table, PIXEL_NM, frame_index)


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith(field + ":"))


def reset_peak_rss() -> int:
    """Reset the peak resident memory to the current one (Linux: ``clear_refs`` 5); returns the
    current resident memory, KiB (``ru_maxrss`` when the peak cannot be reset)."""
    try:
        with open("/proc/self/clear_refs", "w") as clear:
            clear.write("5")
        return _status_kib("VmRSS")
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def peak_rss_kib() -> int:
    """The peak resident memory since :func:`reset_peak_rss`, KiB."""
    try:
        return _status_kib("VmHWM")
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def best_seconds(function, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


@contextlib.contextmanager
def stage_timers(totals: dict[str, float]):
    """Wrap the functions of :data:`STAGES` where the pipeline calls them, adding their seconds to
    ``totals``; restored on exit."""
    saved = []
    for label, where in STAGES:
        module, name = _found(where)
        original = getattr(module, name)

        def timed(*args, _original=original, _label=label, **kwargs):
            start = time.perf_counter()
            try:
                return _original(*args, **kwargs)
            finally:
                totals[_label] = totals.get(_label, 0.0) + time.perf_counter() - start

        saved.append((module, name, original))
        setattr(module, name, timed)
    try:
        yield totals
    finally:
        for module, name, original in saved:
            setattr(module, name, original)


def measure(stack_path: str, repeats: int) -> dict:
    """Every measurement with the code on ``sys.path``, on the stack saved at ``stack_path``."""
    stack = np.load(stack_path)
    from napari_mems_kin import analyze, localize

    module, _ = _found((("kinematics.registration", "device_poses"), ("registration", "device_poses")))
    device_poses = module.device_poses

    analyze(stack[:20], pixel_size_nm=PIXEL_NM)  # numba's first use (a compilation's memory is not counted)
    rss_before = reset_peak_rss()
    seconds = best_seconds(lambda: analyze(stack, pixel_size_nm=PIXEL_NM), repeats)
    added_kib = peak_rss_kib() - rss_before
    totals: dict[str, float] = {}
    with stage_timers(totals):
        analyze(stack, pixel_size_nm=PIXEL_NM)
    out = {"frames": len(stack), "analyze_s": seconds, "stages_s": totals, "analyze_peak_added_mib": added_kib / 1024}

    table = localize(stack, pixel_size_nm=PIXEL_NM)
    by_count = {}
    for count in sorted({100, 250, 500, len(stack)} & set(range(1, len(stack) + 1))):
        part = table[table["frame"] < count]
        by_count[count] = best_seconds(lambda: kinematics(part, np.arange(count)), max(repeats, 5))
    out["analyze_localizations_s"] = by_count
    linked = kinematics(table, np.arange(len(stack))).localizations
    out["device_poses_s"] = best_seconds(lambda: device_poses(linked, np.arange(len(stack)), []), max(repeats, 5))
    return out


def run(src: Path, stack_path: str, repeats: int) -> dict:
    """:func:`measure` in a fresh process with ``src`` first on the path."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    done = subprocess.run(
        [sys.executable, __file__, "--measure", stack_path, "--repeats", str(repeats)],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def report(results: dict[str, dict]) -> None:
    names = list(results)
    first = results[names[0]]
    header = "".join(f"{name:>14s}" for name in names) + ("     ratio" if len(names) == 2 else "")

    def row(label: str, values: list[float], unit: str = "s") -> None:
        scale = 1e3 if unit == "ms" else 1.0
        text = "".join(f"{v * scale:12.3f}{unit:>2s}" if np.isfinite(v) else f"{'-':>14s}" for v in values)
        ratio = f"  {values[1] / values[0]:7.2f}x" if len(values) == 2 and values[0] > 0 else ""
        print(f"  {label:30s}{text}{ratio}")

    print(f"analyze, paper preset, {first['frames']} frames (best of the repeats)\n  {'':30s}{header}")
    row("analyze", [r["analyze_s"] for r in results.values()])
    print("  stages (one run):")
    for label, *_ in STAGES:
        row("  " + label, [r["stages_s"].get(label, np.nan) for r in results.values()])
    row("peak RSS added by analyze (MiB)", [r["analyze_peak_added_mib"] for r in results.values()], "")
    print(f"analyze_localizations (the live update) and device_poses alone\n  {'':30s}{header}")
    for count in first["analyze_localizations_s"]:
        seconds = [r["analyze_localizations_s"][count] for r in results.values()]
        row(f"analyze_localizations {int(count):5d} fr", seconds, "ms")
    row(f"device_poses {first['frames']} frames", [r["device_poses_s"] for r in results.values()], "ms")
    if len(names) == 2:
        print(f"  (ratio = {names[1]} / {names[0]})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--positions", type=int, default=None, help="actuator positions (the preset's 500)")
    parser.add_argument("--repeats", type=int, default=2, help="runs of analyze, the best is kept")
    parser.add_argument("--compare", type=Path, default=None, help="another checkout's src, measured the same way")
    parser.add_argument("--measure", help=argparse.SUPPRESS)  # the worker: a saved stack's path
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure, args.repeats)))
        return
    sys.path.insert(0, str(HERE))
    from napari_mems_kin import simulate

    overrides = {} if args.positions is None else {"n_positions": args.positions}
    stack, _ = simulate("paper", **overrides)
    with tempfile.TemporaryDirectory() as folder:
        stack_path = str(Path(folder) / "paper.npy")
        np.save(stack_path, stack)
        del stack
        results = {}
        if args.compare is not None:
            results["compared"] = run(args.compare.resolve(), stack_path, args.repeats)
        results["this"] = run(HERE, stack_path, args.repeats)
    report(results)


if __name__ == "__main__":
    main()
