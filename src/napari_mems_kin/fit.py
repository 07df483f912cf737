"""Steps 2 and 3 of the method: the analytic estimate (eq. 4) and the batched fit of eq. (3).

The model of a ROI is ``G = A exp(-((x - x0)^2 + (y - y0)^2) / (2 sigma^2)) + C`` (eq. 3;
``psf="gaussian"``) or the same Gaussian integrated over each pixel (``psf="integrated"``, with
``A`` still the peak height of the continuous Gaussian, so ``photons = 2 pi A sigma^2`` in both).
Parameters are ordered ``(A, sigma, x0, y0, C)`` in ROI-local pixels (pixel centres at integers).

The fit is Levenberg–Marquardt with Marquardt's diagonal scaling, compiled with numba and run
over all ROIs of a batch in parallel. It stops, as MINPACK does, when a step changes every
parameter by at most ``xtol`` relative to its size, or when both the actual and the predicted
relative reduction of the objective are at most ``ftol``. Estimators:

``lsq``
    least squares, the seed's method; standard errors from ``s^2 (J^T J)^-1``,
    ``s^2 = SSR / (n - 5)``.
``wlsq``
    least squares weighted by ``1 / max(z, 1)`` (Poisson variance of the data); standard errors
    from ``chi2_red (J^T W J)^-1``.
``mle``
    Poisson maximum likelihood (data must be in photons); LM on the deviance with the Fisher
    information as curvature; standard errors are the Cramér–Rao bound ``F^-1`` at the optimum.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pandas as pd

from .errors import InputError

__all__ = ["STATUS_NAMES", "fit_rois", "fit_ragged", "initial_estimate"]

STATUS_NAMES = np.array(["converged", "max_iterations", "singular", "diverged"], dtype=object)
_ESTIMATORS = {"lsq": 0, "mle": 1, "wlsq": 2}
_PSFS = {"gaussian": 0, "integrated": 1}
_SQRT2 = math.sqrt(2.0)
_SQRT_PI = math.sqrt(math.pi)


@numba.njit(nogil=True, cache=True, fastmath=False)
def _profiles(n, centre, sigma, psf, e, de_dc, de_ds):
    """1-D factors of the separable model along one axis, and their derivatives."""
    if psf == 0:
        inv2s2 = 1.0 / (2.0 * sigma * sigma)
        for i in range(n):
            d = i - centre
            v = math.exp(-d * d * inv2s2)
            e[i] = v
            de_dc[i] = v * d / (sigma * sigma)
            de_ds[i] = v * d * d / (sigma * sigma * sigma)
    else:
        scale = 1.0 / (_SQRT2 * sigma)
        for i in range(n):
            up = (i - centre + 0.5) * scale
            lo = (i - centre - 0.5) * scale
            gu = math.exp(-up * up)
            gl = math.exp(-lo * lo)
            e[i] = 0.5 * (math.erf(up) - math.erf(lo))
            de_dc[i] = (gl - gu) * scale / _SQRT_PI
            de_ds[i] = (lo * gl - up * gu) / (_SQRT_PI * sigma)


@numba.njit(nogil=True, cache=True)
def _accumulate(z, h, w, p, estimator, psf, ex, dex, dsx, ey, dey, dsy, jtj, jtr, grad):
    """Objective at ``p`` and, into jtj / jtr, its Gauss–Newton curvature and half gradient.

    Returns the objective (SSR, weighted SSR or Poisson deviance), or inf if undefined.
    """
    amplitude, sigma, x0, y0, offset = p[0], p[1], p[2], p[3], p[4]
    _profiles(w, x0, sigma, psf, ex, dex, dsx)
    _profiles(h, y0, sigma, psf, ey, dey, dsy)
    if psf == 0:
        norm = 1.0
        dnorm = 0.0
    else:
        norm = 2.0 * math.pi * sigma * sigma
        dnorm = 4.0 * math.pi * sigma
    for a in range(5):
        jtr[a] = 0.0
        for b in range(5):
            jtj[a, b] = 0.0
    objective = 0.0
    k = norm * amplitude
    for i in range(h):
        for j in range(w):
            e = ex[j] * ey[i]
            mu = k * e + offset
            data = z[i * w + j]
            grad[0] = norm * e
            if psf == 0:
                grad[1] = amplitude * (dsx[j] * ey[i] + ex[j] * dsy[i])
            else:
                grad[1] = dnorm * amplitude * e + k * (dsx[j] * ey[i] + ex[j] * dsy[i])
            grad[2] = k * dex[j] * ey[i]
            grad[3] = k * ex[j] * dey[i]
            grad[4] = 1.0
            if estimator == 1:
                if mu <= 0.0:
                    return np.inf
                weight = 1.0 / mu
                residual = data - mu
                if data > 0.0:
                    objective += 2.0 * (mu - data + data * math.log(data / mu))
                else:
                    objective += 2.0 * mu
                scaled = residual * weight
            else:
                weight = 1.0 if estimator == 0 else 1.0 / max(data, 1.0)
                residual = data - mu
                objective += weight * residual * residual
                scaled = residual * weight
            for a in range(5):
                ga = grad[a]
                jtr[a] += ga * scaled
                wga = weight * ga
                for b in range(a + 1):
                    jtj[a, b] += wga * grad[b]
    for a in range(5):
        for b in range(a):
            jtj[b, a] = jtj[a, b]
    return objective


@numba.njit(nogil=True, cache=True)
def _cholesky_solve(m, rhs, out, factor):
    """Solve the 5x5 SPD system ``m out = rhs``; False if ``m`` is not positive definite."""
    n = 5
    for i in range(n):
        for j in range(i + 1):
            s = m[i, j]
            for k in range(j):
                s -= factor[i, k] * factor[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                factor[i, i] = math.sqrt(s)
            else:
                factor[i, j] = s / factor[j, j]
    for i in range(n):
        s = rhs[i]
        for k in range(i):
            s -= factor[i, k] * out[k]
        out[i] = s / factor[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= factor[k, i] * out[k]
        out[i] = s / factor[i, i]
    return True


@numba.njit(nogil=True, cache=True)
def _invert_spd(m, inverse, factor, column, unit):
    for c in range(5):
        for r in range(5):
            unit[r] = 1.0 if r == c else 0.0
        if not _cholesky_solve(m, unit, column, factor):
            return False
        for r in range(5):
            inverse[r, c] = column[r]
    return True


@numba.njit(nogil=True, cache=True)
def _fit_one(z, h, w, p, xtol, ftol, max_iter, estimator, psf, covariance):
    """Fit one ROI in place. Returns (objective, iterations, status code)."""
    ex = np.empty(w)
    dex = np.empty(w)
    dsx = np.empty(w)
    ey = np.empty(h)
    dey = np.empty(h)
    dsy = np.empty(h)
    jtj = np.empty((5, 5))
    jtr = np.empty(5)
    grad = np.empty(5)
    jtj_new = np.empty((5, 5))
    jtr_new = np.empty(5)
    damped = np.empty((5, 5))
    factor = np.zeros((5, 5))
    delta = np.empty(5)
    trial = np.empty(5)
    column = np.empty(5)
    unit = np.empty(5)
    size = max(h, w)

    objective = _accumulate(z, h, w, p, estimator, psf, ex, dex, dsx, ey, dey, dsy, jtj, jtr, grad)
    if not math.isfinite(objective):
        return objective, 0, 3
    lam = 1e-3
    status = 1
    iterations = 0
    while iterations < max_iter:
        iterations += 1
        accepted = False
        while not accepted:
            for a in range(5):
                for b in range(5):
                    damped[a, b] = jtj[a, b]
                damped[a, a] = jtj[a, a] * (1.0 + lam) + 1e-300
            if not _cholesky_solve(damped, jtr, delta, factor):
                lam *= 10.0
                if lam > 1e16:
                    status = 2
                    break
                continue
            for a in range(5):
                trial[a] = p[a] + delta[a]
            if not trial[1] > 0.0:
                trial[1] = 0.5 * p[1]
                for a in range(5):
                    delta[a] = trial[a] - p[a]
            new_objective = _accumulate(z, h, w, trial, estimator, psf, ex, dex, dsx, ey, dey, dsy,
                                        jtj_new, jtr_new, grad)
            if math.isfinite(new_objective) and new_objective <= objective:
                accepted = True
            else:
                lam *= 10.0
                if lam > 1e16:
                    # No step lowers the objective: it is at its minimum to working precision.
                    status = 0
                    break
        if not accepted:
            break
        # predicted reduction of the quadratic model, relative
        predicted = 0.0
        for a in range(5):
            quad = 0.0
            for b in range(5):
                quad += jtj[a, b] * delta[b]
            predicted += delta[a] * (2.0 * jtr[a] - quad)
        actual = objective - new_objective
        small_step = True
        for a in range(5):
            if abs(delta[a]) > xtol * (abs(p[a]) + xtol):
                small_step = False
        for a in range(5):
            p[a] = trial[a]
            jtr[a] = jtr_new[a]
            for b in range(5):
                jtj[a, b] = jtj_new[a, b]
        previous = objective
        objective = new_objective
        lam = max(lam * 0.1, 1e-12)
        if not (p[1] > 0.0 and p[1] < 10.0 * size and abs(p[2] - 0.5 * (w - 1)) < 2.0 * size
                and abs(p[3] - 0.5 * (h - 1)) < 2.0 * size):
            status = 3
            break
        scale = previous if previous > 0.0 else 1.0
        if small_step or (actual <= ftol * scale and abs(predicted) <= ftol * scale):
            status = 0
            break
    if status == 3 or status == 2:
        for a in range(5):
            for b in range(5):
                covariance[a, b] = np.nan
        return objective, iterations, status
    if not _invert_spd(jtj, covariance, factor, column, unit):
        for a in range(5):
            for b in range(5):
                covariance[a, b] = np.nan
        return objective, iterations, 2
    if estimator != 1:
        dof = h * w - 5
        s2 = objective / dof if dof > 0 else np.nan
        for a in range(5):
            for b in range(5):
                covariance[a, b] *= s2
    return objective, iterations, status


@numba.njit(parallel=True, nogil=True, cache=True)
def _fit_batch(data, offsets, heights, widths, params, xtol, ftol, max_iter, estimator, psf,
               objective_out, iterations_out, status_out, covariance_out):
    n = heights.shape[0]
    for k in numba.prange(n):
        z = data[offsets[k] : offsets[k + 1]]
        objective, iterations, status = _fit_one(
            z, heights[k], widths[k], params[k], xtol, ftol, max_iter, estimator, psf, covariance_out[k]
        )
        objective_out[k] = objective
        iterations_out[k] = iterations
        status_out[k] = status


def _codes(estimator: str, psf: str) -> tuple[int, int]:
    if estimator not in _ESTIMATORS:
        raise InputError(f"estimator {estimator!r}: choose one of {', '.join(_ESTIMATORS)}")
    if psf not in _PSFS:
        raise InputError(f"psf {psf!r}: choose one of {', '.join(_PSFS)}")
    return _ESTIMATORS[estimator], _PSFS[psf]


def fit_ragged(
    data: np.ndarray,
    offsets: np.ndarray,
    heights: np.ndarray,
    widths: np.ndarray,
    initial: np.ndarray,
    estimator: str = "lsq",
    psf: str = "gaussian",
    xtol: float = 1e-6,
    ftol: float = 1e-6,
    max_iterations: int = 100,
) -> dict[str, np.ndarray]:
    """Fit ROIs of any sizes stored one after another in a flat buffer.

    Parameters
    ----------
    data : ndarray, (sum of h*w,) float64
        The ROIs' pixels, each ROI row-major, concatenated.
    offsets : ndarray, (n + 1,) int64
        ROI ``k`` is ``data[offsets[k]:offsets[k + 1]]``, of shape ``(heights[k], widths[k])``.
    heights, widths : ndarray, (n,) int64
    initial : ndarray, (n, 5) float64
        Starting ``(A, sigma, x0, y0, C)``, ROI-local pixels.

    Returns
    -------
    dict of arrays
        ``params`` (n, 5), ``covariance`` (n, 5, 5), ``objective`` (n,), ``iterations`` (n,),
        ``status`` (n,) codes into :data:`STATUS_NAMES`.
    """
    estimator_code, psf_code = _codes(estimator, psf)
    n = len(heights)
    params = np.array(initial, dtype=np.float64, copy=True).reshape(n, 5)
    objective = np.empty(n)
    iterations = np.zeros(n, np.int64)
    status = np.zeros(n, np.int64)
    covariance = np.empty((n, 5, 5))
    if n:
        _fit_batch(np.ascontiguousarray(data, np.float64), np.asarray(offsets, np.int64),
                   np.asarray(heights, np.int64), np.asarray(widths, np.int64), params,
                   float(xtol), float(ftol), int(max_iterations), estimator_code, psf_code,
                   objective, iterations, status, covariance)
    return {"params": params, "covariance": covariance, "objective": objective,
            "iterations": iterations, "status": status}


def initial_estimate(roi: np.ndarray, background: float, threshold: float) -> np.ndarray:
    """Eq. (4): the analytic estimate ``(A1, sigma1, x1, y1, C1)`` of one ROI.

    ``A1`` is the ROI's maximum minus the frame background ``b``, ``(x1, y1)`` a maximum pixel
    (ROI-local), ``C1 = b``, and ``sigma1 = (w + h + 2) / (4 sqrt(4 ln((A1 + C1) / (t - C1))))``
    with ``w x h`` the ROI box and ``t`` the frame's threshold.
    """
    h, w = roi.shape
    flat = int(np.nanargmax(roi))
    peak = float(roi.flat[flat])
    a1 = peak - background
    ratio = (a1 + background) / (threshold - background) if threshold > background else np.nan
    if ratio > 1.0:
        sigma1 = (w + h + 2) / (4.0 * math.sqrt(4.0 * math.log(ratio)))
    else:  # degenerate ROI (e.g. absolute threshold at the background): a box-size guess
        sigma1 = (w + h + 2) / 8.0
    return np.array([a1, sigma1, float(flat % w), float(flat // w), background])


def _default_initial(rois: np.ndarray, k: float = 4.0) -> np.ndarray:
    """Eq. (4) seeds for ROIs given without a frame: ``b`` from each ROI's border pixels."""
    n, h, w = rois.shape
    out = np.empty((n, 5))
    for index, roi in enumerate(rois):
        border = np.concatenate([roi[0], roi[-1], roi[1:-1, 0], roi[1:-1, -1]])
        b = float(np.median(border))
        t = b + (float(roi.max()) - b) / k
        out[index] = initial_estimate(roi, b, t)
    return out


