"""Accuracy, not only precision (issue 27): the grid calibration's coverage, steps through distorted
optics with a nominal and with a calibrated pixel, and the focus-drift message's false calls.

Run: ``.venv/bin/python benchmarks/mc_calibration.py [--grids 200] [--devices 5] [--focus-runs 200]``

1. **Grids.** ``--grids`` simulated grids (:func:`~napari_mems_kin.simulation.grid.simulate_grid`,
   20 frames, the paper's photon count) over pitches, rotations, radial distortions (a third about
   a centre up to 30 px off the middle) and some anisotropic pixels, localized and fitted
   (:func:`~napari_mems_kin.calibration.lattice.fit_grid`).
   Printed: the share whose pixel size lies within its standard uncertainty (68 % expected) and
   within its expanded one (k = 2, 95 %), the uncertainty as a share of the pixel, and the field
   error after undistortion against the grid's localization precision: the RMS over the grid's
   points of (calibrated position - true position), its mean removed, over the points' median SE.
2. **Steps.** Per distortion ``k1``, a grid and ``--devices`` device stacks imaged through the same
   optics (true pixel 46.82 nm, 640 x 640 px, 200 positions), analysed with the nominal 47.00 nm and
   with the calibration: mean of (measured - true) step along the path (the true motion of the
   constellation's centroid, the point the registration follows) with its SE, and the path length's
   error, side by side.
3. **Choices.** The distortion and anisotropy tests on ``--choices`` undistorted grids and on half as
   many with a small k1 or a small anisotropy: their false calls and their power.
4. **Focus.** ``--focus-runs`` stacks without focus drift and 20 whose PSF widens by a fifth: how
   often the "focus drifts" message appears.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from napari_mems_kin import analyze, localize
from napari_mems_kin.calibration.correction import calibrated_positions_nm, read_calibration
from napari_mems_kin.calibration.lattice import MODELS, calibration_record, fit_grid
from napari_mems_kin.simulation.grid import simulate_grid
from napari_mems_kin.simulation.simulator import simulate

CAMERA = dict(camera_offset_adu=100.0, camera_gain_adu_per_photon=2.0)
TRUE_PIXEL_NM, NOMINAL_PIXEL_NM = 46.82, 47.00
PAPER_PHOTONS = 257000.0


def _field_error(fit, truth, shape: tuple[int, int], folder: Path) -> tuple[float, float]:
    """(RMS field error, median point SE), nm: the calibration's positions of the truth's (noise-free)
    images of the grid's points against their true positions (the ideal image scaled by the true
    pixel), the mean offset removed: the correction's own error over the field, per axis."""
    path = folder / "grid.json"
    path.write_text(json.dumps(calibration_record(fit, "grid", "", shape)))
    calibration = read_calibration(path)
    points = fit.points
    x_nm, y_nm = calibrated_positions_nm(calibration, truth.points["x_px"], truth.points["y_px"])  # noise-free images
    a_x, a_y = truth.pixel_size_nm
    ideal_px = truth.points[["ideal_x_px", "ideal_y_px"]].to_numpy()
    error = np.column_stack([x_nm - a_x * ideal_px[:, 0], y_nm - a_y * ideal_px[:, 1]])
    error -= error.mean(axis=0)
    se_nm = np.hypot(points["x_se_px"] * a_x, points["y_se_px"] * a_y) / math.sqrt(2)
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1)) / 2)), float(np.nanmedian(se_nm))


