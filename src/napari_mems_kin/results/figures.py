"""The figures of an analysis, drawn with matplotlib's object API (no pyplot state, no GUI).

Each ``draw_*(axes, data)`` draws one figure's content on a given ``axes``: the saved figures
(:func:`save_figures`) and the Trajectory widget's plots draw with the same functions. The
numbers a figure and the plots dock both draw (the curvature's line, the step sizes' bins; the
Allan deviation's white-noise line is :func:`~napari_mems_kin.kinematics.stability.allan_white_noise`)
come from one function each here, so that the two never disagree.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..io.transactions import atomic_write_bytes
from ..kinematics.focus import body_localizations, psf_width_series
from ..kinematics.stability import allan_white_noise, displacement_se_nm, drift_rate, finite_poses
from ..kinematics.steps import path_length_nm, step_sizes

__all__ = [
    "DRAWERS",
    "STAGE_DRAWERS",
    "curvature_line",
    "draw_allan_deviation",
    "draw_figures",
    "draw_grid_residuals",
    "drawers_of",
    "draw_orientation",
    "draw_psf_width",
    "draw_stage_drift",
    "draw_stage_path",
    "draw_step_histogram",
    "draw_step_scatter",
    "draw_step_series",
    "draw_trajectory",
    "figure_pngs",
    "grid_residual_arrows",
    "grid_residuals_png",
    "save_figures",
    "step_size_histogram",
]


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


def curvature_line(path_um, theta_urad, curvature_rad_per_mm) -> np.ndarray | None:
    """The curvature's line in the orientation plot: θ (µrad) at each path length.

    Parameters
    ----------
    path_um, theta_urad : array_like, (n,)
        Each pose's path length (µm) and orientation (µrad), NaN where unknown.
    curvature_rad_per_mm : float or None
        The line's slope (the summary's ``curvature_rad_per_mm``).

    Returns
    -------
    ndarray or None
        (n,) µrad, ``intercept + slope * path`` at each ``path_um`` (NaN where the path is), the
        intercept putting the line through the mean of the poses with both a path and a θ; None
        without a finite slope or such a pose.
    """
    slope = curvature_rad_per_mm
    if slope is None or not np.isfinite(slope):
        return None
    path_um, theta = np.asarray(path_um, np.float64), np.asarray(theta_urad, np.float64)
    ok = np.isfinite(theta) & np.isfinite(path_um)
    if not ok.any():
        return None
    intercept = np.mean(theta[ok] - slope * 1e3 * path_um[ok])  # rad/mm x um -> urad: x 1e3
    return intercept + slope * 1e3 * path_um


def step_size_histogram(steps) -> tuple[np.ndarray, int]:
    """The step sizes (nm: the steps' ``step_nm``, the signed displacement along the path, missing
    ones left out) and how many bins their histogram has: an eighth of the steps, 10 to 60."""
    sizes = step_sizes(steps)
    sizes = sizes[np.isfinite(sizes)]
    return sizes, max(10, min(60, len(sizes) // 8))


def draw_orientation(axes, result) -> None:
    """θ (µrad) against path length (µm), with the curvature (sum of the steps' turns over their
    length) and its standard uncertainty."""
    poses, steps, summary = result.poses, result.steps, result.summary
    path_um = path_length_nm(poses, steps) / 1000
    axes.plot(path_um, poses["theta_urad"], ".", ms=3, label="θ per frame")
    slope = summary.get("curvature_rad_per_mm")
    line = curvature_line(path_um, poses["theta_urad"], slope)
    if line is not None:
        se = summary.get("curvature_se_rad_per_mm", np.nan)
        axes.plot(path_um, line, "r-", label=f"κ = Σdθ / Σs: {slope:.3g} ± {se:.2g} rad/mm")
    axes.set(xlabel="path length (µm)", ylabel="orientation θ (µrad)", title="Orientation along the path")
    axes.legend(loc="best")


def draw_step_histogram(axes, result) -> None:
    """The distribution of step sizes (nm), with the mean."""
    sizes, bins = step_size_histogram(result.steps)
    summary = result.summary
    axes.hist(sizes, bins=bins, color="tab:blue", alpha=0.8)
    mean = summary.get("step_mean_nm")
    if mean is not None and np.isfinite(mean):
        u = summary.get("step_mean_combined_uncertainty_nm", np.nan)
        axes.axvline(
            mean,
            color="k",
            ls="--",
            label=f"mean {mean:.1f} ± {u:.1f} nm, SD {summary.get('step_sd_nm', np.nan):.1f} nm",
        )
        axes.legend(loc="best")
    axes.set(xlabel="step size (nm)", ylabel="steps", title=f"Step sizes ({len(sizes)} steps)")


def draw_step_series(axes, result) -> None:
    """Displacement along the path (nm) per frame pair: steps, rests, the one-step uncertainty band
    about 0 and the transient threshold."""
    steps, summary = result.steps, result.summary
    step, rest = steps[steps["kind"] == "step"], steps[steps["kind"] == "rest"]
    band = summary.get("step_distance_uncertainty_nm", np.nan)
    axes.plot(step["interval"], step_sizes(steps), ".", ms=3, color="tab:blue", label="steps")
    axes.plot(rest["interval"], step_sizes(steps, "rest"), ".", ms=3, color="0.5", label="rests (no pulse)")
    if band is not None and np.isfinite(band):
        axes.axhspan(-band, band, color="tab:orange", alpha=0.25, label=f"± one step's uncertainty {band:.2f} nm")
    threshold = summary.get("transient_threshold_nm")
    if threshold is not None and np.isfinite(threshold):
        axes.axhline(threshold, color="tab:red", lw=0.8, ls=":", label="transient threshold")
    axes.set(xlabel="frame pair (interval)", ylabel="step along the path (nm)", title="Step series")
    axes.legend(loc="upper right", fontsize="x-small", framealpha=0.6)
    sizes = np.abs(np.asarray(step_sizes(steps), float))
    sizes = sizes[np.isfinite(sizes)]
    if band is not None and np.isfinite(band) and band > 0 and len(sizes) and sizes.max() > 20 * band and len(rest):
        # the band is a sliver beside steps many times its size: the rests and the band on an axis
        # of their own below, sharing the frame pairs (over no data)
        from mpl_toolkits.axes_grid1 import make_axes_locatable

        below = make_axes_locatable(axes).append_axes("bottom", size="40%", pad=0.45, sharex=axes)
        below.axhspan(-band, band, color="tab:orange", alpha=0.25)
        below.plot(rest["interval"], step_sizes(steps, "rest"), ".", ms=3, color="0.5")
        below.set_ylim(-5 * band, 5 * band)
        below.set(xlabel="frame pair (interval)", ylabel="rests (nm)")
        axes.figure.set_layout_engine("tight")  # the constrained layout leaves no room under an appended axis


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


def draw_psf_width(axes, localizations, summary: dict) -> None:
    """Each frame's median fitted PSF σ (nm) of the device's particles (and the substrate's), with
    the trend line of the summary (:mod:`~napari_mems_kin.kinematics.focus`) and its slope ± SE."""
    series = psf_width_series(body_localizations(localizations, summary.get("body")))  # a body's own
    frame = series["frame"].to_numpy(np.float64)
    axes.plot(frame, series["device_sigma_nm"], ".", ms=2.5, color="tab:blue", label="device (median)")
    if series["reference_sigma_nm"].notna().any():
        axes.plot(frame, series["reference_sigma_nm"], ".", ms=2.5, color="tab:gray", label="substrate (median)")
    slope, se = summary.get("psf_sigma_trend_nm_per_frame"), summary.get("psf_sigma_trend_se_nm_per_frame")
    start = summary.get("psf_sigma_start_nm")
    if len(frame) and slope is not None and start is not None and np.isfinite(slope) and np.isfinite(start):
        line = start + slope * (frame - frame[0])
        widens = " — widens" if summary.get("psf_widens") else ""
        axes.plot(frame, line, "--", lw=1.0, color="tab:red", label=f"trend {slope:.3g} ± {se:.2g} nm/frame{widens}")
    axes.set(xlabel="frame", ylabel="PSF σ (nm)", title="Focus: fitted PSF width")
    axes.legend(loc="best", fontsize="small")


def _psf_width(axes, result) -> None:
    draw_psf_width(axes, result.localizations, result.summary)


#: file name -> drawing function, in the contract's order (then ours)
DRAWERS = {
    "trajectory.png": draw_trajectory,
    "orientation.png": draw_orientation,
    "step_histogram.png": draw_step_histogram,
    "step_series.png": draw_step_series,
    "step_scatter.png": draw_step_scatter,
    "psf_width.png": _psf_width,
}


def _time_axis(stage, frame_interval_s: float | None) -> tuple[np.ndarray, str]:
    frame = stage["frame"].to_numpy(np.float64)
    if frame_interval_s:
        return frame * frame_interval_s / 60.0, "time (min)"
    return frame, "frame"


def draw_stage_drift(axes, stage, frame_interval_s: float | None = None) -> None:
    """x and y drift (nm) against frame (or time in min), each with its ±1 SE band (the frame's
    SE and the first frame's in quadrature) and its least-squares drift line."""
    rows = finite_poses(stage)
    t, label = _time_axis(rows, frame_interval_s)
    rate = drift_rate(stage, frame_interval_s)
    unit = "nm/min" if frame_interval_s else "nm/frame"
    for axis, colour in (("x", "tab:blue"), ("y", "tab:orange")):
        value = rows[f"{axis}_nm"].to_numpy(np.float64)
        band = displacement_se_nm(rows, axis)
        axes.plot(t, value, lw=0.8, color=colour, label=f"{axis}")
        axes.fill_between(t, value - band, value + band, color=colour, alpha=0.25, lw=0)
        slope, slope_se = rate[f"{axis}_nm_per_frame"], rate[f"{axis}_se_nm_per_frame"]
        if np.isfinite(slope):
            frame = rows["frame"].to_numpy(np.float64)
            fit = value.mean() + slope * (frame - frame.mean())
            shown, shown_se = (
                (slope, slope_se)
                if not frame_interval_s
                else (rate[f"{axis}_nm_per_min"], rate[f"{axis}_se_nm_per_min"])
            )
            axes.plot(t, fit, ls="--", lw=0.8, color=colour, label=f"{axis} drift {shown:.3g} ± {shown_se:.2g} {unit}")
    axes.set(xlabel=label, ylabel="drift from first frame (nm)", title="Stage drift (±1 SE bands)")
    axes.legend(loc="best", fontsize="small")


def draw_stage_path(axes, stage) -> object:
    """The stage's 2-D drift path in nm (y downwards, as the image), coloured by frame; returns
    the scatter (for a colour bar)."""
    rows = finite_poses(stage)
    points = axes.scatter(rows["x_nm"], rows["y_nm"], c=rows["frame"], s=6, cmap="viridis")
    axes.plot(rows["x_nm"], rows["y_nm"], lw=0.4, color="0.6", zorder=0)
    axes.set(xlabel="x drift (nm)", ylabel="y drift (nm)", title="Stage drift path")
    axes.invert_yaxis()  # image convention: y downwards
    axes.set_aspect("equal", adjustable="datalim")
    return points


def draw_allan_deviation(axes, allan: list[dict]) -> None:
    """Allan deviation of x and y (nm) against tau on log-log axes, error bars from the
    confidence intervals, and the white-noise slope ``tau^-1/2`` through each axis' tau = 1
    point (:func:`~napari_mems_kin.kinematics.stability.allan_white_noise`)."""
    if not allan:
        axes.set(xlabel="tau (frames)", ylabel="Allan deviation (nm)", title="Stage Allan deviation (no data)")
        return
    seconds = allan[0].get("tau_s") is not None
    tau = np.array([entry["tau_s"] if seconds else entry["tau_frames"] for entry in allan], np.float64)
    for axis, colour in (("x", "tab:blue"), ("y", "tab:orange")):
        value = np.array([entry[f"{axis}_nm"] for entry in allan], np.float64)
        low = np.array([entry[f"{axis}_low_nm"] for entry in allan], np.float64)
        high = np.array([entry[f"{axis}_high_nm"] for entry in allan], np.float64)
        axes.errorbar(
            tau,
            value,
            yerr=[value - low, high - value],
            fmt="o-",
            ms=3,
            lw=0.8,
            capsize=2,
            color=colour,
            label=f"{axis}",
        )
        white = allan_white_noise(allan, axis)
        if white is not None:
            axes.plot(
                tau, white, ls=":", lw=0.8, color=colour, label=f"{axis} white noise, τ$^{{-1/2}}$ from τ = 1 frame"
            )
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.set(xlabel="τ (s)" if seconds else "τ (frames)", ylabel="Allan deviation (nm)", title="Stage Allan deviation")
    axes.legend(loc="best", fontsize="small")


def _stage_drift(axes, result) -> None:
    draw_stage_drift(axes, result.stage, result.parameters.frame_interval_s if result.parameters else None)


def _stage_path(axes, result) -> None:
    draw_stage_path(axes, result.stage)


def _stage_allan(axes, result) -> None:
    draw_allan_deviation(axes, result.summary.get("stage_allan_deviation", []))


#: Stability mode's figures: the stage's drift against time, its path, its Allan deviation.
STAGE_DRAWERS = {
    "stage_drift.png": _stage_drift,
    "stage_path.png": _stage_path,
    "stage_allan.png": _stage_allan,
    "psf_width.png": _psf_width,
}


def grid_residual_arrows(fit) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A grid fit's residual vectors (a :class:`~napari_mems_kin.calibration.lattice.GridFit`), as
    this figure and the GUI's *grid residuals* layer draw them: the points ``(n, 2)`` px, their
    offsets from the lattice without distortion (before) and from the model chosen (after),
    ``(n, 2)`` nm, all ``(x, y)``, and the arrows' scale, px of arrow a nm (the longest before:
    0.8 of a lattice cell)."""
    points = fit.points
    where = points[["x_px", "y_px"]].to_numpy(np.float64)
    scale = np.array([fit.pixel_size_x_nm, fit.pixel_size_y_nm])
    before = points[["dx0_px", "dy0_px"]].to_numpy(np.float64) * scale
    after = points[["dx_px", "dy_px"]].to_numpy(np.float64) * scale
    longest = float(np.nanmax(np.hypot(*before.T))) if len(before) else 0.0
    px_per_nm = 0.8 * (fit.pitch_nm / fit.pixel_size_nm) / longest if longest > 0 else 1.0
    return where, before, after, px_per_nm


def draw_grid_residuals(axes, fit) -> None:
    """A grid calibration's residual vectors over the field (:func:`grid_residual_arrows`): each
    point's offset from the lattice without distortion (before) and from the model chosen
    (after), in nm, drawn at one scale."""
    where, before, after, arrow_px_per_nm = grid_residual_arrows(fit)
    x, y = where.T
    rms0, rms = (float(np.sqrt(np.mean(np.sum(v**2, axis=1)))) for v in (before, after))
    for vectors, colour, label in (
        (before, "tab:orange", f"without distortion (RMS {rms0:.2g} nm)"),
        (after, "tab:blue", f"after the {fit.model} model (RMS {rms:.2g} nm)"),
    ):
        axes.quiver(
            x,
            y,
            vectors[:, 0] * arrow_px_per_nm,
            vectors[:, 1] * arrow_px_per_nm,
            color=colour,
            angles="xy",
            scale_units="xy",
            scale=1.0,
            width=0.003,
            label=label,
        )
    axes.invert_yaxis()  # image convention: y downwards
    axes.set_aspect("equal", adjustable="datalim")
    axes.set(
        xlabel="x (px)",
        ylabel="y (px)",
        title=f"Grid residuals ({1 / arrow_px_per_nm:.2g} nm a pixel of arrow)",
    )
    axes.legend(loc="upper right", fontsize="small")


def grid_residuals_png(fit) -> bytes:
    """:func:`draw_grid_residuals` as PNG bytes (Agg, in memory)."""
    import io

    figure = Figure(figsize=(6.4, 6.0), dpi=120, layout="constrained")
    FigureCanvasAgg(figure)
    draw_grid_residuals(figure.add_subplot(), fit)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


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
    """The five figures of the contract and the PSF width (stability mode: the stage's three and it), by file name."""
    return {name: _figure(name, result) for name in drawers_of(result)}


def figure_pngs(result) -> dict[str, bytes]:
    """The figures of :func:`draw_figures` as PNG bytes, by file name (drawn with Agg, in memory)."""
    import io

    pngs = {}
    for name, figure in draw_figures(result).items():
        buffer = io.BytesIO()
        figure.savefig(buffer, format="png")
        pngs[name] = buffer.getvalue()
    return pngs


def save_figures(result, folder: Path, pngs: dict[str, bytes] | None = None) -> None:
    """Write the figures as PNG into ``folder`` (``pngs``: already drawn by :func:`figure_pngs`)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in (figure_pngs(result) if pngs is None else pngs).items():
        atomic_write_bytes(folder / name, data)
