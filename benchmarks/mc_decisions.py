"""What the analysis decides moves, by Monte Carlo on ground-truth cases: false calls, power, segmentation.

Run: ``.venv/bin/python benchmarks/mc_decisions.py [--reps 80] [--quick] [--seed 0] [--src PATH] [--sections abc]``
(the default, 80 runs a case, takes about 15 min on 2 cores with the code of 5f9b600).

Each run simulates a localization table with its truth
(:mod:`napari_mems_kin.simulation.motion_cases`, loaded from this tree by its file path), analyses it
with ``analyze_localizations`` under the default parameters but the pixel size (100 nm) and the
frames per position, and scores what the analysis said. One table is printed, in three sections:

(a) Still stages, 20 particles with SEs log-uniform on 0.5 to 3 nm, 240 frames and 2 frames a
    position unless the row says otherwise: white jitter 2 nm; drift (0.5, -0.3) nm/frame; random
    walk 0.5 nm/frame; AR(1) jitter of coefficient 0.7, SD 12.9 nm along an axis at a random angle
    and 1.1 nm across; white 2 + drift (0.5, -0.3) + walk 0.5 at 1 and 3 frames a position; "all" =
    white 1 + drift (0.1, -0.05) + walk 0.3 + the AR(1) jitter, at 1 to 3 frames a position, 40
    and 1000 frames (the 1000-frame row runs half the reps), and with 5 % of the fits missed and 2 %
    spurious points. ``called`` is the share of runs in which something is called moving (a false
    call), with its Wilson 95 % interval (its upper end the bound); ``refused`` the share refused
    with an InputError (not a false call, but reported; a refused run counts as not called).
(b) A device (6 particles, pose noise 0.9 nm per axis and frame, 40 positions, steps in a random
    direction) stepping 1, 1.6, 2, 3 or 5 nm, with 6 references or none, 2 or 1 frames per position,
    on a stage drifting (0.05, -0.03) nm/frame with a random walk of 0.1 nm/frame: ``called`` is the
    power (the device called moving), ``meas/true`` the mean measured step (the steps table's
    ``step`` rows) over the true one, ``MDS`` the median minimum detectable step of the device's
    body (new code only).
(c) Small travel (3 nm x 40 positions), two devices (3 and 2 nm, at right angles), a device turning
    0.34 rad and a full turn about its centroid, a device with 250 nm one-frame excursions every 10
    frames (resting, and stepping 3 nm), all on (b)'s stage and at 2 frames a position: ``wrong`` is
    the share of the analysed (not refused) runs whose segmentation is wrong (see
    :func:`segmentation_wrong`), ``lost`` the share of the device's points in excursion frames that
    lose their track (``particle == -1``).

How a result is read, so that the script runs on the old code and on the new:

- called moving: if ``summary["bodies"]`` exists, a body whose ``role`` is ``"moving"`` (in (b)
  and (c) the body that holds most of the device's tracks, when the entries list their ``particles``); else
  ``summary["mode"] == "actuator"``.
- bodies: the ``body`` column of ``result.localizations`` if present (each track's most frequent
  value; -1, "", "none", "unassigned" and missing values are no body); else the ``role`` column
  (``device``, and ``reference``/``stage``; ``unassigned`` is no body).

A missing key gives NaN, never a crash; an exception other than InputError is counted under
``err`` and its first message printed after the table.

``--src PATH`` runs the analysis of another checkout (e.g. ``git worktree add /tmp/wt_before
<commit>``, then ``--src /tmp/wt_before/src``; fill its numba cache first with
``PYTHONPATH=/tmp/wt_before/src .venv/bin/python -m napari_mems_kin.precompile``).
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]
MOTION_CASES = HERE / "src" / "napari_mems_kin" / "simulation" / "motion_cases.py"
#: A track with fewer points is left out of the segmentation's score.
MIN_TRACK_POINTS = 5
#: The z of a two-sided 95 % interval.
Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a share ``k / n``; (nan, nan) when ``n`` is 0."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def load_motion_cases():
    """This tree's motion_cases module, loaded by its file path (whatever napari_mems_kin is)."""
    spec = importlib.util.spec_from_file_location("_mc_motion_cases", MOTION_CASES)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


# --- reading a result, old or new --------------------------------------------------------------------