def fit_rois(
    rois: np.ndarray,
    initial: np.ndarray | None = None,
    estimator: str = "lsq",
    psf: str = "gaussian",
    xtol: float = 1e-6,
    ftol: float = 1e-6,
    max_iterations: int = 100,
) -> pd.DataFrame:
    """Batched fits of equal-sized ROIs.

    Parameters
    ----------
    rois : ndarray, (n, h, w)
        Pixel values (converted to float64); in photons for ``estimator="mle"``.
    initial : ndarray, (n, 5), optional
        Starting ``(A, sigma, x0, y0, C)`` in ROI-local pixels; by default eq. (4) with the
        background from each ROI's border and ``t`` a quarter of the way to its peak.
    estimator : {"lsq", "wlsq", "mle"}
    psf : {"gaussian", "integrated"}
    xtol, ftol : float
        Termination tolerances on single-iteration relative changes of the parameters and of the
        objective (the paper's 1e-6).
    max_iterations : int

    Returns
    -------
    DataFrame, one row per ROI
        ``x_px, y_px`` (ROI-local), ``amplitude, sigma_px, offset, ssr, iterations, status``,
        the standard errors ``x_se_px, y_se_px, amplitude_se, sigma_se_px, offset_se``, and
        ``objective`` (equal to ``ssr`` for ``lsq``; weighted SSR or deviance otherwise).
    """
    stack = np.asarray(rois, dtype=np.float64)
    if stack.ndim == 2:
        stack = stack[None]
    if stack.ndim != 3:
        raise InputError(f"rois has shape {stack.shape}; give an array of shape (n, h, w)")
    n, h, w = stack.shape
    if h * w <= 5:
        raise InputError(f"ROIs of {h} x {w} pixels cannot constrain 5 parameters; use larger ROIs")
    if initial is None:
        initial = _default_initial(stack) if n else np.zeros((0, 5))
    initial = np.asarray(initial, dtype=np.float64)
    if initial.shape != (n, 5):
        raise InputError(f"initial has shape {initial.shape}; give (n, 5) = ({n}, 5) values (A, sigma, x0, y0, C)")
    result = fit_ragged(
        stack.reshape(-1), np.arange(n + 1, dtype=np.int64) * h * w, np.full(n, h, np.int64),
        np.full(n, w, np.int64), initial, estimator, psf, xtol, ftol, max_iterations,
    )
    return _result_table(stack, result, psf)


