"""Monte Carlo of the reported uncertainties: do their intervals cover the truth as often as they say?

    python benchmarks/mc_uncertainty.py poses [RUNS]       # the statistics alone (seconds)
    python benchmarks/mc_uncertainty.py pipeline [RUNS]    # rendered stacks, fits, registration
    python benchmarks/mc_uncertainty.py grid [RUNS] [--src OLD_SRC]   # issue 24's grid, old and new code
    python benchmarks/mc_uncertainty.py bias [RUNS] [--src OLD_SRC]   # the mean step's bias, small steps

``grid`` and ``bias`` run this tree's code and, with ``--src`` (e.g. a ``git worktree`` of an older
commit's ``src``), that code too, side by side in one run (two child processes, one per code, run
at once). ``grid`` simulates step series over the grid of issue 24: AR(1) steps of coefficient
phi 0, 0.5, 0.9, 0.95, measurement noise 0, 1 and 2 times the steps' SD, 30 to 1000 steps, AR(2)
(0.3, 0.5) steps, and bursts (runs of 6 steps at 0.35 of the mean, one per 60 steps, on AR(1)
0.7 steps); each run's poses (2 frames a position, the noise per axis and frame, orientation
with a 250 urad random walk per step about a curvature of -1.91 rad/mm) go through
``steps_table`` and ``summarize``. Per cell it prints the coverage of the 95 % intervals of the
mean step (its ``step_mean_dof`` where the code reports one, else ``n_eff - 1``), the curvature
and the actuator's step SD (``step_sd_corrected_nm`` against the process's SD), ``compare``'s
rejection rate on pairs of runs of equal means (false alarms at 0.05) and, for this tree, its
power at a true difference of 3 of its standard errors, the share of runs whose interval is
marked approximate and the coverage of the others. ``bias`` runs ``analyze_localizations`` on
``simulation.motion_cases.actuator_case`` tables (250 positions, 2 frames each, steps of 1, 1.6,
2, 5 and 47 nm in a random direction, pose noise 0.9 nm, white stage jitter 0.5 nm, a 40 um field), with 6
references and without, in actuator mode, and prints the mean step's bias, its Monte Carlo SE
and their ratio.

Each run simulates a scratch drive whose step sizes are AR(1) (phi = 0.7) and whose orientation
random-walks about the curvature's trend (250 urad a step). ``poses`` measures the true poses
with 0.9 nm / 70 urad of noise per frame (as ``tests/kinematics/test_uncertainty_coverage.py``);
``pipeline`` renders each stack (the paper's optics, 10 particles, stage jitter and device
rocking as the paper preset has them) and runs ``analyze`` on it.

Printed side by side, in one run: the coverage of the 95 % intervals of the mean step and of
the curvature, the median reported SE against the true scatter of the estimates, and the
rejection rate of ``compare`` on devices of equal mean, and the coverage of the step SD's
interval; each for this code's estimates and for
the reference methods it replaced (linear regression of theta on path length over the frames,
treating each as independent; no SE for the mean step, i.e. sd / sqrt(n); Welch's t-test;
sd / sqrt(2 (n - 1)) for the SD).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

sys.path.insert(0, "tests/kinematics")

from test_uncertainty_coverage import (
    CURVATURE_RAD_PER_MM,
    MOTION,
    NO_FITS,
    SETTINGS,  # noqa: E402
    STEP_MEAN_NM,
    measured_poses,
)

from napari_mems_kin import analyze, simulate  # noqa: E402
from napari_mems_kin.kinematics.compare import compare_devices  # noqa: E402
from napari_mems_kin.kinematics.steps import path_length_nm, steps_table  # noqa: E402
from napari_mems_kin.kinematics.uncertainties import summarize  # noqa: E402

#: The simulated actuator's step SD (the presets' 10.6 nm).
MOTION_SD_NM = 10.6


def regression_curvature(poses: pd.DataFrame, steps: pd.DataFrame) -> tuple[float, float]:
    """The replaced estimate: slope of theta on path length over every frame, linregress SE."""
    travelled = path_length_nm(poses, steps)
    theta = poses["theta_urad"].to_numpy()
    ok = np.isfinite(theta) & np.isfinite(travelled)
    fit = stats.linregress(travelled[ok] * 1e-6, theta[ok] * 1e-6)
    return float(fit.slope), float(fit.stderr)


def pose_run(seed: int) -> dict:
    poses = measured_poses(seed)
    steps = steps_table(poses, 2, 0)
    summary = summarize(NO_FITS, poses, steps, SETTINGS)
    return {"steps": steps, "summary": summary, "regression": regression_curvature(poses, steps)}


def pipeline_run(seed: int) -> dict:
    stack, truth = simulate(
        "paper", seed=seed, **{**MOTION, "n_positions": 250, "jitter_nm": 0.89, "device_rocking_urad": 66.0}
    )
    result = analyze(
        stack, pixel_size_nm=truth.parameters.pixel_size_nm, camera_offset_adu=0.0, camera_gain_adu_per_photon=1.0
    )
    return {
        "steps": result.steps,
        "summary": result.summary,
        "regression": regression_curvature(result.poses, result.steps),
    }


def report(results: list[dict]) -> None:
    summaries = [r["summary"] for r in results]

    def coverage(values, ses, truth, dofs=None):
        dofs = np.full(len(values), np.inf) if dofs is None else np.asarray(dofs)
        k = np.where(np.isfinite(dofs), stats.t.ppf(0.975, np.maximum(dofs, 1)), 1.959964)
        return float(np.mean(np.abs(np.asarray(values) - truth) <= k * np.asarray(ses)))

    mean = np.array([s["step_mean_nm"] for s in summaries])
    naive_se = np.array([s["step_sd_nm"] / np.sqrt(s["n_steps"]) for s in summaries])
    kappa = np.array([s["curvature_rad_per_mm"] for s in summaries])
    old = np.array([r["regression"] for r in results])
    rows = [
        (
            "mean step: coverage of 95 % interval",
            coverage(
                mean,
                [s["step_mean_se_nm"] for s in summaries],
                STEP_MEAN_NM,
                [s["step_n_effective"] - 1 for s in summaries],
            ),
            coverage(mean, naive_se, STEP_MEAN_NM),
        ),
        (
            "mean step: median SE / true scatter",
            np.median([s["step_mean_se_nm"] for s in summaries]) / mean.std(ddof=1),
            np.median(naive_se) / mean.std(ddof=1),
        ),
        (
            "curvature: coverage of 95 % interval",
            coverage(
                kappa,
                [s["curvature_se_rad_per_mm"] for s in summaries],
                CURVATURE_RAD_PER_MM,
                [s["curvature_n_effective"] - 1 for s in summaries],
            ),
            coverage(old[:, 0], old[:, 1], CURVATURE_RAD_PER_MM),
        ),
        (
            "curvature: median SE / true scatter",
            np.median([s["curvature_se_rad_per_mm"] for s in summaries]) / kappa.std(ddof=1),
            np.median(old[:, 1]) / old[:, 0].std(ddof=1),
        ),
    ]
    sd = np.array([s["step_sd_corrected_nm"] for s in summaries])
    rows.append(
        (
            "step SD: coverage of 95 % interval",
            coverage(
                sd,
                [s["step_sd_se_nm"] for s in summaries],
                MOTION_SD_NM,
                [s["step_n_effective"] - 1 for s in summaries],
            ),
            coverage(sd, sd / np.sqrt(2 * (np.array([s["n_steps"] for s in summaries]) - 1)), MOTION_SD_NM),
        )
    )
    pairs = [(results[i]["steps"], results[i + 1]["steps"]) for i in range(0, len(results) - 1, 2)]
    compared = [compare_devices(a, b) for a, b in pairs]
    rows.append(
        (
            "compare, equal means: rejection rate at 0.05",
            float(np.mean([c["p_value"] < 0.05 for c in compared])),
            float(np.mean([c["welch_p_value"] < 0.05 for c in compared])),
        )
    )
    print(
        f"{len(results)} runs, {len(pairs)} pairs; true scatter: mean step {mean.std(ddof=1):.3f} nm, "
        f"curvature {kappa.std(ddof=1):.3f} rad/mm"
    )
    print(f"{'':48s} {'this code':>10s} {'replaced':>10s} {'ratio':>8s}")
    for name, new, replaced in rows:
        print(f"{name:48s} {new:10.3f} {replaced:10.3f} {new / replaced if replaced else np.nan:8.2f}")


# --- issue 24: the grid of persistent, noisy series, and the bias of small steps -------------------

GRID_MEAN_NM, GRID_SD_NM = 10.0, 2.0
CURVATURE_RAD_PER_NM = CURVATURE_RAD_PER_MM * 1e-6
WALK_URAD, THETA_NOISE_URAD = 250.0, 70.0
BURST = dict(depth=0.35, length=6, rate=1 / 60)


def grid_cells() -> list[tuple[str, float, float, int]]:
    """(kind, phi, noise over step SD, steps) of the grid."""
    cells = [("ar1", phi, r, n) for phi in (0.0, 0.5, 0.9, 0.95) for r in (0.0, 1.0, 2.0) for n in (30, 100, 300, 1000)]
    cells += [("ar2", 0.0, r, n) for r in (0.0, 1.0) for n in (30, 100, 300, 1000)]
    cells += [("burst", 0.7, 1.0, n) for n in (30, 100, 300, 1000)]
    return cells


def step_process(kind: str, phi: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Step sizes (n,) nm: mean GRID_MEAN_NM, SD GRID_SD_NM about it (before the bursts)."""
    burn = 300
    e = rng.normal(size=n + burn)
    s = np.zeros(n + burn)
    if kind == "ar2":
        a1, a2 = 0.3, 0.5
        r1 = a1 / (1 - a2)
        scale = 1 / math.sqrt(1 / (1 - a1 * r1 - a2 * (a1 * r1 + a2)))
        for k in range(2, n + burn):
            s[k] = a1 * s[k - 1] + a2 * s[k - 2] + scale * e[k]
    else:
        scale = math.sqrt(1 - phi**2)
        for k in range(1, n + burn):
            s[k] = phi * s[k - 1] + scale * e[k]
    steps = GRID_MEAN_NM + GRID_SD_NM * s[burn:]
    if kind == "burst":
        inside = np.zeros(n, bool)
        for start in np.flatnonzero(rng.random(n) < BURST["rate"]):
            inside[start : start + BURST["length"]] = True
        steps = np.where(inside, steps * BURST["depth"], steps)
    return steps


