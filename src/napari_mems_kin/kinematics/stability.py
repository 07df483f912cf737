"""Stage stability: drift, jitter and Allan deviation of a still sample's registered pose.

With nothing actuated, the rigid body the registration follows (:func:`registration.device_poses`)
is the sample itself, and its pose is the stage's common motion: what a microscope's QC asks of
fluorescent beads on a still sample is how far the stage drifts (nm/min) and how much it jitters
(nm), and at which averaging time its position is best known (the minimum of the Allan
deviation).

The positions are treated as Allan's "frequency" data: ``sigma^2(tau) = 1/2 <(xbar_{k+1} -
xbar_k)^2>`` over adjacent ``tau``-frame averages, overlapping (every start frame). For a stage
of white jitter (variance ``w^2`` per axis, the stage's measurement noise included), a random
walk (increments of variance ``q`` per frame) and a linear drift ``d`` per frame (see
:func:`allan_variance_model` for the derivation)::

    sigma^2(tau) = w^2 / tau + q (2 tau^2 + 1) / (6 tau) + d^2 tau^2 / 2

so white jitter falls as ``tau^-1/2``, a random walk rises as ``tau^+1/2`` and drift as ``tau``.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .hac import long_run_variance
from .smoothing import smoothing_spline_fit

__all__ = [
    "MIN_EDF",
    "STAGE_COLUMNS",
    "allan_deviation",
    "allan_variance_model",
    "allan_white_noise",
    "displacement_se_nm",
    "drift_rate",
    "finite_poses",
    "jitter",
    "stability_summary",
    "stage_table",
]

#: The columns of the stage table (``stage.csv``).
STAGE_COLUMNS = ["frame", "x_nm", "y_nm", "theta_urad", "n_particles", "x_se_nm", "y_se_nm", "theta_se_urad"]

#: The Allan deviation stops at the first octave tau whose equivalent degrees of freedom fall below this.
MIN_EDF = 3.0

#: Fewer poses than this give NaNs (and no Allan deviation).
MIN_POSES = 4

_NAN = float("nan")


def stage_table(poses: pd.DataFrame) -> pd.DataFrame:
    """The stage's common motion from the poses of a still sample.

    Parameters
    ----------
    poses : DataFrame
        As :func:`registration.device_poses` returns it: ``frame, x_nm, y_nm, theta_urad,
        n_particles, x_se_nm, y_se_nm, theta_se_urad`` (other columns ignored), one row per
        frame, NaN where there is no pose.

    Returns
    -------
    DataFrame
        :data:`STAGE_COLUMNS`, one row per row of ``poses`` sorted by frame: ``x_nm, y_nm`` (nm)
        relative to the first frame with a pose (there 0, 0), ``theta_urad`` (µrad) as the
        poses give it (already relative to the registration's model), and the poses' standard
        uncertainties ``x_se_nm, y_se_nm, theta_se_urad`` as they are, each frame's own (nm,
        µrad): the uncertainty of a frame's displacement from the first frame adds the first
        frame's SE in quadrature, ``sqrt(x_se_nm[t]^2 + x_se_nm[first]^2)`` (the poses' errors
        being independent from frame to frame to first order).
    """
    stage = poses.sort_values("frame").reset_index(drop=True)
    stage = pd.DataFrame(
        {
            name: (stage[name].to_numpy() if name in ("frame", "n_particles") else stage[name].to_numpy(np.float64))
            if name in stage.columns
            else np.full(len(stage), np.nan)
            for name in STAGE_COLUMNS
        }
    )
    found = np.flatnonzero(np.isfinite(stage["x_nm"].to_numpy()) & np.isfinite(stage["y_nm"].to_numpy()))
    if len(found):
        stage["x_nm"] -= stage.at[found[0], "x_nm"]
        stage["y_nm"] -= stage.at[found[0], "y_nm"]
    return stage


def finite_poses(stage: pd.DataFrame) -> pd.DataFrame:
    """The rows of ``stage`` with a pose (finite ``x_nm`` and ``y_nm``), sorted by frame."""
    ok = np.isfinite(stage["x_nm"].to_numpy(np.float64)) & np.isfinite(stage["y_nm"].to_numpy(np.float64))
    return stage[ok].sort_values("frame")


def displacement_se_nm(stage: pd.DataFrame, axis: str) -> np.ndarray:
    """(n,) nm: the standard uncertainty of each row's displacement from the first pose along
    ``axis`` (``"x"`` or ``"y"``): the row's SE and the first pose's in quadrature, 0 at the first
    pose (the origin); NaN where the row has no SE."""
    se = stage[f"{axis}_se_nm"].to_numpy(np.float64)
    posed = np.flatnonzero(
        np.isfinite(stage["x_nm"].to_numpy(np.float64)) & np.isfinite(stage["y_nm"].to_numpy(np.float64))
    )
    if not len(posed):
        return np.full(len(se), np.nan)
    band = np.sqrt(se**2 + se[posed[0]] ** 2)
    band[posed[0]] = 0.0
    return band


#: Lags of the structure function fitted for the drift's standard error, at most.
MAX_LAG = 16


def _walk_and_white(t: np.ndarray, e: np.ndarray) -> tuple[float, float]:
    """Random-walk increment variance ``q`` (nm^2/frame) and white variance ``w^2`` (nm^2) of
    residuals ``e`` at frames ``t``, from their structure function ``D(k) = <(e_{t+k} - e_t)^2>
    = 2 w^2 + k q`` fitted by non-negative least squares over lags 1 .. :data:`MAX_LAG` (at most a
    quarter of the span; the fitted line's share of a walk is small at lags this short)."""
    from scipy.optimize import nnls

    span = np.full(int(t[-1] - t[0]) + 1, np.nan)
    span[(t - t[0]).astype(np.int64)] = e
    lags, d = [], []
    for k in range(1, max(1, min(MAX_LAG, len(span) // 4)) + 1):
        squares = (span[k:] - span[:-k]) ** 2
        if np.isfinite(squares).any():
            lags.append(k)
            d.append(float(np.nanmean(squares)))
    if len(lags) < 2:
        return 0.0, float(np.mean(e**2))
    (twice_white, q), _ = nnls(np.column_stack([np.ones(len(lags)), lags]).astype(np.float64), np.asarray(d))
    return float(q), float(twice_white / 2)


def _slope(t: np.ndarray, x: np.ndarray) -> tuple[float, float, float, float, float]:
    """Least-squares slope of ``x`` on ``t`` (nm/frame); its standard error for a stage of white
    noise plus a random walk; the HAC standard error, for comparison; the walk's ``sqrt(q)``
    and the white SD (nm).

    The slope is ``sum_i c_i x_i`` with ``c = (t - mean t) / sum (t - mean t)^2``; white noise of
    variance ``w^2`` gives it the variance ``w^2 sum c_i^2``, and the walk's increment between
    poses ``i - 1`` and ``i`` (variance ``q (t_i - t_{i-1})``) enters every later pose, so with
    the weight ``sum_{j >= i} c_j``.
    """
    tc = t - t.mean()
    c = tc / float(tc @ tc)
    slope = float(c @ x)
    e = x - x.mean() - slope * tc
    q, white = _walk_and_white(t, e)
    tail = np.cumsum(c[::-1])[::-1]
    variance = white * float(c @ c) + q * float(np.diff(t) @ tail[1:] ** 2)
    h = tc * e  # HAC (Newey-West) of the slope's error sum(tc e) / sum(tc^2), for comparison
    omega, _, _ = long_run_variance(h)
    omega = max(omega, float(h @ h) / (len(h) - 2))
    hac_se = math.sqrt(len(h) * omega) / float(tc @ tc)
    return slope, math.sqrt(variance), hac_se, math.sqrt(q), math.sqrt(white)


def drift_rate(stage: pd.DataFrame, frame_interval_s: float | None = None) -> dict:
    """The stage's linear drift, with a standard error honest for a wandering stage.

    The drift is the least-squares slope of x and of y on the frame number. A drifting stage's
    residuals about the line are autocorrelated, so the independent-residuals SE is far too
    small; but HAC (Newey-West, even AR(1)-prewhitened as :func:`hac.long_run_variance`) is no
    cure either: the residuals of a random walk about a line are not stationary (a spurious
    regression), and on a simulated stage of 1 nm jitter and a 0.3 nm/frame walk over 240
    frames the HAC SE covered the true drift in 10 % of 200 seeds, ten times too small. The SE
    here is the slope's exact variance for the stage model of this module, white noise (jitter
    and measurement, ``w^2``) plus a random walk (``q`` per frame), ``w^2 sum c_i^2 + q sum_i
    (t_i - t_{i-1}) (sum_{j>=i} c_j)^2`` for the slope's weights ``c``, with ``w^2`` and ``q``
    fitted to the residuals' structure function (:func:`_walk_and_white`); it covered the true
    drift at the nominal 68 % in the same test. With no walk it errs on the safe side (a
    fitted ``q`` is never negative). Frames without a pose are left out (the walk's variance
    over a gap grows with its length). The HAC SE is reported beside it for comparison.

    Parameters
    ----------
    stage : DataFrame
        :func:`stage_table`'s.
    frame_interval_s : float, optional
        Seconds between frames; the rates are also given per minute if set.

    Returns
    -------
    dict
        ``x_nm_per_frame, y_nm_per_frame, nm_per_frame`` (the magnitude) and their
        ``*_se_nm_per_frame`` (the magnitude's by the delta method), the same per minute
        (``*_nm_per_min``, None without ``frame_interval_s``), ``net_x_nm, net_y_nm, net_nm``
        (the displacement from the first to the last pose), ``n`` (poses used),
        ``{x,y}_hac_se_nm_per_frame`` (for comparison), ``{x,y}_random_walk_nm`` (``sqrt(q)``,
        nm per frame^1/2) and ``{x,y}_white_nm`` (``w``) of the fitted model. NaN with fewer
        than :data:`MIN_POSES` poses.
    """
    rows = finite_poses(stage)
    out = {"n": len(rows)}
    if len(rows) < MIN_POSES:
        slopes = {"x": (_NAN,) * 5, "y": (_NAN,) * 5}
    else:
        t = rows["frame"].to_numpy(np.float64)
        slopes = {axis: _slope(t, rows[f"{axis}_nm"].to_numpy(np.float64)) for axis in ("x", "y")}
    (vx, sx, hx, qx, wx), (vy, sy, hy, qy, wy) = slopes["x"], slopes["y"]
    speed = math.hypot(vx, vy)
    # delta method; at zero speed the magnitude's SE is taken as the larger axis SE
    speed_se = math.sqrt((vx * sx) ** 2 + (vy * sy) ** 2) / speed if speed > 0 else max(sx, sy)
    out.update(
        {
            "x_nm_per_frame": vx,
            "y_nm_per_frame": vy,
            "nm_per_frame": speed,
            "x_se_nm_per_frame": sx,
            "y_se_nm_per_frame": sy,
            "se_nm_per_frame": speed_se,
            "x_hac_se_nm_per_frame": hx,
            "y_hac_se_nm_per_frame": hy,
            "x_random_walk_nm": qx,
            "y_random_walk_nm": qy,
            "x_white_nm": wx,
            "y_white_nm": wy,
        }
    )
    per_min = 60.0 / frame_interval_s if frame_interval_s else None
    for key in (
        "x_nm_per_frame",
        "y_nm_per_frame",
        "nm_per_frame",
        "x_se_nm_per_frame",
        "y_se_nm_per_frame",
        "se_nm_per_frame",
    ):
        out[key.replace("per_frame", "per_min")] = out[key] * per_min if per_min else None
    if len(rows):
        first, last = rows.iloc[0], rows.iloc[-1]
        out.update({"net_x_nm": float(last["x_nm"] - first["x_nm"]), "net_y_nm": float(last["y_nm"] - first["y_nm"])})
        # the two poses' own errors (their propagated SEs) in quadrature, per axis
        se_x = math.hypot(float(first.get("x_se_nm", _NAN)), float(last.get("x_se_nm", _NAN)))
        se_y = math.hypot(float(first.get("y_se_nm", _NAN)), float(last.get("y_se_nm", _NAN)))
    else:
        out.update({"net_x_nm": _NAN, "net_y_nm": _NAN})
        se_x = se_y = _NAN
    out["net_nm"] = math.hypot(out["net_x_nm"], out["net_y_nm"])
    out["net_se_nm"] = (
        math.hypot(out["net_x_nm"] * se_x, out["net_y_nm"] * se_y) / out["net_nm"] if out["net_nm"] > 0 else _NAN
    )
    return out


def jitter(stage: pd.DataFrame) -> dict:
    """The stage's jitter about a smooth drift, beside its measurement precision.

    The smooth drift is a cubic smoothing spline of x (and of y) on the frame number, its
    smoothing chosen by generalized cross-validation (what :func:`scipy.interpolate.make_smoothing_spline`
    gives with ``lam=None``, computed by :func:`~napari_mems_kin.kinematics.smoothing.smoothing_spline_fit`
    in compiled O(n) passes): no window to pick, it follows a drift of any shape (thermal creep, a
    slow random walk) as far as the data support it, and takes frames with gaps as they come.
    The jitter is the RMS of the residuals: what moves from frame to frame faster than the
    spline follows, the measurement noise included (the spline takes up a few of the
    residuals' degrees of freedom, so on a short series it reads slightly low). The GCV search
    costs about 2 µs a pose and axis (0.2 s for 1e5 poses; SciPy's takes 0.8 ms).

    Parameters
    ----------
    stage : DataFrame
        :func:`stage_table`'s.

    Returns
    -------
    dict
        ``x_nm, y_nm`` (RMS per axis), ``nm`` (2-D, ``sqrt(x^2 + y^2)``), their SEs ``x_se_nm,
        y_se_nm, se_nm`` (the delta method on the HAC error of the squared residuals), ``precision_x_nm,
        precision_y_nm`` (the median of the stage's ``x_se_nm, y_se_nm``: its propagated
        measurement noise per frame) and ``precision_nm`` (2-D), all nm; ``n`` poses used. A
        jitter near the precision is a stage as still as can be measured. NaN with fewer than
        :data:`MIN_POSES` poses (5 for the spline).
    """
    rows = finite_poses(stage)
    out = {"n": len(rows)}
    for axis in ("x", "y"):
        value = _NAN
        if len(rows) >= max(MIN_POSES, 5):
            t = rows["frame"].to_numpy(np.float64)
            x = rows[f"{axis}_nm"].to_numpy(np.float64)
            residual = x - smoothing_spline_fit(t, x)[0]
            value = float(np.sqrt(np.mean(residual**2)))
            # the RMS's SE by the delta method, se(mean r^2) / (2 RMS), the squares' HAC error
            squares = residual**2
            omega, _, _ = long_run_variance(squares - squares.mean())
            omega = max(omega, float(np.var(squares, ddof=1)))  # never below the independent terms' (as hac)
            out[f"{axis}_se_nm"] = math.sqrt(omega / len(squares)) / (2 * value) if value > 0 else _NAN
        out[f"{axis}_nm"] = value
        out.setdefault(f"{axis}_se_nm", _NAN)
        se = rows[f"{axis}_se_nm"].to_numpy(np.float64)
        se = se[np.isfinite(se)]
        out[f"precision_{axis}_nm"] = float(np.median(se)) if len(se) else _NAN
    out["nm"] = math.hypot(out["x_nm"], out["y_nm"])
    out["se_nm"] = (
        math.hypot(out["x_nm"] * out["x_se_nm"], out["y_nm"] * out["y_se_nm"]) / out["nm"] if out["nm"] > 0 else _NAN
    )
    out["precision_nm"] = math.hypot(out["precision_x_nm"], out["precision_y_nm"])
    return out


def allan_variance_model(
    tau_frames, white_nm: float, random_walk_nm: float = 0.0, drift_nm_per_frame: float = 0.0
) -> np.ndarray:
    """The expected overlapping Allan variance (nm^2) of positions with white noise, a random
    walk and a linear drift, at averaging times ``tau_frames`` (frames, integers >= 1).

    Parameters
    ----------
    tau_frames : array_like of int
    white_nm : float
        SD ``w`` of the white part per frame (the stage's jitter and its measurement noise in
        quadrature), nm.
    random_walk_nm : float
        SD ``sqrt(q)`` of the random walk's increment per frame, nm.
    drift_nm_per_frame : float
        Linear drift ``d``, nm/frame.

    Notes
    -----
    ``x_t = d t + W_t + e_t``; the difference of the means of two adjacent windows A, B of
    ``tau`` frames is ``d tau`` from the drift; from the white part, a mean of ``tau`` terms
    less another, variance ``2 w^2 / tau``; from the walk ``W_t = sum_{j<=t} u_j``, each
    increment weighs on it by ``i / tau`` if it falls i frames into A (it lifts the last
    ``tau - i`` frames of A and all of B) and ``(tau - i) / tau`` if it falls i frames into B,
    and not at all before A, so the variance is ``q / tau^2 (sum_{i<tau} i^2 + sum_{k<=tau}
    k^2) = q (2 tau^2 + 1) / (3 tau)``. Half the mean square of the difference is then
    ``w^2 / tau + q (2 tau^2 + 1) / (6 tau) + d^2 tau^2 / 2`` (the cross terms have zero
    mean), the same for every start frame, so also for the overlapping estimator. Checked by
    brute-force Monte Carlo in ``tests/kinematics/test_stability.py``.
    """
    tau = np.asarray(tau_frames, np.float64)
    q = random_walk_nm**2
    return white_nm**2 / tau + q * (2 * tau**2 + 1) / (6 * tau) + drift_nm_per_frame**2 * tau**2 / 2


def _runs(ok: np.ndarray) -> np.ndarray:
    """The longest run of True in ``ok``, as indices."""
    best, start = (0, 0), None
    for index, value in enumerate(np.append(ok, False)):
        if value and start is None:
            start = index
        elif not value and start is not None:
            if index - start > best[1] - best[0]:
                best = (start, index)
            start = None
    return np.arange(*best)


def _oavar(values: np.ndarray, m: int) -> tuple[float, int]:
    """Gap-aware overlapping Allan variance of ``values`` (NaN where missing) at ``m`` frames:
    ``1/2`` the mean of ``(mean(x[n+m:n+2m]) - mean(x[n:n+m]))^2`` over every start ``n`` whose
    ``2 m`` frames all hold a value; equal to ``allantools.oadev(..., data_type="freq")`` squared
    when nothing is missing. Returns the variance and the number of terms."""
    ok = np.isfinite(values)
    c = np.concatenate([[0.0], np.cumsum(np.where(ok, values, 0.0))])
    k = np.concatenate([[0], np.cumsum(ok)])
    n = len(values) - 2 * m + 1
    if n < 1:
        return _NAN, 0
    start = np.arange(n)
    full = (k[start + 2 * m] - k[start]) == 2 * m
    first = (c[start + m] - c[start]) / m
    second = (c[start + 2 * m] - c[start + m]) / m
    difference = (second - first)[full]
    return (float(0.5 * np.mean(difference**2)) if len(difference) else _NAN), int(len(difference))


def _noise_alpha(run: np.ndarray, m: int, last: int) -> int:
    """The power-law exponent of the "frequency" noise at averaging ``m`` (0 white, -2 random
    walk), by allantools' lag-1 autocorrelation identification on the longest gap-free run;
    where the run is too short for it (fewer than 30 averages), the last identified; clipped to
    -2 .. 0."""
    import allantools

    if len(run) // m < 30 or not np.ptp(run) > 0:
        return last
    try:
        with np.errstate(all="ignore"):
            alpha, _, _, _ = allantools.autocorr_noise_id(run, m, data_type="freq", dmin=0, dmax=2)
    except (ValueError, NotImplementedError):  # an autocorrelation of a series without scatter: 0 / 0
        return last
    # a stage's positions are no bluer than white (alpha 0) nor redder than a random walk
    # (alpha -2, as far as the Allan variance converges): the identification's noise past that is clipped
    return int(np.clip(alpha, -2, 0))


def allan_deviation(
    stage: pd.DataFrame, frame_interval_s: float | None = None, confidence: float = 0.683
) -> list[dict]:
    """Overlapping Allan deviation of the stage's x and y, with chi-squared confidence intervals.

    The positions are "frequency" data (allantools' ``data_type="freq"``): ``sigma^2(tau) = 1/2
    <(xbar_{k+1} - xbar_k)^2>`` over every pair of adjacent ``tau``-frame averages, at octave
    ``tau`` = 1, 2, 4, ... frames. Missing frames (NaN poses, or frames absent from the table
    between its first and last) are not interpolated: a pair of windows enters only if all its
    ``2 tau`` frames have a pose (with no gap this is ``allantools.oadev`` exactly). The
    confidence interval is allantools' chi-squared one (:func:`allantools.confidence_interval`)
    with Greenhall's equivalent degrees of freedom for the overlapping Allan variance
    (:func:`allantools.edf_greenhall`, for ``N = terms + 2 tau`` phase points, as a gap-free series
    of that many terms has), the noise type at each tau identified from the lag-1
    autocorrelation of the longest gap-free run (:func:`allantools.autocorr_noise_id`; white,
    alpha 0, if the run is shorter than 30 frames; clipped to white .. random walk, alpha 0 ..
    -2). The octaves stop before the first whose EDF falls below :data:`MIN_EDF` on either axis.
    Where a deterministic drift dominates ``sigma^2(tau)`` the intervals are conservative (the
    drift's term has no scatter, the EDF is that of the noise): over 200 simulated stages of
    white noise and 0.05 nm/frame drift they covered the model in 99.5-100 % at tau >= 16
    frames, against 62-77 % at every tau with a random walk beside the drift.

    Parameters
    ----------
    stage : DataFrame
        :func:`stage_table`'s.
    frame_interval_s : float, optional
        Seconds between frames, for ``tau_s``.
    confidence : float
        The intervals' confidence level (0.683: ±1 sigma).

    Returns
    -------
    list of dict
        One per tau: ``tau_frames`` (int), ``tau_s`` (None without ``frame_interval_s``),
        ``x_nm, y_nm`` (the deviations), ``x_low_nm, x_high_nm, y_low_nm, y_high_nm`` (the
        interval), ``n`` (terms averaged), ``x_edf, y_edf`` (equivalent degrees of freedom); all
        nm. Empty with fewer than :data:`MIN_POSES` poses.
    """
    import allantools

    rows = finite_poses(stage)
    if len(rows) < MIN_POSES:
        return []
    frames = rows["frame"].to_numpy(np.int64)
    span = np.arange(frames.min(), frames.max() + 1)
    series = {}
    for axis in ("x", "y"):
        values = np.full(len(span), np.nan)
        values[frames - span[0]] = rows[f"{axis}_nm"].to_numpy(np.float64)
        series[axis] = values
    run = _runs(np.isfinite(series["x"]))
    alphas = {"x": 0, "y": 0}
    out = []
    m = 1
    while 2 * m <= len(span):
        entry = {"tau_frames": m, "tau_s": m * frame_interval_s if frame_interval_s else None}
        for axis in ("x", "y"):
            avar, n = _oavar(series[axis], m)
            if n == 0 or not np.isfinite(avar):
                return out
            alphas[axis] = _noise_alpha(series[axis][run], m, alphas[axis])
            try:
                edf = float(allantools.edf_greenhall(alpha=alphas[axis], d=2, m=m, N=n + 2 * m, overlapping=True))
            except NotImplementedError:  # a case Greenhall's tables leave out: no interval, so stop
                return out
            if not edf >= MIN_EDF:
                return out
            deviation = math.sqrt(avar)
            low, high = allantools.confidence_interval(deviation, edf, ci=confidence)
            entry.update(
                {
                    f"{axis}_nm": deviation,
                    f"{axis}_low_nm": float(low),
                    f"{axis}_high_nm": float(high),
                    f"{axis}_edf": edf,
                }
            )
            entry["n"] = n
        out.append(
            {
                key: entry[key]
                for key in (
                    "tau_frames",
                    "tau_s",
                    "x_nm",
                    "y_nm",
                    "x_low_nm",
                    "x_high_nm",
                    "y_low_nm",
                    "y_high_nm",
                    "n",
                    "x_edf",
                    "y_edf",
                )
            }
        )
        m *= 2
    return out


def allan_white_noise(allan: list[dict], axis: str) -> np.ndarray | None:
    """The white-noise line of an Allan deviation's plot: the slope ``tau^-1/2`` of white jitter
    through the deviation of ``axis`` (``"x"`` or ``"y"``) at tau = 1 frame.

    Parameters
    ----------
    allan : list of dict
        :func:`allan_deviation`'s.
    axis : {"x", "y"}

    Returns
    -------
    ndarray or None
        (n,) nm, ``sigma(1 frame) / sqrt(tau_frames)`` at each entry of ``allan`` (the line starts
        at the first entry, tau = 1 frame); None without such a line: no entry at tau = 1 frame
        first, or a deviation there that is not finite and positive.
    """
    if not allan or allan[0]["tau_frames"] != 1:
        return None
    first = allan[0][f"{axis}_nm"]
    if not (np.isfinite(first) and first > 0):
        return None
    frames = np.array([entry["tau_frames"] for entry in allan], np.float64)
    return np.float64(first) / np.sqrt(frames)


def stability_summary(stage: pd.DataFrame, frame_interval_s: float | None = None) -> dict:
    """The stage's stability in flat, JSON-able keys (for ``summary.json``).

    Parameters
    ----------
    stage : DataFrame
        :func:`stage_table`'s.
    frame_interval_s : float, optional
        Seconds between frames.

    Returns
    -------
    dict
        ``stage_n_frames`` (poses); ``stage_drift_{x,y}_nm_per_frame``,
        ``stage_drift_nm_per_frame`` (magnitude) and their ``stage_drift_{x_,y_,}se_nm_per_frame``;
        the same ``*_nm_per_min`` (None without ``frame_interval_s``); ``stage_net_drift_nm``
        (and ``_x_nm, _y_nm``), first pose to last, and ``stage_net_drift_se_nm`` (the two poses'
        SEs); ``stage_jitter_{x_,y_,}nm`` (RMS about a smoothing spline, 2-D without an axis) and
        their ``stage_jitter_{x_,y_,}se_nm`` (delta method on the squares' HAC error);
        ``stage_precision_{x_,y_,}nm`` (median propagated SE); ``stage_allan_deviation``
        (:func:`allan_deviation`'s list); ``frame_interval_s``.
        With fewer than :data:`MIN_POSES` poses, NaNs and an empty list.
    """
    drift = drift_rate(stage, frame_interval_s)
    shake = jitter(stage)
    summary = {"stage_n_frames": int(drift["n"])}
    for unit in ("per_frame", "per_min"):
        summary.update(
            {
                f"stage_drift_x_nm_{unit}": drift[f"x_nm_{unit}"],
                f"stage_drift_y_nm_{unit}": drift[f"y_nm_{unit}"],
                f"stage_drift_nm_{unit}": drift[f"nm_{unit}"],
                f"stage_drift_x_se_nm_{unit}": drift[f"x_se_nm_{unit}"],
                f"stage_drift_y_se_nm_{unit}": drift[f"y_se_nm_{unit}"],
                f"stage_drift_se_nm_{unit}": drift[f"se_nm_{unit}"],
            }
        )
    summary.update(
        {
            "stage_net_drift_nm": drift["net_nm"],
            "stage_net_drift_x_nm": drift["net_x_nm"],
            "stage_net_drift_y_nm": drift["net_y_nm"],
            "stage_net_drift_se_nm": drift["net_se_nm"],
            "stage_jitter_x_nm": shake["x_nm"],
            "stage_jitter_y_nm": shake["y_nm"],
            "stage_jitter_nm": shake["nm"],
            "stage_jitter_x_se_nm": shake["x_se_nm"],
            "stage_jitter_y_se_nm": shake["y_se_nm"],
            "stage_jitter_se_nm": shake["se_nm"],
            "stage_precision_x_nm": shake["precision_x_nm"],
            "stage_precision_y_nm": shake["precision_y_nm"],
            "stage_precision_nm": shake["precision_nm"],
            "stage_allan_deviation": allan_deviation(stage, frame_interval_s),
            "frame_interval_s": frame_interval_s,
        }
    )
    return summary
