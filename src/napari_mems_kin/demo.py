"""``napari-mems-kin demo``: a small paper-like experiment, simulated and reported.

It simulates the paper's optics and constellation over a shorter run, analyzes the stack the
way ``analyze`` does, and prints the quantities the measurement reports beside their true values.
With ``--out DIR`` the stack, its ground truth and the analysis (``DIR/analysis``) are kept.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TextIO

import numpy as np

from .kinematics.uncertainties import pooled_sd, uncertainty
from .localization.precision import displacement_precision, localization_precision
from .simulation.simulator import simulate, write_simulation

DEMO_OVERRIDES = dict(n_positions=60, seed=2012)
#: The summary's standard uncertainty of each statistic the demo prints.
STANDARD_UNCERTAINTY = {
    "step_mean_nm": "step_mean_combined_uncertainty_nm",
    "step_sd_nm": "step_sd_se_nm",
    "curvature_rad_per_mm": "curvature_se_rad_per_mm",
}


def truth_summary(truth) -> dict[str, float]:
    """What an ideal measurement of this simulated experiment should report."""
    p = truth.parameters
    poses, steps = truth.poses, truth.steps
    step_rows = steps[steps["kind"] == "step"]
    # the path's turn over its length (the true turns include the device's rocking in each frame)
    slope = step_rows["dtheta_urad"].sum() / step_rows["distance_nm"].sum()  # urad/nm = rad/mm
    sigma_x = pooled_sd(poses["observed_x_nm"].to_numpy(), poses["position"].to_numpy())
    sigma_y = pooled_sd(poses["observed_y_nm"].to_numpy(), poses["position"].to_numpy())
    sigma_theta = pooled_sd(poses["observed_theta_urad"].to_numpy(), poses["position"].to_numpy())
    displacement_u, rotation_u = uncertainty(sigma_x, sigma_y, sigma_theta)
    return {
        "n_steps": float(len(step_rows)),
        "step_mean_nm": float(step_rows["distance_nm"].mean()),
        "step_sd_nm": float(step_rows["distance_nm"].std(ddof=1)),
        "curvature_rad_per_mm": float(slope),
        "sigma_x_nm": sigma_x,
        "sigma_y_nm": sigma_y,
        "displacement_uncertainty_nm": displacement_u,
        "orientation_sd_urad": sigma_theta,
        "rotation_uncertainty_urad": rotation_u,
        "localization_precision_nm": localization_precision(
            p.sigma_nm, p.pixel_size_nm, p.photons, p.background_photons
        ),
        "centroid_precision_nm": localization_precision(
            p.sigma_nm, p.pixel_size_nm, p.photons, p.background_photons, p.n_particles
        ),
        # the 2-D error of a step, like displacement_uncertainty_nm: sqrt(2) axes of eq. (2)'s sqrt(2) sigma
        "displacement_precision_nm": np.sqrt(2)
        * displacement_precision(p.sigma_nm, p.pixel_size_nm, p.photons, p.background_photons, p.n_particles),
    }


def run_demo(out: str | Path | None = None, force: bool = False, stream: TextIO | None = None) -> int:
    """Simulate the demo experiment, analyze it and print recovered beside true values.

    The true uncertainties are the pooled SDs of the simulated (observed) poses, without
    localization error; the recovered ones include it, so they sit slightly above.
    """
    from .io.transactions import check_output_folder
    from .pipeline import analyze
    from .results.result import RESULT_FILES

    started = time.perf_counter()
    stack, truth = simulate("paper", **DEMO_OVERRIDES)
    params = truth.parameters
    if out is not None:
        check_output_folder(Path(out) / "analysis", RESULT_FILES, force)
        write_simulation(truth, out, force=force)
    result = analyze(
        stack,
        pixel_size_nm=params.pixel_size_nm,
        source="demo (simulated)",
        camera_gain_adu_per_photon=params.gain_adu_per_photon,
        camera_offset_adu=params.offset_adu,
    )
    if out is not None:
        result.save(Path(out) / "analysis", force=force)
    expected = truth_summary(truth)
    recovered = result.summary
    lines = [
        f"napari-mems-kin demo: {params.n_particles} particles in a "
        f"{params.constellation_diameter_nm / 1000:g} um constellation, {params.n_positions} positions x "
        f"{params.frames_per_position} frames, {truth.field_shape_px[1]} x {truth.field_shape_px[0]} px "
        f"at {params.pixel_size_nm:g} nm",
        f"{'quantity':<30}{'true':>12}{'recovered':>12}{'u(recovered)':>14}",
    ]
    for key, value in expected.items():
        u = recovered.get(STANDARD_UNCERTAINTY.get(key, ""), float("nan"))
        lines.append(
            f"{key:<30}{value:>12.4g}{recovered.get(key, float('nan')):>12.4g}"
            + (f"{u:>14.3g}" if np.isfinite(u) else "")
        )
    lines.append(
        "uncertainties: 'true' is the pooled SD of the simulated poses (jitter only); 'recovered' adds the "
        "localization error, as the measurement must; u(recovered): standard uncertainty (HAC, with the pixel "
        "size's share), see summary.json's uncertainty_budget"
    )
    if out is not None:
        lines.append(f"stack and truth in {out}, analysis in {Path(out) / 'analysis'}")
    lines.append(f"done in {time.perf_counter() - started:.1f} s")
    print("\n".join(lines), file=stream)
    return 0