def _entries(summary: dict) -> list[dict] | None:
    """The body entries of ``summary["bodies"]`` (a list, or a dict keyed by body), None without."""
    bodies = summary.get("bodies") if isinstance(summary, dict) else None
    if bodies is None:
        return None
    if isinstance(bodies, dict):
        out = []
        for key, entry in bodies.items():
            if isinstance(entry, dict):
                out.append({"_key": key, **entry})
        return out
    return [e for e in bodies if isinstance(e, dict)] if isinstance(bodies, (list, tuple)) else []


def _particles_of(entry: dict) -> set | None:
    particles = entry.get("particles")
    if particles is None:
        return None
    try:
        return {int(p) for p in particles}
    except (TypeError, ValueError):
        return None


def _entry_for(entries: list[dict], tracks: set) -> dict | None:
    """The body entry holding most of ``tracks`` (None if no entry lists its particles or none holds one)."""
    best, best_n = None, 0
    for entry in entries:
        particles = _particles_of(entry)
        if particles is not None and len(particles & tracks) > best_n:
            best, best_n = entry, len(particles & tracks)
    return best


def called_moving(result, device_tracks: set | None = None) -> float:
    """1.0 if the result calls something (with ``device_tracks``: the device's body) moving, 0.0 if
    not, NaN if it cannot say."""
    summary = getattr(result, "summary", None) or {}
    entries = _entries(summary)
    if entries is not None:
        if device_tracks:
            entry = _entry_for(entries, device_tracks)
            if entry is not None:
                return float(entry.get("role") == "moving")
        return float(any(e.get("role") == "moving" for e in entries))
    mode = summary.get("mode")
    return float(mode == "actuator") if mode is not None else float("nan")


def minimum_detectable_step(result, device_tracks: set | None = None) -> float:
    """The ``minimum_detectable_step_nm`` of the device's body (or of the body with most
    particles, or the least over the bodies), NaN where absent."""
    entries = _entries(getattr(result, "summary", None) or {})
    if not entries:
        return float("nan")
    entry = _entry_for(entries, device_tracks) if device_tracks else None
    if entry is None:
        sized = [(len(_particles_of(e) or ()), e) for e in entries]
        if any(n for n, _ in sized):
            entry = max(sized, key=lambda pair: pair[0])[1]
    values = [entry.get("minimum_detectable_step_nm")] if entry is not None else []
    if entry is None:
        values = [e.get("minimum_detectable_step_nm") for e in entries]
    values = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(float(v))]
    return min(values) if values else float("nan")


def _majority(values) -> object:
    counts = values.value_counts(dropna=False)
    return counts.index[0] if len(counts) else None


def _no_body(value) -> bool:
    if value is None:
        return True
    if isinstance(value, float) and math.isnan(value):
        return True
    if isinstance(value, str):
        return value.strip().lower() in ("", "none", "unassigned", "nan", "-1")
    try:
        return int(value) < 0
    except (TypeError, ValueError):
        return False


def track_table(result):
    """Per linked track (particle >= 0): its points, its majority true body and its tool body
    (``group``: a label, None for no body), and whether the groups came from a ``body`` column."""
    loc = result.localizations
    linked = loc[loc["particle"] >= 0]
    grouped = linked.groupby("particle")
    tracks = grouped.agg(points=("frame", "size"), true_body=("true_body", _majority))
    if "body" in loc.columns:
        tracks["group"] = [None if _no_body(v) else v for v in grouped["body"].agg(_majority)]
        from_body = True
    else:
        names = {"device": "device", "reference": "substrate", "stage": "substrate"}
        tracks["group"] = [names.get(v) for v in grouped["role"].agg(_majority)]
        from_body = False
    return tracks, from_body


def segmentation_wrong(result, moving: tuple[str, ...]) -> bool:
    """Whether the result groups the tracks wrongly.

    The tracks scored have at least :data:`MIN_TRACK_POINTS` points and a true body (their points'
    most frequent ``true_body``) other than "none". For each truly moving body ``B`` (``device``,
    ``device2``), the tool's group holding most of ``B``'s tracks must hold exactly those tracks
    (no track of ``B`` elsewhere or without a body, no reference or other device's track with
    them). With the old code's roles, only the ``device`` role can be a moving body's group, so a
    second device is always wrong there."""
    tracks, from_body = track_table(result)
    scored = tracks[(tracks["points"] >= MIN_TRACK_POINTS) & (tracks["true_body"] != "none")]
    for name in moving:
        truth = set(scored.index[scored["true_body"] == name])
        if not truth:
            return True
        candidates = scored[scored["group"].notna()]
        if not from_body:
            candidates = candidates[candidates["group"] == "device"]
        overlap = candidates.loc[candidates.index.isin(truth), "group"]
        if overlap.empty:
            return True
        group = _majority(overlap)
        members = set(scored.index[scored["group"] == group])
        if members != truth:
            return True
    return False


