"""Samples unlike the presets: step error against what the noise predicts, code against code.

    python benchmarks/bench_real_samples.py make DIR      # simulate the cases (needs this code)
    python benchmarks/bench_real_samples.py analyze DIR   # analyze them with the code on the path

``make`` writes each case's stack, its true steps and the step error the fits' precision
predicts (eq. 1 for each particle from its true photons, the inverse-variance optimum for the
constellation's centroid, plus the references' centroid where they correct the drift).
``analyze`` runs ``analyze`` with its defaults (and the simulator's camera calibration where the
code takes it) and prints, per case, the RMS step error (nm per axis) and its ratio to the
prediction. Run ``analyze`` once with this tree and once with an older checkout on
``PYTHONPATH`` to compare code against code on the same stacks.
"""

from __future__ import annotations

import inspect
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

PIXEL_NM = 46.82
STILL = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)
CASES = {
    "unequal particles, gradients": (
        "paper",
        dict(n_positions=30, seed=31, photon_ratio=20.0, illumination_gradient=0.3, background_gradient=0.5, **STILL),
    ),
    "3 references in 2 um, 13 um away": (
        "paper",
        dict(
            n_positions=60,
            seed=33,
            n_reference=3,
            reference_layout="cluster",
            reference_cluster_diameter_nm=2000.0,
            reference_distance_nm=13000.0,
            drift_nm_per_frame=(0.3, -0.2),
            drift_random_walk_nm=0.3,
            jitter_nm=0.89,
            rotation_jitter_urad=0.0,
            device_rocking_urad=0.0,
            n_transients=0,
        ),
    ),
    "unequal precisions (30x photons)": ("paper", dict(n_positions=80, seed=32, photon_ratio=30.0, **STILL)),
    "long transients, 2 frames/position": (
        "small",
        dict(
            n_positions=30,
            seed=35,
            n_transients=2,
            transient_depth=0.1,
            transient_length_steps=6,
            jitter_nm=0.0,
            device_rocking_urad=0.0,
        ),
    ),
    "particle bleaching half way": (
        "paper",
        dict(
            n_positions=40,
            seed=36,
            bleach_particles=(0,),
            bleach_start_frame=38,
            bleach_time_constant_frames=1.0,
            **STILL,
        ),
    ),
    "paper optics, equal particles": ("paper", dict(n_positions=60, seed=37, **STILL)),
}


def _point_sd(sigma_nm: np.ndarray, xy_nm: np.ndarray) -> float:
    """SD per axis (nm) of the plain centroid from a weighted rigid fit of particles of
    precisions ``sigma_nm`` at ``xy_nm`` (the inverse-variance optimum for that point)."""
    w = 1 / sigma_nm**2
    weighted = (w @ xy_nm) / w.sum()
    r2 = np.sum((xy_nm - weighted) ** 2, axis=1)
    lever2 = np.sum((xy_nm.mean(axis=0) - weighted) ** 2)
    return float(np.sqrt(1 / w.sum() + lever2 / 2 / np.sum(w * r2)))


def make(folder: Path) -> None:
    from napari_mems_kin import localization_precision, simulate

    folder.mkdir(parents=True, exist_ok=True)
    table = {}
    for index, (name, (preset, overrides)) in enumerate(CASES.items()):
        stack, truth = simulate(preset, **overrides)
        np.save(folder / f"case{index}.npy", stack)
        truth.steps.to_csv(folder / f"case{index}.steps.csv", index=False)
        p = truth.parameters
        particles = truth.particles[truth.particles["photons"] > 0.5 * truth.particles["photons"].max() / 1e3]
        first = particles.groupby("particle").agg(
            role=("role", "first"),
            photons=("photons", "median"),
            sigma_nm=("sigma_nm", "median"),
            x_nm=("x_nm", "first"),
            y_nm=("y_nm", "first"),
        )
        first["precision_nm"] = localization_precision(
            first["sigma_nm"].to_numpy(), p.pixel_size_nm, first["photons"].to_numpy(), p.background_photons
        )
        device = first[first["role"] == "device"]
        if overrides.get("bleach_particles"):  # it counts for half the run: the others carry the rest
            device = device.drop(index=list(overrides["bleach_particles"]))
        variance = _point_sd(device["precision_nm"].to_numpy(), device[["x_nm", "y_nm"]].to_numpy()) ** 2
        reference = first[first["role"] == "reference"]
        if len(reference):
            variance += 1 / np.sum(1 / reference["precision_nm"].to_numpy() ** 2)
        table[name] = {"file": f"case{index}", "predicted_nm": float(np.sqrt(2 * variance))}
    (folder / "cases.json").write_text(json.dumps(table, indent=1))


def analyze_all(folder: Path) -> None:
    import napari_mems_kin
    from napari_mems_kin import analyze

    calibration = {}
    if "camera_gain_adu_per_photon" in str(inspect.signature(analyze)) or hasattr(napari_mems_kin, "Parameters"):
        calibration = dict(camera_gain_adu_per_photon=1.0, camera_offset_adu=0.0)
    cases = json.loads((folder / "cases.json").read_text())
    print(f"code: {Path(napari_mems_kin.__file__).parent}")
    print(f"{'case':<38}{'predicted':>10}{'measured':>10}{'ratio':>8}  notes")
    for name, case in cases.items():
        stack = np.load(folder / f"{case['file']}.npy")
        true = pd.read_csv(folder / f"{case['file']}.steps.csv").set_index("interval")
        try:
            result = analyze(stack, pixel_size_nm=PIXEL_NM, **calibration)
        except Exception as error:  # an older code may refuse a case: that is the finding
            print(f"{name:<38}{case['predicted_nm']:>10.3f}{'refused':>10}{'':>8}  {str(error)[:90]}")
            continue
        ours = result.steps.set_index("interval")
        step = true.index[true["kind"] == "step"]
        error = (ours.loc[step, ["dx_nm", "dy_nm"]] - true.loc[step, ["dx_nm", "dy_nm"]]).to_numpy()
        rms = float(np.sqrt(np.nanmean(error**2)))
        summary = result.summary
        notes = f"{summary['n_device_particles']} device, {summary['n_reference_particles']} reference particles"
        print(f"{name:<38}{case['predicted_nm']:>10.3f}{rms:>10.3f}{rms / case['predicted_nm']:>8.2f}  {notes}")


if __name__ == "__main__":
    command, folder = sys.argv[1], Path(sys.argv[2])
    make(folder) if command == "make" else analyze_all(folder)
