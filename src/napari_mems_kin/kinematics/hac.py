"""Standard errors that survive autocorrelation: HAC (Newey-West) estimates for series of steps.

A scratch drive's successive steps are not independent draws: their sizes are autocorrelated,
and its orientation random-walks about the curvature's trend. The standard error of a mean (or
of a ratio of sums, or of a variance) over such a series is set by the long-run variance of the
series, the sum of its autocovariances at every lag, not by its variance alone.

The long-run variance here is an AR(p)-prewhitened HAC estimate (Andrews & Monahan 1992, with
the order chosen per series, as den Haan & Levin's VARHAC does): an autoregression of order p,
chosen by AIC up to ``12 (n / 100)^(1/4)``, whitens the series; the Newey-West (Bartlett) estimate
of the residuals' long-run variance, with Andrews' (1991) plug-in bandwidth but never fewer than
``n^(1/3)`` lags, is recoloured by ``1 / (1 - sum phi)^2``. A fixed AR(1) is not enough for the
series two frames a position give: a persistent step size plus white measurement noise is an
ARMA(1, 1), whose AR(1) fit is attenuated by the noise and whose AR(1) residuals look white at
lag 1 while the later lags stay positive (the plug-in bandwidth then drops to 0), so its 95 %
interval of the mean covered 69 % at a coefficient of 0.9. The sum of the AR coefficients is
corrected for its small-sample bias with Kendall's (1954) AR(1) formula and clipped to 0.97.
Beside it an ARMA(1, 1) is fitted by conditional least squares (its long-run variance
``sigma_u^2 (1 - theta)^2 / (1 - phi)^2``), and AIC chooses between the two: where noise hides a
persistence, a long AR(p) is what AIC will not pay for, and the ARMA(1, 1) is the exact model of
a persistent step plus white noise (the 95 % interval of the mean over 150 series of phi 0.9,
noise of the steps' SD and 100 steps covered 85 % by AR(p) alone, 94 % with the choice).

The effective sample size ``n_eff = n * variance / long-run variance`` is the number of
independent steps that would give the same standard error. The degrees of freedom of the
estimate (for t quantiles and Welch-Satterthwaite) are ``2 / var(ln omega)``, by the delta method
from the AR coefficients' covariance and the kernel estimate's variance: a long-run variance
recoloured by a persistent fit is itself uncertain, and an interval that ignores it undercovers.
When fewer than :data:`MIN_TERMS` terms or :data:`MIN_EFFECTIVE` effective ones remain, an
estimate is marked ``approximate``: over persistent, noisy, AR(2) and bursty series the coverage
of its 95 % interval falls to 67-96 % there (``benchmarks/mc_uncertainty.py grid``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy import optimize

__all__ = [
    "METHOD",
    "MIN_EFFECTIVE",
    "MIN_TERMS",
    "LongRun",
    "SeriesEstimate",
    "long_run",
    "long_run_variance",
    "mean_estimate",
    "ratio_estimate",
    "sd_estimate",
    "slope_estimate",
]

#: How the standard errors are computed, as the summary names it.
METHOD = (
    "long-run variance by AIC's choice of an AR(p)-prewhitened HAC (Newey-West, Bartlett kernel; p by AIC; "
    "Andrews & Monahan 1992, den Haan & Levin 1997; Andrews (1991) bandwidth of at least n^(1/3) lags) and "
    "an ARMA(1,1) fitted by conditional least squares; degrees of freedom 2 / var(ln omega) by the delta method"
)

#: Largest |AR coefficient sum| used for prewhitening.
MAX_AUTOCORRELATION = 0.97
#: Fewer effective terms than this, or fewer terms than :data:`MIN_TERMS`, make an interval
#: approximate: on persistent, noisy series its coverage falls below 90 % in the Monte Carlo, and a
#: short series cannot show the persistence (an AR(1) of 0.9 under noise of the steps' SD looks
#: white over 40 steps).
MIN_EFFECTIVE = 30.0
MIN_TERMS = 100


@dataclass(frozen=True)
class SeriesEstimate:
    """A statistic of a series with its standard error.

    Attributes
    ----------
    value : float
        The estimate (units of the statistic).
    se : float
        Its standard uncertainty, autocorrelation included (same units).
    n : int
        Finite terms used.
    n_effective : float
        Independent terms that would give the same standard error (at most ``n`` by
        construction only when the series is positively correlated).
    dof : float
        Degrees of freedom, ``n_effective - 1`` (at least 1).
    autocorrelation : float
        Lag-1 autocorrelation of the series' residuals (bias-corrected).
    bandwidth : int
        Bartlett lags used on the prewhitened residuals.
    naive_se : float
        The standard error if the terms were independent.
    ar_order : int
        Order of the prewhitening autoregression (chosen by AIC).
    approximate : bool
        Fewer than :data:`MIN_TERMS` terms or :data:`MIN_EFFECTIVE` effective ones: the interval is
        approximate.
    """

    value: float
    se: float
    n: int
    n_effective: float
    dof: float
    autocorrelation: float
    bandwidth: int
    naive_se: float
    ar_order: int = 0
    approximate: bool = True


_NAN = SeriesEstimate(float("nan"), float("nan"), 0, float("nan"), float("nan"), float("nan"), 0, float("nan"))


@dataclass(frozen=True)
class LongRun:
    """A long-run variance and how it was estimated (see :func:`long_run`).

    Attributes
    ----------
    omega : float
        ``sum_k gamma(k)`` over all lags (units of the series squared).
    lag1 : float
        Lag-1 autocorrelation of the series (bias-corrected).
    ar_order : int
        Order of the prewhitening autoregression.
    ar_sum : float
        Sum of its coefficients (bias-corrected, clipped).
    bandwidth : int
        Bartlett lags on the residuals.
    dof : float
        Degrees of freedom of ``omega``: ``2 / var(ln omega)``.
    model : str
        ``AR(p)`` (prewhitened HAC) or ``ARMA(1,1)``, whichever AIC prefers.
    """

    omega: float
    lag1: float
    ar_order: int
    ar_sum: float
    bandwidth: int
    dof: float
    model: str = "AR(p)"


def _autocovariance(u: np.ndarray, lag: int) -> float:
    return float(np.dot(u[lag:], u[: len(u) - lag]) / len(u))


def _ar1(e: np.ndarray) -> float:
    """Least-squares AR(1) coefficient of ``e`` (zero mean), NaN if undefined."""
    denominator = float(np.dot(e[:-1], e[:-1]))
    return float(np.dot(e[1:], e[:-1]) / denominator) if denominator > 0 else float("nan")


def _autoregression(e: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares AR(``order``) fit of the zero-mean ``e``: coefficients (p,), residuals
    (n - p,) and the coefficients' covariance (p, p)."""
    n = len(e)
    if order == 0:
        return np.zeros(0), e.copy(), np.zeros((0, 0))
    lagged = np.column_stack([e[order - k : n - k] for k in range(1, order + 1)])
    target = e[order:]
    coefficients, *_ = np.linalg.lstsq(lagged, target, rcond=None)
    residuals = target - lagged @ coefficients
    scale = float(residuals @ residuals) / max(len(target) - order, 1)
    return coefficients, residuals, scale * np.linalg.pinv(lagged.T @ lagged)