def mean_step_ratio(result, true_step_nm: float, device_tracks: set | None = None) -> float:
    """Mean measured step (``distance_nm`` of the steps table's ``step`` rows) over the true step."""
    steps = getattr(result, "steps", None)
    if steps is None or "distance_nm" not in getattr(steps, "columns", ()) or not true_step_nm:
        return float("nan")
    rows = steps[steps["kind"] == "step"] if "kind" in steps.columns else steps
    if "body" in rows.columns and device_tracks:
        entry = _entry_for(_entries(result.summary) or [], device_tracks)
        key = None if entry is None else entry.get("body", entry.get("_key"))
        if key is not None and (rows["body"] == key).any():
            rows = rows[rows["body"] == key]
    distance = rows["distance_nm"].to_numpy(dtype=float)
    distance = distance[np.isfinite(distance)]
    return float(distance.mean() / true_step_nm) if len(distance) else float("nan")


def lost_share(result, case) -> float:
    """Share of the device's points in excursion frames whose ``particle`` is -1."""
    frames = case.truth.get("excursion_frames", ())
    if not len(frames):
        return float("nan")
    loc = result.localizations
    mask = (loc["true_body"] == "device") & loc["frame"].isin(frames)
    return float((loc.loc[mask, "particle"] < 0).mean()) if mask.any() else float("nan")


# --- the runs ------------------------------------------------------------------------------------------


@dataclass
class Row:
    section: str
    label: str
    make: Callable[[int, np.random.Generator], object]  # (seed, rng) -> MotionCase
    step_nm: float = 0.0
    weight: float = 1.0  # the share of --reps this row runs
    runs: int = 0
    refused: int = 0
    errors: int = 0
    called: list = field(default_factory=list)
    ratio: list = field(default_factory=list)
    mds: list = field(default_factory=list)
    wrong: list = field(default_factory=list)
    lost: list = field(default_factory=list)
    first_error: str = ""


def _device_tracks(result, name: str = "device") -> set:
    tracks, _ = track_table(result)
    return set(tracks.index[(tracks["true_body"] == name) & (tracks["points"] >= MIN_TRACK_POINTS)])


def run_row(row: Row, reps: int, seed: int, section_id: int, row_id: int, api) -> None:
    analyze, parameters, input_error = api
    for rep in range(reps):
        state = np.random.SeedSequence([seed, section_id, row_id, rep]).generate_state(2)
        rng = np.random.default_rng(state[1])
        case = row.make(int(state[0]), rng)
        row.runs += 1
        params = parameters({"pixel_size_nm": case.pixel_size_nm, "frames_per_position": case.frames_per_position})
        try:
            result = analyze(case.table, params, case.frame_index)
        except input_error:
            row.refused += 1
            row.called.append(0.0)  # a refusal is not a call
            continue
        except Exception:  # the code under test may be in flux: count, keep going
            row.errors += 1
            if not row.first_error:
                row.first_error = traceback.format_exc(limit=-1).strip().splitlines()[-1]
            continue
        try:
            score(row, case, result)
        except Exception:
            row.errors += 1
            if not row.first_error:
                row.first_error = "scoring: " + traceback.format_exc(limit=-1).strip().splitlines()[-1]


def score(row: Row, case, result) -> None:
    moving = tuple(case.truth["moving"])
    if row.section == "a":
        row.called.append(called_moving(result))
        row.mds.append(minimum_detectable_step(result))
        return
    device = _device_tracks(result)
    row.called.append(called_moving(result, device))
    if row.section == "b":
        row.ratio.append(mean_step_ratio(result, row.step_nm, device))
        row.mds.append(minimum_detectable_step(result, device))
    else:
        row.wrong.append(float(segmentation_wrong(result, moving)))
        row.lost.append(lost_share(result, case))


