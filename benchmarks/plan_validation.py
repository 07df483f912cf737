"""``plan``'s predictions against the simulator: predicted vs measured, design by design.

    python benchmarks/plan_validation.py [POSITIONS]

Each design is simulated (the stack rendered with its optics, its constellation placed at random
by the simulator, 2 frames a position unless said, no steps' noise beyond the design's) and
analysed with the defaults and the simulator's camera calibration; ``plan`` is given the same
design, with the constellation's RMS radius read from the truth (the design's size). Printed:
sigma_x, sigma_y (nm per axis and frame), the orientation's SD (urad per frame) and the 2-D step
uncertainty, predicted and measured (the rest pairs' pooled SDs), with their ratio, and what
``plan`` says dominates.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from napari_mems_kin import analyze, simulate
from napari_mems_kin.plan import Design, plan_design

STILL = dict(n_transients=0, device_rocking_urad=0.0, rotation_jitter_urad=0.0)
#: name -> (preset, simulation overrides); the design follows from the simulation's parameters
DESIGNS = {
    "paper: 10 particles, 257k photons": ("paper", dict(jitter_nm=0.0, **STILL)),
    "small: 6 particles, jitter 0.89 nm": ("small", dict(jitter_nm=0.89, **STILL)),
    "4 dim particles (20k), background 50": (
        "small",
        dict(n_particles=4, photons=20000.0, background_photons=50.0, jitter_nm=0.0, **STILL),
    ),
    "10 unequal particles (20x), 60k": ("paper", dict(photons=60000.0, photon_ratio=20.0, jitter_nm=0.0, **STILL)),
    "6 particles + 4 references, jitter 2 nm": (
        "small",
        dict(n_reference=4, jitter_nm=2.0, photons=80000.0, **STILL),
    ),
    "100 nm pixels, PSF 200 nm, 3 frames": (
        "small",
        dict(pixel_size_nm=100.0, sigma_nm=200.0, frames_per_position=3, jitter_nm=0.5, **STILL),
    ),
}


def design_of(truth) -> Design:
    p = truth.parameters
    device = truth.particles[(truth.particles["frame"] == 0) & (truth.particles["role"] == "device")]
    xy = device[["x_nm", "y_nm"]].to_numpy()
    radius = float(np.sqrt(np.mean(np.sum((xy - xy.mean(axis=0)) ** 2, axis=1))))
    return Design(
        n_particles=p.n_particles,
        photons=p.photons,
        photon_ratio=p.photon_ratio,
        constellation_rms_radius_nm=radius,
        background_photons=p.background_photons,
        pixel_size_nm=p.pixel_size_nm,
        sigma_nm=p.sigma_nm,
        jitter_nm=p.jitter_nm,
        rotation_jitter_urad=p.rotation_jitter_urad + p.device_rocking_urad,
        n_reference=p.n_reference,
        frames_per_position=p.frames_per_position,
        step_nm=p.step_mean_nm,
        step_sd_nm=p.step_sd_nm,
    )


def main(argv: list[str]) -> int:
    positions = int(argv[0]) if argv else 120
    started = time.perf_counter()
    keys = ("sigma_x_nm", "sigma_y_nm", "orientation_sd_urad", "displacement_uncertainty_nm")
    print(f"{'design':42s}" + "".join(f"{k:>30s}" for k in keys) + "   dominant")
    worst = 0.0
    for name, (preset, overrides) in DESIGNS.items():
        stack, truth = simulate(preset, seed=5, n_positions=positions, **overrides)
        result = analyze(
            stack,
            pixel_size_nm=truth.parameters.pixel_size_nm,
            camera_gain_adu_per_photon=truth.parameters.gain_adu_per_photon,
            camera_offset_adu=truth.parameters.offset_adu,
            frames_per_position=truth.parameters.frames_per_position,
        )
        predicted = plan_design(design_of(truth))
        cells = []
        for key in keys:
            ratio = result.summary[key] / predicted[key]
            worst = max(worst, abs(ratio - 1))
            cells.append(f"{predicted[key]:9.3f} {result.summary[key]:9.3f} ({ratio:5.3f})")
        print(f"{name:42s}" + "".join(f"{c:>30s}" for c in cells) + f"   {predicted['dominant']['translation']}")
    print(f"(predicted measured (measured / predicted)); largest |ratio - 1| {worst:.3f}")
    print(f"{positions} positions a design, {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
