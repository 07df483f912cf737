"""The figures of an analysis, drawn with matplotlib's object API (no pyplot state, no GUI)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .analysis import path_length_nm
from .io import atomic_write_bytes

__all__ = ["draw_figures", "save_figures"]


def _figure() -> tuple[Figure, object]:
    figure = Figure(figsize=(6.4, 4.4), dpi=120, layout="constrained")
    FigureCanvasAgg(figure)
    return figure, figure.add_subplot()


def trajectory(result) -> Figure:
    figure, axes = _figure()
    poses = result.poses
    x_um, y_um = poses["x_nm"] / 1000, poses["y_nm"] / 1000
    points = axes.scatter(x_um, y_um, c=poses["frame"], s=6, cmap="viridis")
    axes.plot(x_um, y_um, lw=0.4, color="0.6", zorder=0)
    axes.set(xlabel="x (µm)", ylabel="y (µm)", title="Device trajectory (centroid)")
    axes.invert_yaxis()  # image convention: y downwards
    axes.set_aspect("equal", adjustable="datalim")
    figure.colorbar(points, ax=axes, label="frame")
    return figure


def orientation(result) -> Figure:
    figure, axes = _figure()
    poses, steps, summary = result.poses, result.steps, result.summary
    path_um = path_length_nm(poses, steps) / 1000
    axes.plot(path_um, poses["theta_urad"], ".", ms=3, label="θ per frame")
    slope = summary.get("curvature_rad_per_mm")
    if slope is not None and np.isfinite(slope):
        theta = poses["theta_urad"].to_numpy()
        ok = np.isfinite(theta) & np.isfinite(path_um)
        intercept = np.mean(theta[ok] - slope * 1e3 * path_um[ok])  # rad/mm x um -> urad: x 1e3
        se = summary.get("curvature_se_rad_per_mm", np.nan)
        axes.plot(path_um, intercept + slope * 1e3 * path_um, "r-",
                  label=f"fit: {slope:.3g} ± {se:.2g} rad/mm")
    axes.set(xlabel="path length (µm)", ylabel="orientation θ (µrad)", title="Orientation along the path")
    axes.legend(loc="best")
    return figure


def step_histogram(result) -> Figure:
    figure, axes = _figure()
    steps, summary = result.steps, result.summary
    sizes = steps.loc[steps["kind"] == "step", "distance_nm"].dropna()
    axes.hist(sizes, bins=max(10, min(60, len(sizes) // 8)), color="tab:blue", alpha=0.8)
    mean = summary.get("step_mean_nm")
    if mean is not None and np.isfinite(mean):
        axes.axvline(mean, color="k", ls="--", label=f"mean {mean:.1f} nm, SD {summary.get('step_sd_nm', np.nan):.1f} nm")
        axes.legend(loc="best")
    axes.set(xlabel="step size (nm)", ylabel="steps", title=f"Step sizes ({len(sizes)} steps)")
    return figure


def step_series(result) -> Figure:
    figure, axes = _figure()
    steps, summary = result.steps, result.summary
    step, rest = steps[steps["kind"] == "step"], steps[steps["kind"] == "rest"]
    band = summary.get("displacement_uncertainty_nm", np.nan)
    axes.plot(step["interval"], step["distance_nm"], ".", ms=3, color="tab:blue", label="steps")
    axes.plot(rest["interval"], rest["distance_nm"], ".", ms=3, color="0.5", label="rests (no pulse)")
    if band is not None and np.isfinite(band):
        axes.axhspan(0, band, color="tab:orange", alpha=0.25, label=f"± uncertainty {band:.2f} nm")
    threshold = summary.get("transient_threshold_nm")
    if threshold is not None and np.isfinite(threshold):
        axes.axhline(threshold, color="tab:red", lw=0.8, ls=":", label="transient threshold")
    axes.set(xlabel="frame pair (interval)", ylabel="displacement (nm)", title="Step series")
    axes.legend(loc="best", fontsize="small")
    return figure


def step_scatter(result) -> Figure:
    figure, axes = _figure()
    steps = result.steps
    step = steps[steps["kind"] == "step"]
    rest = steps[steps["kind"] == "rest"]
    axes.plot(rest["dx_nm"], rest["dy_nm"], ".", ms=3, color="0.5", label="rests")
    axes.plot(step["dx_nm"], step["dy_nm"], ".", ms=3, color="tab:blue", label="steps")
    axes.set(xlabel="dx (nm)", ylabel="dy (nm)", title="Single-step displacements")
    axes.set_aspect("equal", adjustable="datalim")
    axes.legend(loc="best")
    return figure


DRAWERS = {"trajectory.png": trajectory, "orientation.png": orientation, "step_histogram.png": step_histogram,
           "step_series.png": step_series, "step_scatter.png": step_scatter}


def draw_figures(result) -> dict[str, Figure]:
    """The five figures of the contract, by file name."""
    return {name: draw(result) for name, draw in DRAWERS.items()}


def save_figures(result, folder: Path) -> None:
    import io

    folder.mkdir(parents=True, exist_ok=True)
    for name, figure in draw_figures(result).items():
        buffer = io.BytesIO()
        figure.savefig(buffer, format="png")
        atomic_write_bytes(folder / name, buffer.getvalue())