def _ar_order(e: np.ndarray) -> int:
    """The AR order AIC chooses for ``e``, up to ``12 (n / 100)^(1/4)`` and ``n / 4``, every order
    fitted on the same sample.

    The fits are nested, so one QR of the lagged matrix gives them all: with ``c = Q' y``, the
    order-k fit leaves ``|y - Q Q' y|^2 + sum_{i >= k} c_i^2``, each term a sum of squares (one
    factorisation instead of a least-squares solve per order: 0.6 s instead of 7.9 s on 1e5
    terms). A lagged matrix without full rank (a constant or exactly periodic series) takes a
    least-squares solve per order, whose projections stay in its columns' span.
    """
    n = len(e)
    highest = int(max(1, min(round(12 * (n / 100) ** 0.25), n // 4)))
    target = e[highest:]
    lagged = np.column_stack([e[highest - k : n - k] for k in range(1, highest + 1)])
    m = len(target)
    q, r = np.linalg.qr(lagged)
    diagonal = np.abs(np.diag(r))
    if diagonal.min(initial=np.inf) > 1e-10 * max(diagonal.max(initial=0.0), 1e-300) * highest:
        projected = q.T @ target
        left = target - q @ projected
        tail = np.concatenate([np.cumsum((projected**2)[::-1])[::-1], [0.0]])  # sum_{i >= k} c_i^2
        residual_squares = float(left @ left) + tail
    else:
        residual_squares = np.empty(highest + 1)
        for order in range(highest + 1):
            residuals = target
            if order:
                coefficients, *_ = np.linalg.lstsq(lagged[:, :order], target, rcond=None)
                residuals = target - lagged[:, :order] @ coefficients
            residual_squares[order] = float(residuals @ residuals)
    best, best_order = np.inf, 0
    for order in range(highest + 1):
        squares = float(residual_squares[order]) / m
        if squares <= 0:
            return order
        criterion = m * math.log(squares) + 2 * (order + 1)
        if criterion < best:
            best, best_order = criterion, order
    return best_order


def long_run(residuals: np.ndarray) -> LongRun:
    """Long-run variance of a zero-mean series, ``sum_k gamma(k)`` over all lags, AR(p)-prewhitened
    (see the module's text).

    Parameters
    ----------
    residuals : ndarray, (n,)
        The series less its fitted mean (finite values; order matters).
    """
    e = np.asarray(residuals, np.float64)
    n = len(e)
    if n < 2:
        return LongRun(float("nan"), float("nan"), 0, 0.0, 0, float("nan"))
    if n < 8:  # too short to estimate an autocorrelation: the terms are taken as independent
        return LongRun(_autocovariance(e, 0), 0.0, 0, 0.0, 0, float(n - 1))
    lag1 = _ar1(e)
    lag1 = (
        float(np.clip(lag1 + (1 + 3 * lag1) / n, -MAX_AUTOCORRELATION, MAX_AUTOCORRELATION))
        if np.isfinite(lag1)
        else 0.0
    )
    order = _ar_order(e)
    coefficients, u, covariance = _autoregression(e, order)
    total = float(coefficients.sum())
    if order:
        total += (1 + 3 * total) / n  # Kendall's bias, on the sum
    total = float(np.clip(total, -MAX_AUTOCORRELATION, MAX_AUTOCORRELATION))
    m = len(u)
    # Andrews (1991) plug-in bandwidth for the Bartlett kernel from an AR(1) fit to u, floored
    rho_u = _ar1(u) if m >= 4 else 0.0
    rho_u = float(np.clip(rho_u if np.isfinite(rho_u) else 0.0, -MAX_AUTOCORRELATION, MAX_AUTOCORRELATION))
    alpha = 4 * rho_u**2 / ((1 - rho_u) ** 2 * (1 + rho_u) ** 2)
    bandwidth = int(min(max(1.1447 * (alpha * m) ** (1 / 3), m ** (1 / 3)), m - 1))
    omega_u = _autocovariance(u, 0)
    for lag in range(1, bandwidth + 1):
        omega_u += 2 * (1 - lag / (bandwidth + 1)) * _autocovariance(u, lag)
    omega_u = max(omega_u, 0.0)
    variance_of_sum = float(covariance.sum()) if order else 0.0
    log_variance = 4 * variance_of_sum / (1 - total) ** 2 + 2 / m + 4 * bandwidth / (3 * m)
    dof = float(np.clip(2 / log_variance, 1.0, n - 1))
    prewhitened = LongRun(omega_u / (1 - total) ** 2, lag1, order, total, bandwidth, dof)
    aic_ar = n * math.log(max(float(u @ u) / m, 1e-300)) + 2 * (order + 1)  # per term, as the ARMA's
    arma = _arma11(e)
    if arma is not None and arma[0] < aic_ar:
        _, omega, arma_dof, phi = arma
        return LongRun(omega, lag1, 1, phi, 0, arma_dof, "ARMA(1,1)")
    return prewhitened


#: The grid of (phi, theta) the ARMA(1, 1) fit searches before it refines the best point.
_ARMA_GRID = np.linspace(-0.95, 0.98, 40)


@numba.njit(cache=True, nogil=True)
def _css_grid(e: np.ndarray, phis: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """Conditional sums of squares (len(phis), len(thetas)) of the ARMA(1, 1)
    ``e_t - phi e_(t-1) = u_t - theta u_(t-1)`` (``u_0 = e_0``, left out of the sum)."""
    out = np.empty((len(phis), len(thetas)))
    for i in range(len(phis)):
        for j in range(len(thetas)):
            phi, theta = phis[i], thetas[j]
            u = e[0]
            total = 0.0
            for t in range(1, len(e)):
                u = e[t] - phi * e[t - 1] + theta * u
                total += u * u
            out[i, j] = total
    return out


@numba.njit(cache=True, nogil=True)
def _css_at(e: np.ndarray, phi: float, theta: float) -> float:
    """Conditional sum of squares of the ARMA(1, 1) at ``(phi, theta)``, its arithmetic
    :func:`_css_grid`'s; 1e300 outside ``|phi|, |theta| < 0.995``."""
    if abs(phi) >= 0.995 or abs(theta) >= 0.995:
        return 1e300
    u = e[0]
    total = 0.0
    for t in range(1, len(e)):
        u = e[t] - phi * e[t - 1] + theta * u
        total += u * u
    return total


def _css(parameters: np.ndarray, e: np.ndarray) -> float:
    """:func:`_css_at` at ``parameters = (phi, theta)`` (SciPy's form of the objective)."""
    phi, theta = parameters
    return float(_css_at(e, float(phi), float(theta)))


#: the Nelder-Mead refinement's tolerances and its iterations at most
_XATOL, _FATOL, _MAXITER = 1e-4, 1e-12, 200


def _refine(e: np.ndarray, i: int, j: int) -> tuple[float, float, float]:
    """``(phi, theta, CSS)`` at the minimum of the CSS by Nelder-Mead from the simplex about grid
    point (i, j): :func:`_nelder_mead_css`, which is SciPy's ``minimize(method="Nelder-Mead")``
    step for step, compiled; SciPy's itself where that one cannot repeat it (a NaN, or ties
    where NumPy's sort is not known to order them as a stable sort)."""
    simplex = _simplex(i, j)
    phi, theta, fun, repeated = _nelder_mead_css(e, simplex, _XATOL, _FATOL, _MAXITER, _STABLE_ON_THREE)
    if repeated:
        return float(phi), float(theta), float(fun)
    best = optimize.minimize(
        _css,
        simplex[0],
        args=(e,),
        method="Nelder-Mead",
        options={"xatol": _XATOL, "fatol": _FATOL, "maxiter": _MAXITER, "initial_simplex": simplex},
    )
    return float(best.x[0]), float(best.x[1]), float(best.fun)


def _argsort_is_stable_on_three() -> bool:
    """Whether NumPy's ``argsort`` (the default kind, which SciPy's Nelder-Mead uses) orders three
    values with ties as a stable sort does, on every pattern of ties (its insertion sort of short
    arrays does; a SIMD sort need not)."""
    for values in itertools.product((0.0, 1.0, 2.0), repeat=3):
        array = np.array(values)
        if not np.array_equal(np.argsort(array), np.argsort(array, kind="stable")):
            return False
    return True


_STABLE_ON_THREE = _argsort_is_stable_on_three()


@numba.njit(cache=True, nogil=True)
def _sort_vertices(sim: np.ndarray, fsim: np.ndarray, ties_stable: bool) -> bool:
    """Order the three vertices by value, least first, as a stable sort does (NumPy's
    ``argsort`` of three values, ``ties_stable``); False, leaving them, if two values are equal
    and not ``ties_stable``, or a value is NaN."""
    f0, f1, f2 = fsim[0], fsim[1], fsim[2]
    if np.isnan(f0) or np.isnan(f1) or np.isnan(f2):
        return False
    if not ties_stable and not (f0 != f1 and f0 != f2 and f1 != f2):
        return False
    order = np.array([0, 1, 2])
    for k in range(1, 3):  # insertion sort: a value moves only past greater ones
        m = k
        while m > 0 and fsim[order[m]] < fsim[order[m - 1]]:
            order[m], order[m - 1] = order[m - 1], order[m]
            m -= 1
    values = fsim.copy()
    points = sim.copy()
    for k in range(3):
        fsim[k] = values[order[k]]
        sim[k, 0], sim[k, 1] = points[order[k], 0], points[order[k], 1]
    return True


@numba.njit(cache=True, nogil=True)
def _nelder_mead_css(e, simplex, xatol, fatol, maxiter, ties_stable):
    """SciPy 1.17's ``_minimize_neldermead`` (not adaptive, no bounds, ``maxfev`` unset) on
    :func:`_css_at` from ``simplex`` (3, 2): the same operations in the same order, so the same
    floating-point result. Returns ``(phi, theta, CSS, repeated)``; ``repeated`` False where a
    sort met a NaN, or two equal values when NumPy's order of ties is not known
    (``ties_stable``, :func:`_sort_vertices`): SciPy alone can repeat those."""
    sim = simplex.copy()
    fsim = np.empty(3)
    for k in range(3):
        fsim[k] = _css_at(e, sim[k, 0], sim[k, 1])
    if not _sort_vertices(sim, fsim, ties_stable):
        return np.nan, np.nan, np.nan, False
    xr = np.empty(2)
    xe = np.empty(2)
    xc = np.empty(2)
    xbar = np.empty(2)
    iterations = 1
    while iterations < maxiter:
        spread = 0.0
        for k in range(1, 3):
            for d in range(2):
                spread = max(spread, abs(sim[k, d] - sim[0, d]))
        if spread <= xatol and max(abs(fsim[0] - fsim[1]), abs(fsim[0] - fsim[2])) <= fatol:
            break
        for d in range(2):
            xbar[d] = (sim[0, d] + sim[1, d]) / 2
            xr[d] = 2 * xbar[d] - sim[2, d]
        fxr = _css_at(e, xr[0], xr[1])
        if fxr < fsim[0]:
            for d in range(2):
                xe[d] = 3 * xbar[d] - 2 * sim[2, d]
            fxe = _css_at(e, xe[0], xe[1])
            if fxe < fxr:
                sim[2, 0], sim[2, 1], fsim[2] = xe[0], xe[1], fxe
            else:
                sim[2, 0], sim[2, 1], fsim[2] = xr[0], xr[1], fxr
        elif fxr < fsim[1]:
            sim[2, 0], sim[2, 1], fsim[2] = xr[0], xr[1], fxr
        else:
            shrink = False
            if fxr < fsim[2]:  # contraction
                for d in range(2):
                    xc[d] = 1.5 * xbar[d] - 0.5 * sim[2, d]
                fxc = _css_at(e, xc[0], xc[1])
                if fxc <= fxr:
                    sim[2, 0], sim[2, 1], fsim[2] = xc[0], xc[1], fxc
                else:
                    shrink = True
            else:  # inside contraction
                for d in range(2):
                    xc[d] = 0.5 * xbar[d] + 0.5 * sim[2, d]
                fxc = _css_at(e, xc[0], xc[1])
                if fxc < fsim[2]:
                    sim[2, 0], sim[2, 1], fsim[2] = xc[0], xc[1], fxc
                else:
                    shrink = True
            if shrink:
                for k in range(1, 3):
                    for d in range(2):
                        sim[k, d] = sim[0, d] + 0.5 * (sim[k, d] - sim[0, d])
                    fsim[k] = _css_at(e, sim[k, 0], sim[k, 1])
        iterations += 1
        if not _sort_vertices(sim, fsim, ties_stable):
            return np.nan, np.nan, np.nan, False
    return sim[0, 0], sim[0, 1], fsim[0], True


def _simplex(i: int, j: int) -> np.ndarray:
    """A starting simplex one grid step wide about grid point (i, j)."""
    step = float(_ARMA_GRID[1] - _ARMA_GRID[0])
    centre = np.array([_ARMA_GRID[i], _ARMA_GRID[j]])
    return np.array([centre, centre + [step, 0.0], centre + [0.0, step]])


def _arma11(e: np.ndarray) -> tuple[float, float, float, float] | None:
    """The ARMA(1, 1) model of ``e`` (zero mean) by conditional least squares: ``(AIC, omega, dof,
    phi)``, or None if the fit fails.

    A persistent step plus white measurement noise is exactly an ARMA(1, 1); its long-run variance is
    ``sigma_u^2 (1 - theta)^2 / (1 - phi)^2``, ``phi`` corrected for its small-sample bias as the
    AR sum is, and its degrees of freedom ``2 / var(ln omega)`` from the fit's curvature.
    """
    n = len(e)
    surface = _css_grid(e, _ARMA_GRID, _ARMA_GRID)
    i, j = np.unravel_index(int(np.argmin(surface)), surface.shape)
    phi, theta, fun = _refine(e, i, j)
    if not np.isfinite(fun) or fun <= 0 or fun >= 1e300:
        return None
    scale = fun / max(n - 3, 1)
    corrected = min(phi + (1 + 3 * phi) / n, MAX_AUTOCORRELATION)
    omega = scale * (1 - theta) ** 2 / (1 - corrected) ** 2
    step = 1e-4
    hessian = np.empty((2, 2))
    centre = np.array([phi, theta])
    for i in range(2):
        for j in range(2):
            a, b = np.eye(2)[i] * step, np.eye(2)[j] * step
            hessian[i, j] = (
                _css(centre + a + b, e) - _css(centre + a - b, e) - _css(centre - a + b, e) + _css(centre - a - b, e)
            ) / (4 * step * step)
    try:
        covariance = 2 * scale * np.linalg.inv(hessian)
    except np.linalg.LinAlgError:
        return None
    gradient = np.array([2 / (1 - corrected), -2 / (1 - theta)])  # d ln omega / d (phi, theta)
    log_variance = max(float(gradient @ covariance @ gradient), 0.0) + 2 / n
    if not (np.isfinite(omega) and omega > 0 and np.isfinite(log_variance)):
        return None
    aic = n * math.log(fun / n) + 2 * 3
    return aic, float(omega), float(np.clip(2 / log_variance, 1.0, n - 1)), phi


def long_run_variance(residuals: np.ndarray) -> tuple[float, float, int]:
    """``(omega, lag1, bandwidth)`` of :func:`long_run`: the long-run variance of a zero-mean series,
    its bias-corrected lag-1 autocorrelation and the Bartlett lags used."""
    estimate = long_run(residuals)
    return estimate.omega, estimate.lag1, estimate.bandwidth


def _estimate(value: float, residuals: np.ndarray, scale: float) -> SeriesEstimate:
    """``value`` whose error is ``scale * mean(residuals)``; the residuals' variance and
    long-run variance give the SEs."""
    n = len(residuals)
    if n < 2:
        return SeriesEstimate(value, float("nan"), n, float("nan"), float("nan"), float("nan"), 0, float("nan"))
    estimate = long_run(residuals)
    variance = float(np.dot(residuals, residuals) / (n - 1))
    # never more independent information than terms: a negative autocorrelation estimated from
    # a short series would otherwise shrink the SE below the independent one (and the dof past n)
    omega = max(estimate.omega, variance)
    dof = estimate.dof if estimate.omega > variance else float(n - 1)
    se = abs(scale) * math.sqrt(omega / n)
    naive = abs(scale) * math.sqrt(variance / n)
    n_effective = n * variance / omega if omega > 0 else float(n)
    return SeriesEstimate(
        value,
        se,
        n,
        n_effective,
        max(dof, 1.0),
        estimate.lag1,
        estimate.bandwidth,
        naive,
        estimate.ar_order,
        bool(n < MIN_TERMS or n_effective < MIN_EFFECTIVE),
    )


def mean_estimate(values: np.ndarray) -> SeriesEstimate:
    """The mean of a series (NaNs dropped, order kept) and its HAC standard error."""
    x = np.asarray(values, np.float64)
    x = x[np.isfinite(x)]
    if not len(x):
        return _NAN
    mean = float(x.mean())
    return _estimate(mean, x - mean, 1.0)


def ratio_estimate(numerator: np.ndarray, denominator: np.ndarray) -> SeriesEstimate:
    """``sum(numerator) / sum(denominator)`` over the pairs where both are finite, with the HAC
    standard error of a ratio estimator: ``r = sum y / sum x`` errs by ``mean(y - r x) /
    mean(x)``, so its variance is the long-run variance of ``y - r x`` over ``n mean(x)^2``."""
    y, x = np.asarray(numerator, np.float64), np.asarray(denominator, np.float64)
    ok = np.isfinite(y) & np.isfinite(x)
    y, x = y[ok], x[ok]
    if not len(x) or x.sum() == 0:
        return _NAN
    ratio = float(y.sum() / x.sum())
    return _estimate(ratio, y - ratio * x, 1.0 / float(x.mean()))


def slope_estimate(t: np.ndarray, values: np.ndarray) -> SeriesEstimate:
    """The least-squares slope of ``values`` on ``t`` (pairs where both are finite, in order) and
    its standard error with the residuals' autocorrelation: the slope ``b = sum c_i y_i``,
    ``c_i = (t_i - mean t) / S_tt``, errs by ``sum c_i e_i``, whose variance is ``omega sum c_i^2
    = omega / S_tt`` for weights that vary slowly against the residuals' correlation, ``omega``
    their long-run variance (:func:`long_run`). (HAC on the scores ``c_i e_i`` instead, whose
    weights change sign mid-series, fell 20 % short on AR(1) noise of 0.6 over 300 terms.)"""
    t, y = np.asarray(t, np.float64), np.asarray(values, np.float64)
    ok = np.isfinite(t) & np.isfinite(y)
    t, y = t[ok], y[ok]
    if len(t) < 3:
        return _NAN
    centred = t - t.mean()
    s_tt = float(centred @ centred)
    if not s_tt > 0:
        return _NAN
    n = len(t)
    slope = float(centred @ y / s_tt)
    residuals = y - y.mean() - slope * centred
    # two parameters fitted: the residuals' variance over n - 2, and at most n - 2 degrees of freedom
    estimate = _estimate(slope, residuals, math.sqrt(n / s_tt * (n - 1) / (n - 2)))
    return dataclasses.replace(estimate, dof=max(min(estimate.dof, n - 2.0), 1.0))


def sd_estimate(values: np.ndarray, mean: SeriesEstimate | None = None) -> SeriesEstimate:
    """The standard deviation of the process behind a series and its HAC standard error.

    The squared deviations from the sample mean fall short of ``n sigma^2`` by ``n var(mean)``,
    the long-run variance ``omega``: ``sigma^2 = (sum (x - mean)^2 + omega) / n``, which is the
    sample variance (``ddof=1``) for independent terms and corrects the sample SD's downward bias
    for persistent ones. Its standard error by the delta method, ``se(s) = se(s^2) / (2 s)``, with
    ``se(s^2)`` from the HAC error of the series of squared deviations. ``mean``, the
    :func:`mean_estimate` of the same ``values`` where the caller has it, gives ``n var(mean)``
    without fitting the series' long-run variance a second time.
    """
    x = np.asarray(values, np.float64)
    x = x[np.isfinite(x)]
    if len(x) < 3:
        return SeriesEstimate(
            float(x.std(ddof=1)) if len(x) == 2 else float("nan"),
            float("nan"),
            len(x),
            float("nan"),
            float("nan"),
            float("nan"),
            0,
            float("nan"),
        )
    squares = (x - x.mean()) ** 2
    # n var(mean), at least the independent terms' and at most a quarter of the sum (an effective
    # sample of 4): in a short series the long-run variance is too noisy to correct by more
    if mean is not None and mean.n == len(x) and np.isfinite(mean.se):
        omega_mean = mean.n * mean.se**2  # the mean's long-run variance, floored at the variance as below
    else:
        omega_mean, _, _ = long_run_variance(x - x.mean())
    total = float(squares.sum())
    correction = min(max(omega_mean, total / (len(x) - 1)), max(total / 4, total / (len(x) - 1)))
    variance = (total + correction) / len(x)
    sd = math.sqrt(variance)
    if sd == 0:
        return SeriesEstimate(0.0, 0.0, len(x), float(len(x)), float(len(x) - 1), float("nan"), 0, 0.0)
    return _estimate(sd, squares - squares.mean(), 1.0 / (2 * sd))
