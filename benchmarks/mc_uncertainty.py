"""Monte Carlo of the reported uncertainties: do their intervals cover the truth as often as they say?

    python benchmarks/mc_uncertainty.py poses [RUNS]       # the statistics alone (seconds)
    python benchmarks/mc_uncertainty.py pipeline [RUNS]    # rendered stacks, fits, registration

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

import sys
import time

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


def main(argv: list[str]) -> int:
    mode = argv[0] if argv else "poses"
    runs = int(argv[1]) if len(argv) > 1 else (200 if mode == "poses" else 40)
    started = time.perf_counter()
    run = pose_run if mode == "poses" else pipeline_run
    results = [run(seed) for seed in range(runs)]
    report(results)
    print(f"{mode}: {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
