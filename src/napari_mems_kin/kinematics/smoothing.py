"""The cubic smoothing spline of a series, its smoothing chosen by generalized cross-validation.

What :func:`scipy.interpolate.make_smoothing_spline` computes with ``lam=None`` for the stage's
jitter, in O(n) compiled passes: SciPy's GCV search runs a Python loop over the series at every
trial smoothing (about 0.8 ms a point, 160 s for 1e5 poses); here one trial costs about 40 ns a
point. The spline is written in Reinsch's form (Green & Silverman, *Nonparametric Regression
and Generalized Linear Models*, 1994, ch. 2): for knots ``t`` with gaps ``h``, the fitted values
are ``g = y - lam Q gamma`` with ``(R + lam Q'Q) gamma = Q'y``, ``Q`` the (n, n - 2) second
divided differences and ``R`` the (n - 2, n - 2) tridiagonal Gram matrix of the natural spline's
second derivatives. The trace of the hat matrix, ``n - lam tr((R + lam Q'Q)^-1 Q'Q)``, needs only
the inverse's central five bands, which Hutchinson and de Hoog's recursion (Numer. Math. 47,
1985) gives from the banded LDL' factors. The GCV criterion ``n |y - g|^2 / (n - tr A)^2`` is
minimised over ``lam`` in ``(0, n)`` by the same bounded search as SciPy's.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.optimize import minimize_scalar

__all__ = ["smoothing_spline_fit"]


@numba.njit(cache=True, nogil=True)
def _bands(t):
    """``R`` (diagonal ``r0``, first off-diagonal ``r1``) and ``Q'Q`` (bands ``p0, p1, p2``) for
    knots ``t`` (n,); the columns of ``Q`` are ``(1/h[j], -1/h[j] - 1/h[j+1], 1/h[j+1])`` at rows
    ``j, j+1, j+2``."""
    n = t.shape[0]
    m = n - 2
    h = t[1:] - t[:-1]
    r0 = np.empty(m)
    r1 = np.zeros(m)
    qa = np.empty(m)  # Q[j, j]
    qb = np.empty(m)  # Q[j+1, j]
    qc = np.empty(m)  # Q[j+2, j]
    for j in range(m):
        r0[j] = (h[j] + h[j + 1]) / 3.0
        if j + 1 < m:
            r1[j] = h[j + 1] / 6.0
        qa[j] = 1.0 / h[j]
        qb[j] = -1.0 / h[j] - 1.0 / h[j + 1]
        qc[j] = 1.0 / h[j + 1]
    p0 = np.empty(m)
    p1 = np.zeros(m)
    p2 = np.zeros(m)
    for j in range(m):
        p0[j] = qa[j] ** 2 + qb[j] ** 2 + qc[j] ** 2
        if j + 1 < m:  # columns j and j+1 share rows j+1 and j+2
            p1[j] = qb[j] * qa[j + 1] + qc[j] * qb[j + 1]
        if j + 2 < m:  # columns j and j+2 share row j+2
            p2[j] = qc[j] * qa[j + 2]
    return r0, r1, p0, p1, p2, qa, qb, qc


@numba.njit(cache=True, nogil=True)
def _solve(lam, y, r0, r1, p0, p1, p2, qa, qb, qc, with_trace):
    """The fitted values ``g`` (n,) at smoothing ``lam`` and, if ``with_trace``, the hat matrix's
    trace (else NaN)."""
    m = r0.shape[0]
    n = m + 2
    # M = R + lam Q'Q, pentadiagonal: LDL' with L's sub-diagonals l1 (i+1, i), l2 (i+2, i)
    d = np.empty(m)
    l1 = np.zeros(m)
    l2 = np.zeros(m)
    for i in range(m):
        di = r0[i] + lam * p0[i]
        if i >= 1:
            di -= l1[i - 1] ** 2 * d[i - 1]
        if i >= 2:
            di -= l2[i - 2] ** 2 * d[i - 2]
        d[i] = di
        if i + 1 < m:
            off = r1[i] + lam * p1[i]
            if i >= 1:
                off -= l2[i - 1] * l1[i - 1] * d[i - 1]
            l1[i] = off / di
        if i + 2 < m:
            l2[i] = lam * p2[i] / di
    # Q'y, then M gamma = Q'y by forward, diagonal and backward passes
    z = np.empty(m)
    for j in range(m):
        z[j] = qa[j] * y[j] + qb[j] * y[j + 1] + qc[j] * y[j + 2]
    for i in range(m):
        if i >= 1:
            z[i] -= l1[i - 1] * z[i - 1]
        if i >= 2:
            z[i] -= l2[i - 2] * z[i - 2]
    for i in range(m):
        z[i] /= d[i]
    for i in range(m - 1, -1, -1):
        if i + 1 < m:
            z[i] -= l1[i] * z[i + 1]
        if i + 2 < m:
            z[i] -= l2[i] * z[i + 2]
    g = y.copy()
    for j in range(m):
        g[j] -= lam * qa[j] * z[j]
        g[j + 1] -= lam * qb[j] * z[j]
        g[j + 2] -= lam * qc[j] * z[j]
    if not with_trace:
        return g, np.nan
    # the inverse's bands b0 (i, i), b1 (i, i+1), b2 (i, i+2), from the last row up
    b0 = np.zeros(m)
    b1 = np.zeros(m)
    b2 = np.zeros(m)
    for i in range(m - 1, -1, -1):
        a1 = l1[i] if i + 1 < m else 0.0
        a2 = l2[i] if i + 2 < m else 0.0
        if i + 2 < m:
            b2[i] = -a1 * b1[i + 1] - a2 * b0[i + 2]
        if i + 1 < m:
            b1[i] = -a1 * b0[i + 1] - (a2 * b1[i + 1] if i + 2 < m else 0.0)
        b0[i] = 1.0 / d[i] - a1 * b1[i] - a2 * b2[i]
    trace = 0.0
    for i in range(m):
        trace += b0[i] * p0[i] + 2.0 * (b1[i] * p1[i] + b2[i] * p2[i])
    return g, n - lam * trace


def _gcv(lam, y, bands):
    g, trace = _solve(lam, y, *bands, True)
    n = len(y)
    return n * float(np.sum((y - g) ** 2)) / (n - trace) ** 2


def smoothing_spline_fit(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """The GCV-chosen cubic smoothing spline's values at its knots.

    Parameters
    ----------
    t : ndarray, (n,)
        Strictly increasing abscissae (frame numbers), n >= 5.
    y : ndarray, (n,)
        The series (any unit).

    Returns
    -------
    values : ndarray, (n,)
        The spline at ``t``, in ``y``'s unit: what
        ``scipy.interpolate.make_smoothing_spline(t, y)(t)`` gives.
    lam : float
        The smoothing chosen, the weight of ``integral g''(t)^2 dt`` against the sum of squares.
    """
    t = np.ascontiguousarray(t, np.float64)
    y = np.ascontiguousarray(y, np.float64)
    if t.ndim != 1 or t.shape != y.shape or len(t) < 5 or not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ValueError("smoothing_spline_fit takes two finite (n,) arrays, n >= 5, t strictly increasing")
    if np.any(np.diff(t) <= 0):
        raise ValueError("smoothing_spline_fit takes two finite (n,) arrays, n >= 5, t strictly increasing")
    bands = _bands(t)
    found = minimize_scalar(_gcv, bounds=(0, len(t)), method="Bounded", args=(y, bands))
    if not found.success:  # as SciPy's search refuses it
        raise ValueError(f"no minimum of the GCV criterion found: {found.message}")
    lam = float(found.x)
    values, _ = _solve(lam, y, *bands, False)
    return values, lam
