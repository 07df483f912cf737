"""The figures of an analysis, drawn with matplotlib's object API (no pyplot state, no GUI).

Each ``draw_*(axes, result)`` draws one figure's content on a given ``axes``: the saved figures
(:func:`save_figures`) and the Trajectory widget's plots draw with the same functions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..io.stacks import atomic_write_bytes
from ..kinematics.steps import path_length_nm

__all__ = ["DRAWERS", "STAGE_DRAWERS", "draw_figures", "drawers_of", "draw_orientation", "draw_step_histogram", "draw_step_scatter",
           "draw_step_series", "draw_trajectory", "figure_pngs", "save_figures"]


def draw_trajectory(axes, result) -> object:
    """The centroid's path in µm (y downwards, as the image), coloured by frame; returns the
    scatter (for a colour bar)."""
    poses = result.poses
    x_um, y_um = poses["x_nm"] / 1000, poses["y_nm"] / 1000
    points = axes.scatter(x_um, y_um, c=poses["frame"], s=6, cmap="viridis")
    axes.plot(x_um, y_um, lw=0.4, color="0.6", zorder=0)
    axes.set(xlabel="x (µm)", ylabel="y (µm)", title="Device trajectory (centroid)")
    axes.invert_yaxis()  # image convention: y downwards
    axes.set_aspect("equal", adjustable="datalim")
    return points


def draw_orientation(axes, result) -> None:
    """θ (µrad) against path length (µm), with the curvature (sum of the steps' turns over their
    length) and its standard uncertainty."""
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
                  label=f"κ = Σdθ / Σs: {slope:.3g} ± {se:.2g} rad/mm")
    axes.set(xlabel="path length (µm)", ylabel="orientation θ (µrad)", title="Orientation along the path")
    axes.legend(loc="best")


def draw_step_histogram(axes, result) -> None:
    """The distribution of step sizes (nm), with the mean."""
    steps, summary = result.steps, result.summary
    sizes = steps.loc[steps["kind"] == "step", "distance_nm"].dropna()
    axes.hist(sizes, bins=max(10, min(60, len(sizes) // 8)), color="tab:blue", alpha=0.8)
    mean = summary.get("step_mean_nm")
    if mean is not None and np.isfinite(mean):
        u = summary.get("step_mean_combined_uncertainty_nm", np.nan)
        axes.axvline(mean, color="k", ls="--",
                     label=f"mean {mean:.1f} ± {u:.1f} nm, SD {summary.get('step_sd_nm', np.nan):.1f} nm")
        axes.legend(loc="best")
    axes.set(xlabel="step size (nm)", ylabel="steps", title=f"Step sizes ({len(sizes)} steps)")


def draw_step_series(axes, result) -> None:
    """Displacement (nm) per frame pair: steps, rests, the uncertainty band and the transient threshold."""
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


def draw_step_scatter(axes, result) -> None:
    """Single-step displacements dx, dy (nm), steps and rests."""
    steps = result.steps
    step = steps[steps["kind"] == "step"]
    rest = steps[steps["kind"] == "rest"]
    axes.plot(rest["dx_nm"], rest["dy_nm"], ".", ms=3, color="0.5", label="rests")
    axes.plot(step["dx_nm"], step["dy_nm"], ".", ms=3, color="tab:blue", label="steps")
    axes.set(xlabel="dx (nm)", ylabel="dy (nm)", title="Single-step displacements")
    axes.set_aspect("equal", adjustable="datalim")
    axes.legend(loc="best")


#: file name -> drawing function, in the contract's order
DRAWERS = {"trajectory.png": draw_trajectory, "orientation.png": draw_orientation,
           "step_histogram.png": draw_step_histogram, "step_series.png": draw_step_series,
           "step_scatter.png": draw_step_scatter}


def _stage_drift(axes, result) -> None:
    from ..kinematics.stability import draw_stage_drift

    draw_stage_drift(axes, result.stage, result.parameters.frame_interval_s if result.parameters else None)


def _stage_path(axes, result) -> None:
    from ..kinematics.stability import draw_stage_path

    draw_stage_path(axes, result.stage)


def _stage_allan(axes, result) -> None:
    from ..kinematics.stability import draw_allan_deviation

    draw_allan_deviation(axes, result.summary.get("stage_allan_deviation", []))


#: Stability mode's figures: the stage's drift against time, its path, its Allan deviation.
STAGE_DRAWERS = {"stage_drift.png": _stage_drift, "stage_path.png": _stage_path, "stage_allan.png": _stage_allan}


def drawers_of(result) -> dict:
    """The figures of ``result``: :data:`DRAWERS`, or :data:`STAGE_DRAWERS` in stability mode."""
    return STAGE_DRAWERS if getattr(result, "stage", None) is not None else DRAWERS


def _figure(name: str, result) -> Figure:
    figure = Figure(figsize=(6.4, 4.4), dpi=120, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    drawn = drawers_of(result)[name](axes, result)
    if name == "trajectory.png":
        figure.colorbar(drawn, ax=axes, label="frame")
    return figure


def draw_figures(result) -> dict[str, Figure]:
    """The five figures of the contract (stability mode: the stage's three), by file name."""
    return {name: _figure(name, result) for name in drawers_of(result)}


def figure_pngs(result) -> dict[str, bytes]:
    """The five figures of the contract as PNG bytes, by file name (drawn with Agg, in memory)."""
    import io

    pngs = {}
    for name, figure in draw_figures(result).items():
        buffer = io.BytesIO()
        figure.savefig(buffer, format="png")
        pngs[name] = buffer.getvalue()
    return pngs


def save_figures(result, folder: Path, pngs: dict[str, bytes] | None = None) -> None:
    """Write the five figures as PNG into ``folder`` (``pngs``: already drawn by :func:`figure_pngs`)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in (figure_pngs(result) if pngs is None else pngs).items():
        atomic_write_bytes(folder / name, data)