def sections(mc) -> dict[str, list[Row]]:
    """The rows of each section (``mc``: the motion_cases module)."""
    S = mc.StageMotion
    ar = dict(correlated_jitter_nm=(12.9, 1.1), correlation=0.7)

    def still(label, n_frames=240, fpp=2, drop=0.0, spurious=0.0, **stage):
        def make(seed, rng):
            motion = S(**stage, axis_rad=float(rng.uniform(0, np.pi))) if stage else None
            return mc.still_stage_case(
                n_frames=n_frames,
                frames_per_position=fpp,
                stage=motion,
                drop_fraction=drop,
                spurious_fraction=spurious,
                seed=seed,
            )

        return Row("a", f"still: {label}, {n_frames} f, fpp {fpp}", make, weight=0.5 if n_frames >= 1000 else 1.0)

    wdw = dict(jitter_nm=2.0, drift_nm_per_frame=(0.5, -0.3), random_walk_nm=0.5)
    combined = dict(jitter_nm=1.0, drift_nm_per_frame=(0.1, -0.05), random_walk_nm=0.3, **ar)
    a = [
        still("localization noise only"),
        still("white 2 nm", jitter_nm=2.0),
        still("drift (0.5, -0.3) nm/f", drift_nm_per_frame=(0.5, -0.3)),
        still("random walk 0.5 nm/f", random_walk_nm=0.5),
        still("AR(1) 0.7, 12.9/1.1 nm", **ar),
        still("white 2 + drift (0.5, -0.3) + walk 0.5", fpp=1, **wdw),
        still("white 2 + drift (0.5, -0.3) + walk 0.5", fpp=3, **wdw),
        still("all", fpp=1, **combined),
        still("all", fpp=2, **combined),
        still("all", fpp=3, **combined),
        still("all", n_frames=40, **combined),
        still("all", n_frames=1000, **combined),
        still("all, 5% missed, 2% spurious", drop=0.05, spurious=0.02, **combined),
    ]
    slow = S(drift_nm_per_frame=(0.05, -0.03), random_walk_nm=0.1)

    def stepping(step, n_reference, fpp):
        def make(seed, rng):
            return mc.actuator_case(
                step_nm=step,
                frames_per_position=fpp,
                n_reference=n_reference,
                direction_rad=float(rng.uniform(0, 2 * np.pi)),
                stage=slow,
                seed=seed,
            )

        refs = f"{n_reference} refs" if n_reference else "no refs"
        return Row("b", f"device {step:g} nm steps, {refs}, fpp {fpp}", make, step_nm=step)

    b = [stepping(s, r, f) for f in (2, 1) for r in (6, 0) for s in (1.0, 1.6, 2.0, 3.0, 5.0)]

    def angle(rng):
        return float(rng.uniform(0, 2 * np.pi))

    def small_travel(seed, rng):
        return mc.small_travel_case(direction_rad=angle(rng), stage=slow, seed=seed)

    def two_devices(seed, rng):
        d = angle(rng)
        return mc.two_devices_case(direction_rad=(d, d + np.pi / 2), stage=slow, seed=seed)

    def rotating(total_rad):
        return lambda seed, rng: mc.rotating_device_case(total_rotation_rad=total_rad, stage=slow, seed=seed)

    def excursions(step_nm):
        def make(seed, rng):
            d = angle(rng)
            return mc.excursion_case(
                step_nm=step_nm, direction_rad=d, excursion_direction_rad=d + np.pi / 2, stage=slow, seed=seed
            )

        return make

    c = [
        Row("c", "small travel: 3 nm x 40, 6 + 6 refs", small_travel),
        Row("c", "two devices: 3 and 2 nm, 5 + 5 + 6 refs", two_devices),
        Row("c", "rotating 0.34 rad, 6 + 6 refs", rotating(0.34)),
        Row("c", "rotating 2 pi (full turn), 6 + 6 refs", rotating(2 * np.pi)),
        Row("c", "excursions 250 nm every 10 f, rests, 6 + 10 refs", excursions(0.0)),
        Row("c", "excursions 250 nm every 10 f, 3 nm steps, 6 + 10", excursions(3.0)),
    ]
    return {"a": a, "b": b, "c": c}


SECTION_TITLES = {
    "a": "(a) still stages: called = false-call rate (something called moving)",
    "b": "(b) power: called = device called moving; stage drift (0.05, -0.03) nm/f + walk 0.1 nm/f",
    "c": "(c) segmentation: wrong = share of analysed runs grouped wrongly; lost = excursion points unlinked",
}


