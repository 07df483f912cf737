"""``napari-mems-kin demo``: a small paper-like experiment, simulated and reported.

It simulates the paper's optics and constellation over a shorter run, writes the stack and its
ground truth, and prints the quantities the measurement reports beside their true values. The
columns the analysis recovers are filled in as the localization and kinematics stages land;
until then they read "pending".
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import TextIO

import numpy as np

from .precision import displacement_precision, localization_precision
from .simulate import simulate_truth, simulation_parameters, write_simulation

DEMO_OVERRIDES = dict(n_positions=60, seed=2012)


def _pooled_sd(values: np.ndarray, groups: np.ndarray) -> float:
    """Pooled standard deviation of ``values`` over the groups (equal-weight ANOVA form)."""
    total, dof = 0.0, 0
    for g in np.unique(groups):
        v = values[groups == g]
        if len(v) > 1:
            total += ((v - v.mean()) ** 2).sum()
            dof += len(v) - 1
    return float(np.sqrt(total / dof)) if dof else float("nan")


def truth_summary(truth) -> dict[str, float]:
    """What an ideal measurement of this simulated experiment should report."""
    p = truth.parameters
    poses, steps = truth.poses, truth.steps
    step_rows = steps[steps["kind"] == "step"]
    path_nm = np.concatenate([[0.0], np.cumsum(step_rows["distance_nm"].to_numpy())])
    theta_by_position = poses.groupby("position")["theta_urad"].first().to_numpy()
    slope = np.polyfit(path_nm[: len(theta_by_position)] * 1e-6, theta_by_position * 1e-6, 1)[0]
    return {
        "step_mean_nm": float(step_rows["distance_nm"].mean()),
        "step_sd_nm": float(step_rows["distance_nm"].std(ddof=1)),
        "curvature_rad_per_mm": float(slope),
        "sigma_x_nm": _pooled_sd(poses["observed_x_nm"].to_numpy(), poses["position"].to_numpy()),
        "sigma_y_nm": _pooled_sd(poses["observed_y_nm"].to_numpy(), poses["position"].to_numpy()),
        "orientation_sd_urad": _pooled_sd(poses["observed_theta_urad"].to_numpy(), poses["position"].to_numpy()),
        "localization_precision_nm": localization_precision(p.sigma_nm, p.pixel_size_nm, p.photons, p.background_photons),
        "centroid_precision_nm": localization_precision(
            p.sigma_nm, p.pixel_size_nm, p.photons, p.background_photons, p.n_particles),
        "displacement_precision_nm": displacement_precision(
            p.sigma_nm, p.pixel_size_nm, p.photons, p.background_photons, p.n_particles),
    }


def run_demo(out: str | Path | None = None, force: bool = False, stream: TextIO | None = None) -> int:
    """Simulate the demo experiment into ``out`` (a temporary folder if None) and report it."""
    started = time.perf_counter()
    params = simulation_parameters("paper", **DEMO_OVERRIDES)
    truth = simulate_truth(params)
    with tempfile.TemporaryDirectory(prefix="mems-kin-demo-") as scratch:
        folder = Path(out) if out is not None else Path(scratch)
        write_simulation(truth, folder, force=force)
        summary = truth_summary(truth)
        lines = [
            f"napari-mems-kin demo: {params.n_particles} particles in a "
            f"{params.constellation_diameter_nm / 1000:g} um constellation, {params.n_positions} positions x "
            f"{params.frames_per_position} frames, {truth.field_shape_px[1]} x {truth.field_shape_px[0]} px "
            f"at {params.pixel_size_nm:g} nm",
            f"{'quantity':<30}{'true':>12}{'recovered':>12}",
        ]
        for key, value in summary.items():
            lines.append(f"{key:<30}{value:>12.4g}{'pending':>12}")
        lines.append(
            "recovered values arrive with 'localize' and 'analyze'; the stack and truth are in "
            + (str(folder) if out is not None else "a temporary folder (use --out DIR to keep them)")
        )
        lines.append(f"done in {time.perf_counter() - started:.1f} s")
        print("\n".join(lines), file=stream)
    return 0