def _model(params: np.ndarray, h: int, w: int, psf: str = "gaussian") -> np.ndarray:
    """The fitted model of each ROI, (n, h, w)."""
    a, s, x0, y0, c = (params[:, i, None] for i in range(5))
    xs, ys = np.arange(w, dtype=float), np.arange(h, dtype=float)
    if psf == "gaussian":
        ex = np.exp(-((xs - x0) ** 2) / (2 * s**2))
        ey = np.exp(-((ys - y0) ** 2) / (2 * s**2))
        norm = 1.0
    else:
        from scipy.special import erf

        r2s = np.sqrt(2.0) * s
        ex = 0.5 * (erf((xs - x0 + 0.5) / r2s) - erf((xs - x0 - 0.5) / r2s))
        ey = 0.5 * (erf((ys - y0 + 0.5) / r2s) - erf((ys - y0 - 0.5) / r2s))
        norm = 2 * np.pi * s[:, :, None] ** 2
    return (norm * a[:, :, None]) * ey[:, :, None] * ex[:, None, :] + c[:, :, None]


def _result_table(stack: np.ndarray, result: dict[str, np.ndarray], psf: str) -> pd.DataFrame:
    params, covariance = result["params"], result["covariance"]
    n, h, w = stack.shape
    se = np.sqrt(np.clip(np.diagonal(covariance, axis1=1, axis2=2), 0, None))
    residual = stack - _model(params, h, w, psf) if n else np.zeros((0, h, w))
    ssr = (residual**2).sum(axis=(1, 2))
    return pd.DataFrame(
        {
            "x_px": params[:, 2],
            "y_px": params[:, 3],
            "amplitude": params[:, 0],
            "sigma_px": params[:, 1],
            "offset": params[:, 4],
            "ssr": ssr,
            "iterations": result["iterations"],
            "status": STATUS_NAMES[result["status"]],
            "x_se_px": se[:, 2],
            "y_se_px": se[:, 3],
            "amplitude_se": se[:, 0],
            "sigma_se_px": se[:, 1],
            "offset_se": se[:, 4],
            "objective": result["objective"],
        }
    )