def _share(values: list) -> tuple[float, int, int]:
    finite = [v for v in values if isinstance(v, float) and not math.isnan(v)]
    return (sum(finite) / len(finite) if finite else float("nan")), int(round(sum(finite))), len(finite)


def _fmt(value: float, digits: int = 2) -> str:
    return "nan" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _interval(k: int, n: int) -> str:
    low, high = wilson(k, n)
    return f"[{_fmt(low)}, {_fmt(high)}]"


def _median(values: list) -> float:
    finite = [v for v in values if isinstance(v, float) and math.isfinite(v)]
    return float(np.median(finite)) if finite else float("nan")


def _mean(values: list) -> float:
    finite = [v for v in values if isinstance(v, float) and math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def header(width: int) -> str:
    return (
        f"{'case':<{width}} {'runs':>4} {'refused':>7} {'err':>3} {'called':>6} {'called 95% CI':>13}  "
        f"{'meas/true':>9} {'MDS nm':>6} {'wrong':>5} {'wrong 95% CI':>12}  {'lost':>5}"
    )


def format_row(row: Row, width: int) -> str:
    called, k, n = _share(row.called)
    refused = row.refused / row.runs if row.runs else float("nan")
    cells = [
        f"{row.label:<{width}}",
        f"{row.runs:>4}",
        f"{_fmt(refused):>7}",
        f"{row.errors:>3}",
        f"{_fmt(called):>6}",
        f"{_interval(k, n):>13} ",
    ]
    if row.section == "b":
        cells += [f"{_fmt(_mean(row.ratio)):>9}", f"{_fmt(_median(row.mds)):>6}"]
    elif row.section == "a":
        cells += [f"{'-':>9}", f"{_fmt(_median(row.mds)):>6}"]
    else:
        cells += [f"{'-':>9}", f"{'-':>6}"]
    if row.section == "c":
        wrong, kw, nw = _share(row.wrong)
        lost = _mean(row.lost)
        cells += [f"{_fmt(wrong):>5}", f"{_interval(kw, nw):>12} ", f"{'-' if math.isnan(lost) else _fmt(lost, 3):>5}"]
    else:
        cells += [f"{'-':>5}", f"{'-':>12} ", f"{'-':>5}"]
    return " ".join(cells)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=80, help="runs per case (default 80; the 1000-frame case half)")
    parser.add_argument("--quick", action="store_true", help="3 runs per case")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--src", type=Path, help="the src directory of another checkout to analyse with")
    parser.add_argument("--sections", default="abc", help="which sections to run (default abc)")
    args = parser.parse_args(argv)
    if args.src is not None:
        sys.path.insert(0, str(args.src.resolve()))
    import napari_mems_kin
    from napari_mems_kin.config.parameters import Parameters
    from napari_mems_kin.errors import InputError
    from napari_mems_kin.pipeline import analyze_localizations

    mc = load_motion_cases()
    reps = 3 if args.quick else args.reps
    api = (analyze_localizations, Parameters.from_mapping, InputError)
    where = Path(napari_mems_kin.__file__).resolve().parent
    print(f"napari_mems_kin from {where}; motion cases from {MOTION_CASES}")
    print(f"reps {reps} per case (the 1000-frame case {max(1, round(reps * 0.5))}), seed {args.seed}")
    started = time.perf_counter()
    warm = mc.actuator_case(seed=0)  # numba's first calls and imports, outside the sections' times
    try:
        analyze_localizations(warm.table, Parameters.from_mapping({"pixel_size_nm": 100.0}), warm.frame_index)
    except Exception:  # noqa: BLE001 - only a warm-up
        pass
    print(f"warm-up {time.perf_counter() - started:.1f} s")
    print()
    table = sections(mc)
    width = max(len(row.label) for rows in table.values() for row in rows)
    print(header(width))
    errors = []
    total = time.perf_counter()
    for section_id, (name, rows) in enumerate(table.items()):
        if name not in args.sections:
            continue
        print(SECTION_TITLES[name])
        began = time.perf_counter()
        for row_id, row in enumerate(rows):
            n = max(1, round(reps * row.weight))
            run_row(row, n, args.seed, section_id, row_id, api)
            print(format_row(row, width), flush=True)
            if row.first_error:
                errors.append(f"{row.label}: {row.first_error}")
        print(f"  section ({name}) wall time {time.perf_counter() - began:.0f} s")
    print(f"total wall time {time.perf_counter() - total:.0f} s")
    for line in errors:
        print(f"error: {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
