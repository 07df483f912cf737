"""Standard errors that survive autocorrelation: HAC (Newey-West) estimates for series of steps.

A scratch drive's successive steps are not independent draws: their sizes are autocorrelated,
and its orientation random-walks about the curvature's trend. The standard error of a mean (or
of a ratio of sums, or of a variance) over such a series is set by the long-run variance of the
series, the sum of its autocovariances at every lag, not by its variance alone.

The long-run variance here is the heteroscedasticity-and-autocorrelation-consistent (HAC)
estimate of Newey & West (1987) with the Bartlett kernel, prewhitened by an AR(1) fit and
recoloured (Andrews & Monahan 1992), its bandwidth chosen from the data by Andrews' (1991) AR(1)
plug-in rule. Prewhitening matters for the strong persistence of real steps: the Bartlett
kernel alone underestimates the long-run variance of an AR(1) series of coefficient 0.7 by a
quarter at the usual bandwidths. The AR(1) coefficient is corrected for its small-sample bias
(Kendall 1954) and clipped to +-0.97, as Andrews & Monahan recommend.

The effective sample size ``n_eff = n * variance / long-run variance`` is the number of
independent steps that would give the same standard error; ``n_eff - 1`` serves as the degrees
of freedom of the estimate (for t quantiles and Welch-Satterthwaite).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["METHOD", "SeriesEstimate", "long_run_variance", "mean_estimate", "ratio_estimate", "sd_estimate"]

#: How the standard errors are computed, as the summary names it.
METHOD = (
    "HAC (Newey-West, Bartlett kernel) with AR(1) prewhitening (Andrews & Monahan 1992) and "
    "Andrews (1991) automatic bandwidth; degrees of freedom n_eff - 1"
)

#: Largest |AR(1) coefficient| used for prewhitening.
MAX_AUTOCORRELATION = 0.97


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
    """

    value: float
    se: float
    n: int
    n_effective: float
    dof: float
    autocorrelation: float
    bandwidth: int
    naive_se: float


_NAN = SeriesEstimate(float("nan"), float("nan"), 0, float("nan"), float("nan"), float("nan"), 0, float("nan"))


def _autocovariance(u: np.ndarray, lag: int) -> float:
    return float(np.dot(u[lag:], u[: len(u) - lag]) / len(u))


def _ar1(e: np.ndarray) -> float:
    """Least-squares AR(1) coefficient of ``e`` (zero mean), NaN if undefined."""
    denominator = float(np.dot(e[:-1], e[:-1]))
    return float(np.dot(e[1:], e[:-1]) / denominator) if denominator > 0 else float("nan")


def long_run_variance(residuals: np.ndarray) -> tuple[float, float, int]:
    """Long-run variance of a zero-mean series: ``sum_k gamma(k)`` over all lags.

    Parameters
    ----------
    residuals : ndarray, (n,)
        The series less its fitted mean (finite values; order matters).

    Returns
    -------
    omega : float
        The long-run variance (units of ``residuals`` squared); ``var(mean) = omega / n``.
    rho : float
        The bias-corrected lag-1 autocorrelation used to prewhiten.
    bandwidth : int
        Bartlett lags used on the prewhitened series.
    """
    e = np.asarray(residuals, np.float64)
    n = len(e)
    if n < 2:
        return float("nan"), float("nan"), 0
    if n < 4:  # too short to estimate an autocorrelation: the terms are taken as independent
        return _autocovariance(e, 0), 0.0, 0
    rho = _ar1(e)
    if not np.isfinite(rho):
        return 0.0, 0.0, 0
    rho = float(np.clip(rho + (1 + 3 * rho) / n, -MAX_AUTOCORRELATION, MAX_AUTOCORRELATION))  # Kendall's bias
    u = e[1:] - rho * e[:-1]
    # Andrews (1991) plug-in bandwidth for the Bartlett kernel, from an AR(1) fit to u
    rho_u = _ar1(u) if len(u) >= 4 else 0.0
    rho_u = float(np.clip(rho_u if np.isfinite(rho_u) else 0.0, -MAX_AUTOCORRELATION, MAX_AUTOCORRELATION))
    alpha = 4 * rho_u**2 / ((1 - rho_u) ** 2 * (1 + rho_u) ** 2)
    bandwidth = int(min(1.1447 * (alpha * len(u)) ** (1 / 3), len(u) - 1))
    omega_u = _autocovariance(u, 0)
    for lag in range(1, bandwidth + 1):
        omega_u += 2 * (1 - lag / (bandwidth + 1)) * _autocovariance(u, lag)
    omega_u = max(omega_u, 0.0)
    return omega_u / (1 - rho) ** 2, rho, bandwidth


def _estimate(value: float, residuals: np.ndarray, scale: float) -> SeriesEstimate:
    """``value`` whose error is ``scale * mean(residuals)``; the residuals' variance and
    long-run variance give the SEs."""
    n = len(residuals)
    if n < 2:
        return SeriesEstimate(value, float("nan"), n, float("nan"), float("nan"), float("nan"), 0, float("nan"))
    omega, rho, bandwidth = long_run_variance(residuals)
    variance = float(np.dot(residuals, residuals) / (n - 1))
    # never more independent information than terms: a negative autocorrelation estimated from
    # a short series would otherwise shrink the SE below the independent one (and the dof past n)
    omega = max(omega, variance)
    se = abs(scale) * math.sqrt(omega / n)
    naive = abs(scale) * math.sqrt(variance / n)
    n_effective = n * variance / omega if omega > 0 else float(n)
    return SeriesEstimate(value, se, n, n_effective, max(n_effective - 1, 1.0), rho, bandwidth, naive)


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


def sd_estimate(values: np.ndarray) -> SeriesEstimate:
    """The standard deviation of the process behind a series and its HAC standard error.

    The squared deviations from the sample mean fall short of ``n sigma^2`` by ``n var(mean)``,
    the long-run variance ``omega``: ``sigma^2 = (sum (x - mean)^2 + omega) / n``, which is the
    sample variance (``ddof=1``) for independent terms and corrects the sample SD's downward bias
    for persistent ones. Its standard error by the delta method, ``se(s) = se(s^2) / (2 s)``, with
    ``se(s^2)`` from the HAC error of the series of squared deviations.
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
    omega_mean, _, _ = long_run_variance(x - x.mean())
    total = float(squares.sum())
    correction = min(max(omega_mean, total / (len(x) - 1)), max(total / 4, total / (len(x) - 1)))
    variance = (total + correction) / len(x)
    sd = math.sqrt(variance)
    if sd == 0:
        return SeriesEstimate(0.0, 0.0, len(x), float(len(x)), float(len(x) - 1), float("nan"), 0, 0.0)
    return _estimate(sd, squares - squares.mean(), 1.0 / (2 * sd))