def process_truth(kind: str, phi: float) -> tuple[float, float]:
    """The process's mean and SD of the steps (bursts: from 2e5 steps)."""
    if kind != "burst":
        return GRID_MEAN_NM, GRID_SD_NM
    steps = step_process(kind, phi, 200_000, np.random.default_rng(12345))
    return float(steps.mean()), float(steps.std())


def grid_poses(kind: str, phi: float, ratio: float, n: int, seed: int) -> pd.DataFrame:
    """A run's poses: n steps, 2 frames a position, noise ``ratio * GRID_SD_NM / sqrt(2)`` per axis and frame."""
    rng = np.random.default_rng(seed)
    steps = step_process(kind, phi, n, rng)
    turns = CURVATURE_RAD_PER_NM * steps + WALK_URAD * 1e-6 * rng.normal(size=n)
    theta = np.concatenate([[0.0], np.cumsum(turns)])  # (n + 1,) rad, per position
    heading = rng.uniform(0, 2 * np.pi) + theta[:-1]
    xy = np.vstack(
        [[0.0, 0.0], np.cumsum(steps[:, None] * np.column_stack([np.cos(heading), np.sin(heading)]), axis=0)]
    )
    per_frame = np.repeat(np.arange(n + 1), 2)
    sigma = ratio * GRID_SD_NM / math.sqrt(2)
    noisy = xy[per_frame] + sigma * rng.normal(size=(len(per_frame), 2))
    return pd.DataFrame(
        {
            "frame": np.arange(len(per_frame)),
            "x_nm": noisy[:, 0],
            "y_nm": noisy[:, 1],
            "theta_urad": theta[per_frame] * 1e6 + THETA_NOISE_URAD * rng.normal(size=len(per_frame)),
        }
    )