def grids(n: int) -> None:
    rng = np.random.default_rng(27)
    z, relative, ratio, models = [], [], [], []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for run in range(n):
            anisotropic = run % 4 == 3
            a = TRUE_PIXEL_NM * rng.uniform(0.98, 1.02)
            grid = dict(
                pitch_nm=float(rng.choice([1500.0, 2000.0, 3000.0])),
                rotation_rad=float(rng.uniform(-0.3, 0.3)),
                k1=float(rng.choice([0.0, rng.uniform(-2e-3, 2e-3)])),
                k2=float(rng.choice([0.0, 0.0, rng.uniform(-1e-3, 1e-3)])),
                pixel_size_nm=(a, a * 1.0008) if anisotropic else a,
                photons=PAPER_PHOTONS,
                lattice=str(rng.choice(["square", "hexagonal"])),
                seed=run,
            )
            if run % 3 == 2:  # the optics' axis off the sensor's middle
                grid["centre_px"] = tuple(199.5 + rng.uniform(-30, 30, 2))
            stack, truth = simulate_grid(**grid)
            fit = fit_grid(localize(stack, **CAMERA), truth.pitch_nm, stack.shape[1:])
            a_true = math.sqrt(truth.pixel_size_nm[0] * truth.pixel_size_nm[1])
            z.append((fit.pixel_size_nm - a_true) / fit.pixel_size_uncertainty_nm)
            relative.append(fit.pixel_size_uncertainty_nm / fit.pixel_size_nm)
            error, precision = _field_error(fit, truth, stack.shape[1:], Path(tmp))
            ratio.append(error / precision)
            models.append(fit.model)
    z = np.abs(np.array(z))
    print(f"## Grids: {n} runs ({time.perf_counter() - started:.0f} s)")
    print(f"- pixel size within u: {np.mean(z <= 1):.1%} (68 % expected); within 2u: {np.mean(z <= 2):.1%} (95 %)")
    print(
        f"- u / pixel: median {np.median(relative):.2e}, largest {np.max(relative):.2e} (target <= 5e-4); "
        f"models: " + ", ".join(f"{m} {models.count(m)}" for m in MODELS)
    )
    print(
        f"- field error after undistortion / grid precision: median {np.median(ratio):.2f}, "
        f"95th percentile {np.percentile(ratio, 95):.2f}, largest {np.max(ratio):.2f} (target <= 1.5)"
    )


def choices(n: int) -> None:
    """The distortion and anisotropy tests' false calls and power (isotropic 46.82 nm pixels,
    rotations 0 to 0.2 rad, 20 000 photons a point)."""
    rng = np.random.default_rng(270)
    cases = [
        ("undistorted, isotropic", dict(), n),
        ("k1 = 2e-4 (a corner moved 2.6 nm)", dict(k1=2e-4), n // 2),
        ("a_y 1e-4 above a_x", dict(pixel_size_nm=(TRUE_PIXEL_NM, TRUE_PIXEL_NM * 1.0001)), n // 2),
    ]
    print("\n## The tests' choices")
    print("| case | grids | distortion taken | anisotropy called |")
    print("|---|---|---|---|")
    for label, geometry, count in cases:
        taken = called = 0
        for run in range(count):
            stack, truth = simulate_grid(rotation_rad=float(rng.uniform(0, 0.2)), seed=5000 + run, **geometry)
            fit = fit_grid(localize(stack, **CAMERA), truth.pitch_nm, stack.shape[1:])
            taken += fit.model != "none"
            called += fit.anisotropic
        print(f"| {label} | {count} | {taken} ({taken / count:.1%}) | {called} ({called / count:.1%}) |")


def _step_errors(result, truth) -> tuple[np.ndarray, float]:
    steps = result.steps[result.steps["kind"] == "step"]
    centroid = truth.particles[truth.particles["role"] == "device"].groupby("frame")[["x_nm", "y_nm"]].mean()
    direction = steps[["dx_nm", "dy_nm"]].mean().to_numpy().copy()
    direction /= np.hypot(*direction)
    true = (centroid.loc[steps["frame_b"]].to_numpy() - centroid.loc[steps["frame_a"]].to_numpy()) @ direction
    measured = steps[["dx_nm", "dy_nm"]].to_numpy() @ direction
    return measured - true, float(measured.sum() / true.sum() - 1)


def devices(n: int) -> None:
    shape = (640, 640)
    print(f"\n## Steps through distorted optics: true pixel {TRUE_PIXEL_NM} nm, nominal {NOMINAL_PIXEL_NM} nm")
    print("| k1 | analysis | bodies | mean(measured - true) (nm) | SE (nm) | z | path length error (%) |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for k1 in (0.0, 5e-4, 1.5e-3):
            grid, gt = simulate_grid(field_shape_px=shape, pixel_size_nm=TRUE_PIXEL_NM, k1=k1, seed=40)
            fit = fit_grid(localize(grid, pixel_size_nm=NOMINAL_PIXEL_NM, **CAMERA), 2000.0, shape)
            calib = Path(tmp) / f"calib_{k1}.json"
            calib.write_text(json.dumps(calibration_record(fit, "grid", "", shape)))
            rows = {"nominal": [], "calibrated": []}
            for seed in range(n):
                stack, truth = simulate(
                    "paper",
                    n_positions=200,
                    field_shape_px=shape,
                    pixel_size_nm=TRUE_PIXEL_NM,
                    distortion_k1=k1,
                    n_transients=0,
                    jitter_nm=0.2,
                    seed=50 + seed,
                )
                for label, options in (
                    ("nominal", dict(pixel_size_nm=NOMINAL_PIXEL_NM)),
                    ("calibrated", dict(calibration=str(calib))),
                ):
                    result = analyze(stack, **options)
                    errors, path = _step_errors(result, truth)
                    rows[label].append((errors, path, len(result.bodies)))
            for label, runs in rows.items():
                errors = np.concatenate([r[0] for r in runs])
                se = errors.std(ddof=1) / math.sqrt(len(errors))
                paths = np.array([r[1] for r in runs]) * 100
                path_se = paths.std(ddof=1) / math.sqrt(len(paths)) if len(paths) > 1 else math.nan
                bodies = sorted({r[2] for r in runs})
                print(
                    f"| {k1:g} | {label} | {','.join(map(str, bodies))} | {errors.mean():+.4f} | {se:.4f} | "
                    f"{errors.mean() / se:+.1f} | {paths.mean():+.3f} ± {path_se:.3f} |"
                )


def focus(n: int) -> None:
    started = time.perf_counter()
    still = []
    for seed in range(n):
        stack, _ = simulate("small", n_positions=100, seed=1000 + seed)
        summary = analyze(stack, pixel_size_nm=TRUE_PIXEL_NM, camera_offset_adu=0, camera_gain_adu_per_photon=1).summary
        still.append((summary["psf_widens"], summary["psf_sigma_trend_p_value"] < 0.01))
    widening = []
    for seed in range(20):
        stack, _ = simulate("small", n_positions=100, sigma_trend_nm_per_frame=32.0 / 199, seed=2000 + seed)
        summary = analyze(stack, pixel_size_nm=TRUE_PIXEL_NM, camera_offset_adu=0, camera_gain_adu_per_photon=1).summary
        widening.append(summary["psf_widens"])
    messages = sum(m for m, _ in still)
    tests = sum(t for _, t in still)
    print(f"\n## Focus drift ({time.perf_counter() - started:.0f} s)")
    print(
        f"- without drift: the message in {messages} of {n} runs ({messages / n:.1%}; target <= 1 %); the trend "
        f"test alone at 1 %: {tests} of {n} ({tests / n:.1%})"
    )
    print(f"- PSF widening 20 % (160 to 192 nm over 200 frames): the message in {sum(widening)} of 20 runs")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grids", type=int, default=200)
    parser.add_argument("--choices", type=int, default=60, help="undistorted grids (half as many of each other case)")
    parser.add_argument("--devices", type=int, default=5)
    parser.add_argument("--focus-runs", type=int, default=200)
    args = parser.parse_args()
    if args.grids:
        grids(args.grids)
    if args.devices:
        devices(args.devices)
    if args.choices:
        choices(args.choices)
    if args.focus_runs:
        focus(args.focus_runs)


if __name__ == "__main__":
    main()