def _t95(dof) -> np.ndarray:
    dof = np.asarray(dof, np.float64)
    return np.where(np.isfinite(dof), stats.t.ppf(0.975, np.maximum(dof, 1.0)), 1.959964)


def _shifted(steps: pd.DataFrame, delta_nm: float) -> pd.DataFrame:
    out = steps.copy()
    is_step = out["kind"] == "step"
    for column in ("distance_nm", "step_nm"):
        if column in out.columns:
            out.loc[is_step, column] += delta_nm
    return out


def grid_child(runs: int) -> list[dict]:
    """Every cell of the grid with the code on the path; JSON-ready rows."""
    rows = []
    for cell_index, (kind, phi, ratio, n) in enumerate(grid_cells()):
        truth_mean, truth_sd = process_truth(kind, phi)
        mean_cover, kappa_cover, sd_cover, approximate, results = [], [], [], [], []
        for run in range(runs):
            poses = grid_poses(kind, phi, ratio, n, seed=1_000_003 * cell_index + run)
            steps = steps_table(poses, 2, 0)
            s = summarize(NO_FITS, poses, steps, SETTINGS)
            dof = s.get("step_mean_dof", s["step_n_effective"] - 1)
            mean_cover.append(abs(s["step_mean_nm"] - truth_mean) <= _t95(dof) * s["step_mean_se_nm"])
            kdof = s.get("curvature_dof", s["curvature_n_effective"] - 1)
            kappa_cover.append(
                abs(s["curvature_rad_per_mm"] - CURVATURE_RAD_PER_MM) <= _t95(kdof) * s["curvature_se_rad_per_mm"]
            )
            sd_cover.append(abs(s["step_sd_corrected_nm"] - truth_sd) <= _t95(dof) * s["step_sd_se_nm"])
            approximate.append(s.get("step_approximate", float("nan")))
            results.append((steps, s))
        equal, power = [], []
        for a, b in zip(results[0::2], results[1::2], strict=False):
            same = compare_devices(a[0], b[0])
            equal.append(same["p_value"] < 0.05)
            power.append(compare_devices(a[0], _shifted(b[0], 3 * same["difference_se_nm"]))["p_value"] < 0.05)
        flagged = np.asarray(approximate, np.float64)
        covered = np.asarray(mean_cover, bool)
        rows.append(
            {
                "cell": f"{kind} phi={phi:g} noise/sd={ratio:g} n={n}",
                "mean": float(np.mean(mean_cover)),
                "curvature": float(np.mean(kappa_cover)),
                "sd": float(np.mean(sd_cover)),
                "compare": float(np.mean(equal)),
                "power": float(np.mean(power)),
                "approximate": float(np.nanmean(flagged)) if np.isfinite(flagged).any() else float("nan"),
                "mean_not_approximate": float(covered[flagged == 0].mean()) if (flagged == 0).any() else float("nan"),
            }
        )
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def bias_child(runs: int) -> list[dict]:
    """The mean step's bias on motion-case tables, with and without references."""
    import importlib.util

    from napari_mems_kin.config.parameters import Parameters
    from napari_mems_kin.pipeline import analyze_localizations

    path = Path(__file__).resolve().parents[1] / "src" / "napari_mems_kin" / "simulation" / "motion_cases.py"
    spec = importlib.util.spec_from_file_location("_mc_motion_cases", path)
    cases = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = cases
    spec.loader.exec_module(cases)
    params = Parameters.from_mapping({"pixel_size_nm": 100.0, "frames_per_position": 2, "mode": "actuator"})
    rows = []
    for n_reference in (6, 0):
        for step_nm in (1.0, 1.6, 2.0, 5.0, 47.0):
            means, ses = [], []
            for run in range(runs):
                rng = np.random.default_rng(run)
                case = cases.actuator_case(
                    step_nm=step_nm,
                    n_positions=250,
                    n_reference=n_reference,
                    direction_rad=float(rng.uniform(0, 2 * np.pi)),
                    stage=cases.StageMotion(jitter_nm=0.5),
                    field_nm=(40000.0, 40000.0),
                    seed=run,
                )
                summary = analyze_localizations(case.table, params, case.frame_index).summary
                means.append(summary["step_mean_nm"])
                ses.append(summary["step_mean_se_nm"])
            means = np.asarray(means)
            mc_se = float(means.std(ddof=1) / math.sqrt(len(means)))
            rows.append(
                {
                    "cell": f"{step_nm:g} nm, {n_reference} references",
                    "bias": float(means.mean() - step_nm),
                    "mc_se": mc_se,
                    "ratio": float((means.mean() - step_nm) / mc_se),
                    "reported_se": float(np.median(ses)),
                }
            )
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def _children(mode: str, runs: int, src: Path | None) -> dict[str, list[dict]]:
    """Run ``mode``'s child with this tree's code and with ``src``'s at once; their rows by label."""
    here = Path(__file__).resolve()
    codes = {"new": here.parents[1] / "src"}
    if src is not None:
        codes["old"] = src.resolve()
    procs = {}
    for label, path in codes.items():
        env = {**os.environ, "PYTHONPATH": str(path), "NUMBA_NUM_THREADS": "1"}
        procs[label] = subprocess.Popen(
            [sys.executable, str(here), f"_{mode}_child", str(runs)], env=env, stdout=subprocess.PIPE, text=True
        )
    out = {}
    for label, proc in procs.items():
        stdout, _ = proc.communicate()
        if proc.returncode:
            raise SystemExit(f"the {label} code's {mode} run failed (exit {proc.returncode})")
        out[label] = json.loads(stdout)
    return out


def print_grid(rows: dict[str, list[dict]]) -> None:
    new, old = rows["new"], rows.get("old")
    columns = ("mean", "curvature", "sd", "compare")
    head = "".join(f"{c + ' old/new':>18s}" for c in columns) if old else "".join(f"{c:>11s}" for c in columns)
    print(f"{'cell':34s}{head}{'power@3SE':>11s}{'approx':>8s}{'mean|ok':>9s}")
    for i, row in enumerate(new):
        cells = "".join((f"{old[i][c]:9.2f}/{row[c]:<8.2f}" if old else f"{row[c]:11.2f}") for c in columns)
        print(
            f"{row['cell']:34s}{cells}{row['power']:11.2f}{row['approximate']:8.2f}{row['mean_not_approximate']:9.2f}"
        )
    for label, table in rows.items():
        judged = {c: np.array([r[c] for r in table]) for c in columns}
        within = {c: np.mean((judged[c] >= 0.90) & (judged[c] <= 0.99)) for c in ("mean", "curvature", "sd")}
        print(
            f"{label}: cells with coverage in 90-99 %: mean {within['mean']:.2f}, curvature {within['curvature']:.2f}, "
            f"SD {within['sd']:.2f}; compare false alarms <= 7 %: {np.mean(judged['compare'] <= 0.07):.2f}"
        )


def print_bias(rows: dict[str, list[dict]]) -> None:
    new, old = rows["new"], rows.get("old")
    print(f"{'case':26s}{'bias old':>10s}{'/SE':>7s}{'bias new':>10s}{'/SE':>7s}{'MC SE':>8s}{'reported SE':>13s}")
    for i, row in enumerate(new):
        before = f"{old[i]['bias']:10.3f}{old[i]['ratio']:7.1f}" if old else ""
        print(
            f"{row['cell']:26s}{before}{row['bias']:10.3f}{row['ratio']:7.1f}{row['mc_se']:8.3f}{row['reported_se']:13.3f}"
        )


def main(argv: list[str]) -> int:
    mode = argv[0] if argv else "poses"
    if mode in ("_grid_child", "_bias_child"):
        runs = int(argv[1])
        print(json.dumps(grid_child(runs) if mode == "_grid_child" else bias_child(runs)))
        return 0
    src = None
    if "--src" in argv:
        at = argv.index("--src")
        src = Path(argv[at + 1])
        argv = argv[:at] + argv[at + 2 :]
    started = time.perf_counter()
    if mode in ("grid", "bias"):
        runs = int(argv[1]) if len(argv) > 1 else (200 if mode == "grid" else 40)
        rows = _children(mode, runs, src)
        (print_grid if mode == "grid" else print_bias)(rows)
        print(f"{mode}: {runs} runs a cell, {time.perf_counter() - started:.0f} s")
        return 0
    runs = int(argv[1]) if len(argv) > 1 else (200 if mode == "poses" else 40)
    run = pose_run if mode == "poses" else pipeline_run
    results = [run(seed) for seed in range(runs)]
    report(results)
    print(f"{mode}: {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
