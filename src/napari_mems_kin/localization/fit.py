"""Step 3 of the method: the batched fit of eq. (3), seeded by eq. (4) (:mod:`.seed`).

The model of a ROI is ``G = A exp(-((x - x0)^2 + (y - y0)^2) / (2 sigma^2)) + C`` (eq. 3;
``psf="gaussian"``) or the same Gaussian integrated over each pixel (``psf="integrated"``, with
``A`` still the peak height of the continuous Gaussian, so ``photons = 2 pi A sigma^2`` in both).
Parameters are ordered ``(A, sigma, x0, y0, C)`` in ROI-local pixels (pixel centres at integers).

The fit is Levenberg–Marquardt with Marquardt's diagonal scaling, compiled with numba and run
over all ROIs of a batch in parallel. It stops, as MINPACK does, when a step changes every
parameter by at most ``xtol`` relative to its size, or when both the actual and the predicted
relative reduction of the objective are at most ``ftol``. Estimators:

``lsq``
    least squares, the seed's method; standard errors from the sandwich
    ``(J^T J)^-1 (J^T V J) (J^T J)^-1`` with the pixel variance ``V = c mu`` following the model
    (shot noise) and ``c`` fitted from the residuals (1 when the data are photons). The textbook
    ``s^2 (J^T J)^-1`` assumes equal variance in every pixel and understates the position's error
    about twofold at the paper's signal.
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

from ..config.parameters import spec_of
from ..errors import InputError
from .seed import default_initial

__all__ = ["STATUS_NAMES", "fit_rois", "fit_ragged", "model_image", "standard_errors"]

STATUS_NAMES = np.array(["converged", "max_iterations", "singular", "diverged"], dtype=object)
_ESTIMATORS = {"lsq": 0, "mle": 1, "wlsq": 2}
_PSFS = {"gaussian": 0, "integrated": 1}
_SQRT2 = math.sqrt(2.0)
_SQRT_PI = math.sqrt(math.pi)


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _profiles(n, centre, sigma, psf, e, de_dc, de_ds):
    """1-D factors of the separable model along one axis, and their derivatives."""
    _profiles_step(n, centre, sigma, psf, math.exp(-1.0 / (sigma * sigma)) if psf == 0 else 0.0, e, de_dc, de_ds)


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _profiles_step(n, centre, sigma, psf, step, e, de_dc, de_ds):
    """:func:`_profiles` given ``step = exp(-1 / sigma^2)`` (the Gaussian's; one exp serves both axes)."""
    if psf == 0:
        # exp(-d^2 / 2s^2) by recurrence outwards from the pixel nearest the centre: successive
        # ratios differ by the constant factor step = exp(-1 / s^2), and the first ratios
        # downwards and upwards multiply to step, so two exps an axis serve the whole row.
        inv2s2 = 1.0 / (2.0 * sigma * sigma)
        inv_s2 = 2.0 * inv2s2
        inv_s3 = inv_s2 / sigma
        start = min(max(int(round(centre)), 0), n - 1) if math.isfinite(centre) else 0
        d = start - centre
        v = math.exp(-d * d * inv2s2)
        e[start] = v
        up = v
        ratio_up = math.exp(-(2.0 * d + 1.0) * inv2s2)
        ratio = ratio_up
        for i in range(start + 1, n):
            up *= ratio
            ratio *= step
            e[i] = up
        down = v
        # exp((2d - 1) / 2s^2); by its own exp where the product underflowed (sigma < 0.04 px)
        ratio = step / ratio_up if ratio_up > 0.0 else math.exp((2.0 * d - 1.0) * inv2s2)
        for i in range(start - 1, -1, -1):
            down *= ratio
            ratio *= step
            e[i] = down
        for i in range(n):
            d = i - centre
            de_dc[i] = e[i] * d * inv_s2
            de_ds[i] = e[i] * d * d * inv_s3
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


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _psf_norm(sigma, psf):
    """Factor between the amplitude A and the model's peak, and its derivative in sigma:
    1 for the Gaussian, 2 pi sigma^2 for the pixel-integrated one (whose profiles integrate to 1)."""
    if psf == 0:
        return 1.0, 0.0
    return 2.0 * math.pi * sigma * sigma, 4.0 * math.pi * sigma


# Reassociation and contraction let LLVM vectorize the pixel sums; NaN/inf semantics are kept
# because the LM loop tests the objective for finiteness.
_FAST = {"nsz", "arcp", "contract", "reassoc"}


@numba.njit(nogil=True, cache=True, fastmath=_FAST, error_model="numpy")
def _accumulate(z, h, w, p, estimator, psf, ex, dex, dsx, ey, dey, dsy, jtj, jtr, grad):
    """Objective at ``p`` and, into jtj / jtr, its Gauss–Newton curvature and half gradient.

    Returns the objective (SSR, weighted SSR or Poisson deviance), or inf if undefined.
    The sums are kept in scalars (15 for the symmetric 5x5 curvature, 5 for the gradient) so
    that they stay in registers.
    """
    amplitude, sigma, x0, y0, offset = p[0], p[1], p[2], p[3], p[4]
    _profiles(w, x0, sigma, psf, ex, dex, dsx)
    _profiles(h, y0, sigma, psf, ey, dey, dsy)
    norm, dnorm = _psf_norm(sigma, psf)
    k = norm * amplitude
    s00 = s10 = s11 = s20 = s21 = s22 = s30 = s31 = s32 = s33 = 0.0
    s40 = s41 = s42 = s43 = s44 = 0.0
    r0 = r1 = r2 = r3 = r4 = 0.0
    objective = 0.0
    for i in range(h):
        eyi = ey[i]
        deyi = dey[i]
        dsyi = dsy[i]
        row = i * w
        for j in range(w):
            e = ex[j] * eyi
            mu = k * e + offset
            data = z[row + j]
            g0 = norm * e
            g1 = amplitude * (dsx[j] * eyi + ex[j] * dsyi)
            if psf != 0:
                g1 = dnorm * amplitude * e + norm * g1
            g2 = k * dex[j] * eyi
            g3 = k * ex[j] * deyi
            residual = data - mu
            if estimator == 0:
                weight = 1.0
                objective += residual * residual
            elif estimator == 2:
                weight = 1.0 / max(data, 1.0)
                objective += weight * residual * residual
            elif estimator == 3:  # the "meat" of the sandwich covariance: sum of mu g g^T
                weight = max(mu, 0.0)
            else:
                if mu <= 0.0:
                    return np.inf
                weight = 1.0 / mu
                if data > 0.0:
                    objective += 2.0 * (mu - data + data * math.log(data / mu))
                else:
                    objective += 2.0 * mu
            scaled = residual * weight
            r0 += g0 * scaled
            r1 += g1 * scaled
            r2 += g2 * scaled
            r3 += g3 * scaled
            r4 += scaled
            w0 = weight * g0
            w1 = weight * g1
            w2 = weight * g2
            w3 = weight * g3
            s00 += w0 * g0
            s10 += w1 * g0
            s11 += w1 * g1
            s20 += w2 * g0
            s21 += w2 * g1
            s22 += w2 * g2
            s30 += w3 * g0
            s31 += w3 * g1
            s32 += w3 * g2
            s33 += w3 * g3
            s40 += w0
            s41 += w1
            s42 += w2
            s43 += w3
            s44 += weight
    jtr[0] = r0
    jtr[1] = r1
    jtr[2] = r2
    jtr[3] = r3
    jtr[4] = r4
    jtj[0, 0] = s00
    jtj[1, 0] = jtj[0, 1] = s10
    jtj[1, 1] = s11
    jtj[2, 0] = jtj[0, 2] = s20
    jtj[2, 1] = jtj[1, 2] = s21
    jtj[2, 2] = s22
    jtj[3, 0] = jtj[0, 3] = s30
    jtj[3, 1] = jtj[1, 3] = s31
    jtj[3, 2] = jtj[2, 3] = s32
    jtj[3, 3] = s33
    jtj[4, 0] = jtj[0, 4] = s40
    jtj[4, 1] = jtj[1, 4] = s41
    jtj[4, 2] = jtj[2, 4] = s42
    jtj[4, 3] = jtj[3, 4] = s43
    jtj[4, 4] = s44
    return objective


# The five gradients of eq. (3) are sums of outer products u_j v_i of 1-D factors, with u one of
# X = (ex, dex, dsx, 1) along x and v one of Y = (ey, dey, dsy, 1) along y:
#   g_A = norm X0Y0;  g_sigma = alpha (X2Y0 + X0Y2) + beta X0Y0;  g_x0 = k X1Y0;  g_y0 = k X0Y1;
#   g_C = X3Y3,
# with k = alpha = norm A and beta = dnorm A (norm = 1, dnorm = 0 for the plain Gaussian). The
# inner product of X_a Y_b with X_c Y_d is gx[a, c] gy[b, d], from the Gram matrices of X and Y.


@numba.njit(nogil=True, cache=True, fastmath=_FAST, error_model="numpy")
def _gram(n, e, de, ds, out):
    """4x4 Gram matrix of the factors (e, de, ds, 1) of one axis."""
    g00 = g01 = g02 = g03 = g11 = g12 = g13 = g22 = g23 = 0.0
    for i in range(n):
        a, b, c = e[i], de[i], ds[i]
        g00 += a * a
        g01 += a * b
        g02 += a * c
        g03 += a
        g11 += b * b
        g12 += b * c
        g13 += b
        g22 += c * c
        g23 += c
    out[0, 0] = g00
    out[0, 1] = out[1, 0] = g01
    out[0, 2] = out[2, 0] = g02
    out[0, 3] = out[3, 0] = g03
    out[1, 1] = g11
    out[1, 2] = out[2, 1] = g12
    out[1, 3] = out[3, 1] = g13
    out[2, 2] = g22
    out[2, 3] = out[3, 2] = g23
    out[3, 3] = n


@numba.njit(nogil=True, cache=True, fastmath=_FAST, error_model="numpy")
def _centred(z, n, out):
    """The ``n`` pixels of ``z`` less their mean ``level``, into ``out``.

    Returns ``(level, sum (z - level)^2, sum (z - level))``: data units, squared data units and
    data units (the last zero but for rounding). The separable ``lsq`` sums take the data
    relative to their mean ``level`` so that the SSR is a difference of numbers of its own size
    rather than of sum z^2.
    """
    level = 0.0
    for i in range(n):
        level += z[i]
    level /= n
    sum_squares = 0.0
    total = 0.0
    for i in range(n):
        d = z[i] - level
        out[i] = d
        sum_squares += d * d
        total += d
    return level, sum_squares, total


@numba.njit(nogil=True, cache=True, fastmath=_FAST, error_model="numpy")
def _jtj_from_grams(gx, gy, norm, alpha, beta, k, jtj):
    """sum over the ROI of g g^T, g the five gradients (see above), from the axes' Gram matrices.

    With ``gx``, ``gy`` the plain Gram matrices this is J^T J; with Gram matrices weighted by the
    profiles (``gx[a, c] = sum ex X_a X_c``) it is sum e g g^T, e = ex ey the model's shape.
    """
    x00, x01, x02, x03 = gx[0, 0], gx[0, 1], gx[0, 2], gx[0, 3]
    x11, x12, x13, x22, x23, x33 = gx[1, 1], gx[1, 2], gx[1, 3], gx[2, 2], gx[2, 3], gx[3, 3]
    y00, y01, y02, y03 = gy[0, 0], gy[0, 1], gy[0, 2], gy[0, 3]
    y11, y12, y13, y22, y23, y33 = gy[1, 1], gy[1, 2], gy[1, 3], gy[2, 2], gy[2, 3], gy[3, 3]
    jtj[0, 0] = norm * norm * x00 * y00
    jtj[1, 0] = jtj[0, 1] = norm * (alpha * (x02 * y00 + x00 * y02) + beta * x00 * y00)
    jtj[1, 1] = (
        alpha * alpha * (x22 * y00 + 2.0 * x02 * y02 + x00 * y22)
        + 2.0 * alpha * beta * (x02 * y00 + x00 * y02)
        + beta * beta * x00 * y00
    )
    jtj[2, 0] = jtj[0, 2] = norm * k * x01 * y00
    jtj[2, 1] = jtj[1, 2] = k * (alpha * (x12 * y00 + x01 * y02) + beta * x01 * y00)
    jtj[2, 2] = k * k * x11 * y00
    jtj[3, 0] = jtj[0, 3] = norm * k * x00 * y01
    jtj[3, 1] = jtj[1, 3] = k * (alpha * (x02 * y01 + x00 * y12) + beta * x00 * y01)
    jtj[3, 2] = jtj[2, 3] = k * k * x01 * y01
    jtj[3, 3] = k * k * x00 * y11
    jtj[4, 0] = jtj[0, 4] = norm * x03 * y03
    jtj[4, 1] = jtj[1, 4] = alpha * (x23 * y03 + x03 * y23) + beta * x03 * y03
    jtj[4, 2] = jtj[2, 4] = k * x13 * y03
    jtj[4, 3] = jtj[3, 4] = k * x03 * y13
    jtj[4, 4] = x33 * y33


@numba.njit(nogil=True, cache=True, fastmath=_FAST, error_model="numpy")
def _weighted_gram(n, e, de, ds, out):
    """4x4 Gram matrix of the factors (e, de, ds, 1) of one axis weighted by ``e``."""
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    g03 = g13 = g23 = g33 = 0.0
    for i in range(n):
        a, b, c = e[i], de[i], ds[i]
        ea, eb, ec = a * a, a * b, a * c
        g00 += ea * a
        g01 += ea * b
        g02 += ea * c
        g11 += eb * b
        g12 += eb * c
        g22 += ec * c
        g03 += ea
        g13 += eb
        g23 += ec
        g33 += a
    out[0, 0] = g00
    out[0, 1] = out[1, 0] = g01
    out[0, 2] = out[2, 0] = g02
    out[0, 3] = out[3, 0] = g03
    out[1, 1] = g11
    out[1, 2] = out[2, 1] = g12
    out[1, 3] = out[3, 1] = g13
    out[2, 2] = g22
    out[2, 3] = out[3, 2] = g23
    out[3, 3] = g33


@numba.njit(nogil=True, cache=True, fastmath=_FAST, error_model="numpy")
def _accumulate_lsq(zc, h, w, p, psf, level, sum_squares, total, ex, dex, dsx, ey, dey, dsy, u, grams, jtj, jtr):
    """What :func:`_accumulate` gives for ``lsq``, from separable sums: the SSR, J^T J and J^T r.

    J^T J needs only the 1-D Gram matrices of the factors; the data enter through two
    contractions, ``u = ey^T D`` (along x) and ``D ex`` (along y), 2 multiply-adds a pixel, not
    ~45. ``zc`` are the data less their mean ``level`` (:func:`_centred`), with ``sum_squares``
    = sum zc^2 and ``total`` = sum zc; ``u`` is (>= w,) scratch.
    """
    amplitude, sigma, x0, y0 = p[0], p[1], p[2], p[3]
    offset = p[4] - level
    step = math.exp(-1.0 / (sigma * sigma)) if psf == 0 else 0.0
    _profiles_step(w, x0, sigma, psf, step, ex, dex, dsx)
    _profiles_step(h, y0, sigma, psf, step, ey, dey, dsy)
    norm, dnorm = _psf_norm(sigma, psf)
    k = norm * amplitude
    gx = grams[0]
    gy = grams[1]
    _gram(w, ex, dex, dsx, gx)
    _gram(h, ey, dey, dsy, gy)
    for j in range(w):
        u[j] = 0.0
    m01 = m02 = 0.0
    for i in range(h):
        eyi = ey[i]
        row = i * w
        v = 0.0
        for j in range(w):
            d = zc[row + j]
            u[j] += eyi * d
            v += ex[j] * d
        m01 += dey[i] * v
        m02 += dsy[i] * v
    m00 = m10 = m20 = 0.0
    for j in range(w):
        m00 += u[j] * ex[j]
        m10 += u[j] * dex[j]
        m20 += u[j] * dsx[j]
    m33 = total
    alpha = k
    beta = dnorm * amplitude
    _jtj_from_grams(gx, gy, norm, alpha, beta, k, jtj)
    x00, x01, x02, x03 = gx[0, 0], gx[0, 1], gx[0, 2], gx[0, 3]
    x13, x23 = gx[1, 3], gx[2, 3]
    y00, y01, y02, y03 = gy[0, 0], gy[0, 1], gy[0, 2], gy[0, 3]
    y13, y23 = gy[1, 3], gy[2, 3]
    # residual moments: sum X_a Y_b (z - mu), with mu - level = k X0Y0 + offset X3Y3
    q00 = m00 - k * x00 * y00 - offset * x03 * y03
    q20 = m20 - k * x02 * y00 - offset * x23 * y03
    q02 = m02 - k * x00 * y02 - offset * x03 * y23
    q10 = m10 - k * x01 * y00 - offset * x13 * y03
    q01 = m01 - k * x00 * y01 - offset * x03 * y13
    q33 = m33 - k * x03 * y03 - offset * h * w
    jtr[0] = norm * q00
    jtr[1] = alpha * (q20 + q02) + beta * q00
    jtr[2] = k * q10
    jtr[3] = k * q01
    jtr[4] = q33
    return (
        sum_squares
        - 2.0 * (k * m00 + offset * m33)
        + k * k * x00 * y00
        + 2.0 * k * offset * x03 * y03
        + offset * offset * h * w
    )


@numba.njit(nogil=True, cache=True, fastmath=_FAST, error_model="numpy")
def _meat_separable(h, w, p, psf, ex, dex, dsx, ey, dey, dsy, grams, meat, scratch):
    """The sandwich's meat ``sum max(mu, 0) g g^T`` at ``p`` from separable sums, into ``meat``.

    With ``mu = k e + C`` (e = ex ey, the model's shape) it is ``k sum e g g^T + C J^T J``: the
    first term from the axes' Gram matrices weighted by the profiles. That is the clipped sum
    only where no ``mu`` is negative, so False (``meat`` unset) unless ``A >= 0`` and ``C >= 0``.
    ``grams`` is (4, 4, 4) scratch, ``scratch`` (5, 5).
    """
    amplitude, sigma, offset = p[0], p[1], p[4]
    if not (amplitude >= 0.0 and offset >= 0.0):
        return False
    step = math.exp(-1.0 / (sigma * sigma)) if psf == 0 else 0.0
    _profiles_step(w, p[2], sigma, psf, step, ex, dex, dsx)
    _profiles_step(h, p[3], sigma, psf, step, ey, dey, dsy)
    norm, dnorm = _psf_norm(sigma, psf)
    k = norm * amplitude
    beta = dnorm * amplitude
    _gram(w, ex, dex, dsx, grams[0])
    _gram(h, ey, dey, dsy, grams[1])
    _weighted_gram(w, ex, dex, dsx, grams[2])
    _weighted_gram(h, ey, dey, dsy, grams[3])
    _jtj_from_grams(grams[0], grams[1], norm, k, beta, k, scratch)
    _jtj_from_grams(grams[2], grams[3], norm, k, beta, k, meat)
    for a in range(5):
        for b in range(5):
            meat[a, b] = k * meat[a, b] + offset * scratch[a, b]
    return True


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _cholesky(m, factor):
    """Lower Cholesky factor ``L`` of the 5x5 matrix ``m``; False if it is not positive definite.

    The diagonal of ``factor`` holds the reciprocals ``1 / L_ii``, so that the factorization and
    :func:`_substitute` multiply rather than divide (5 divisions a solve, not 25: a chain of
    long-latency operations on each LM trial).
    """
    for i in range(5):
        for j in range(i + 1):
            s = m[i, j]
            for k in range(j):
                s -= factor[i, k] * factor[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                factor[i, i] = 1.0 / math.sqrt(s)
            else:
                factor[i, j] = s * factor[j, j]
    return True


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _substitute(factor, rhs, out):
    """Solve ``L L^T out = rhs`` given the Cholesky factor ``L`` (reciprocal diagonal, :func:`_cholesky`)."""
    for i in range(5):
        s = rhs[i]
        for k in range(i):
            s -= factor[i, k] * out[k]
        out[i] = s * factor[i, i]
    for i in range(4, -1, -1):
        s = out[i]
        for k in range(i + 1, 5):
            s -= factor[k, i] * out[k]
        out[i] = s * factor[i, i]


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _cholesky_solve(m, rhs, out, factor):
    """Solve the 5x5 SPD system ``m out = rhs``; False if ``m`` is not positive definite."""
    if not _cholesky(m, factor):
        return False
    _substitute(factor, rhs, out)
    return True


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _invert_spd(m, inverse, factor, column, unit):
    if not _cholesky(m, factor):
        return False
    for c in range(5):
        for r in range(5):
            unit[r] = 1.0 if r == c else 0.0
        _substitute(factor, unit, column)
        for r in range(5):
            inverse[r, c] = column[r]
    return True


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _objective(z, zc, h, w, p, estimator, psf, level, sum_squares, total, profiles, grams, jtj, jtr, grad):
    """Objective, curvature and half gradient at ``p``: separable sums for ``lsq`` (from the
    centred data ``zc``, :func:`_centred`), else per pixel."""
    if estimator == 0:
        return _accumulate_lsq(
            zc,
            h,
            w,
            p,
            psf,
            level,
            sum_squares,
            total,
            profiles[0],
            profiles[1],
            profiles[2],
            profiles[3],
            profiles[4],
            profiles[5],
            profiles[6],
            grams,
            jtj,
            jtr,
        )
    return _accumulate(
        z,
        h,
        w,
        p,
        estimator,
        psf,
        profiles[0],
        profiles[1],
        profiles[2],
        profiles[3],
        profiles[4],
        profiles[5],
        jtj,
        jtr,
        grad,
    )


# The steps of _fit_one below are inlined into it by numba (inline="always"), before LLVM: called
# as functions, every array argument is reference-counted on each call (13 atomic increments an
# LM iteration for a trial-step function), and the kernel ran 7-16 % slower. None of them uses
# fastmath, so the inlining cannot change a result. The steps take the scratch views _fit_one
# makes once per fit rather than slicing their own, for the same reason; and the loop measures a
# step (predicted reduction, size) before taking it but tests convergence after the divergence
# check, as the single kernel did: testing before the step cost 2 % on 7 x 7 ROIs.


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _damp(jtj, lam, damped):
    """Marquardt's scaled damping: ``damped = J^T J + lam diag(J^T J)`` (5x5).

    A tiny 1e-300 on the diagonal keeps a zero curvature from giving a zero pivot exactly.
    """
    for a in range(5):
        for b in range(5):
            damped[a, b] = jtj[a, b]
        damped[a, a] = jtj[a, a] * (1.0 + lam) + 1e-300


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _trial_point(p, delta, trial):
    """``trial = p + delta``, with sigma halved instead where the step would make it <= 0.

    ``delta`` is then set to the step actually taken, ``trial - p``; all (5,).
    """
    for a in range(5):
        trial[a] = p[a] + delta[a]
    if not trial[1] > 0.0:
        trial[1] = 0.5 * p[1]
        for a in range(5):
            delta[a] = trial[a] - p[a]


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _predicted_reduction(jtj, jtr, delta):
    """Reduction of the objective the quadratic model predicts for the step ``delta``.

    ``delta . (2 J^T r - J^T J delta)`` with ``jtj`` (5, 5) and ``jtr`` (5,) at the point the
    step starts from; in the objective's units.
    """
    predicted = 0.0
    for a in range(5):
        quad = 0.0
        for b in range(5):
            quad += jtj[a, b] * delta[b]
        predicted += delta[a] * (2.0 * jtr[a] - quad)
    return predicted


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _small_step(delta, p, xtol):
    """MINPACK's ``xtol`` test: every parameter changes by ``|delta_a| <= xtol (|p_a| + xtol)``."""
    small = True
    for a in range(5):
        if abs(delta[a]) > xtol * (abs(p[a]) + xtol):
            small = False
    return small


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _converged(small_step, actual, predicted, previous, ftol):
    """MINPACK's termination test for an accepted step.

    True for a small step (:func:`_small_step`), or when both the actual reduction of the
    objective and the predicted one (:func:`_predicted_reduction`) are at most ``ftol`` times
    the objective before the step, ``previous`` (times 1 if that is not positive).
    """
    scale = previous if previous > 0.0 else 1.0
    return small_step or (actual <= ftol * scale and abs(predicted) <= ftol * scale)


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _take_step(p, trial, jtj, jtj_new, jtr, jtr_new):
    """Make the trial point current: ``p = trial``, ``jtj = jtj_new``, ``jtr = jtr_new``."""
    for a in range(5):
        p[a] = trial[a]
        jtr[a] = jtr_new[a]
        for b in range(5):
            jtj[a, b] = jtj_new[a, b]


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _diverged(p, h, w):
    """Whether ``p`` has left where a spot of an ``h x w`` ROI can be (NaN counts as left).

    Diverged means sigma outside ``(0, 10 max(h, w))`` px, or the centre ``(x0, y0)`` more
    than ``2 max(h, w)`` px from the ROI's centre along either axis.
    """
    size = max(h, w)
    return not (
        p[1] > 0.0
        and p[1] < 10.0 * size
        and abs(p[2] - 0.5 * (w - 1)) < 2.0 * size
        and abs(p[3] - 0.5 * (h - 1)) < 2.0 * size
    )


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _fill_nan(m):
    """Set every entry of the 5x5 matrix ``m`` to NaN."""
    for a in range(5):
        for b in range(5):
            m[a, b] = np.nan


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _sandwich(
    z, h, w, p, objective, psf, covariance, ex, dex, dsx, ey, dey, dsy, meat, product, out, jtr_scratch, grad, grams
):
    """The ``lsq`` covariance under shot noise, in place of ``covariance = (J^T J)^-1``.

    The pixel variance follows the model, ``c mu``, not a constant: the covariance is the
    sandwich ``c A^-1 (sum mu g g^T) A^-1`` with ``A^-1`` the given ``covariance`` and ``c =
    SSR / sum(mu) * n / (n - 5)`` fitted from the residuals (1 when the data are photons; NaN
    if ``n <= 5``). ``ex ... dsy`` are the profile scratch rows, (w,) and (h,); ``meat``,
    ``product`` and ``out`` (5, 5), ``jtr_scratch`` and ``grad`` (5,), ``grams`` (4, 4, 4) are
    scratch too. The meat ``sum mu g g^T`` comes from separable sums where no ``mu`` is negative
    (:func:`_meat_separable`), else pixel by pixel.
    """
    if not _meat_separable(h, w, p, psf, ex, dex, dsx, ey, dey, dsy, grams, meat, out):
        _accumulate(z, h, w, p, 3, psf, ex, dex, dsx, ey, dey, dsy, meat, jtr_scratch, grad)
    dof = h * w - 5
    total_mu = meat[4, 4]
    c = objective / total_mu * (h * w) / dof if (dof > 0 and total_mu > 0.0) else np.nan
    for a in range(5):  # product = covariance @ meat, then covariance = c product @ covariance
        for b in range(5):
            acc = 0.0
            for i in range(5):
                acc += covariance[a, i] * meat[i, b]
            product[a, b] = acc
    for a in range(5):
        for b in range(5):
            acc = 0.0
            for i in range(5):
                acc += product[a, i] * covariance[i, b]
            out[a, b] = c * acc
    for a in range(5):
        for b in range(5):
            covariance[a, b] = out[a, b]


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _covariance(
    z,
    h,
    w,
    p,
    objective,
    estimator,
    psf,
    jtj,
    covariance,
    ex,
    dex,
    dsx,
    ey,
    dey,
    dsy,
    meat,
    product,
    factor,
    jtr_scratch,
    grad,
    column,
    unit,
    grams,
):
    """Covariance of the fitted ``p`` into ``covariance`` (5, 5), squared parameter units.

    ``(J^T J)^-1`` from the curvature ``jtj`` at the optimum, then: for ``lsq`` the
    shot-noise sandwich (:func:`_sandwich`); for ``wlsq`` times ``chi2_red = objective /
    (n - 5)``; for ``mle`` as it is (the Cramér–Rao bound ``F^-1``). Returns False, with
    ``covariance`` all NaN, if ``jtj`` is not positive definite. ``ex ... dsy`` are the profile
    scratch rows, (w,) and (h,); ``meat``, ``product``, ``factor`` (5, 5) and ``jtr_scratch``,
    ``grad``, ``column``, ``unit`` (5,) and ``grams`` (4, 4, 4) are scratch.
    """
    if not _invert_spd(jtj, covariance, factor, column, unit):
        _fill_nan(covariance)
        return False
    if estimator == 2:
        dof = h * w - 5
        chi2_red = objective / dof if dof > 0 else np.nan
        for a in range(5):
            for b in range(5):
                covariance[a, b] *= chi2_red
    elif estimator == 0:
        _sandwich(
            z,
            h,
            w,
            p,
            objective,
            psf,
            covariance,
            ex,
            dex,
            dsx,
            ey,
            dey,
            dsy,
            meat,
            product,
            factor,
            jtr_scratch,
            grad,
            grams,
        )
    return True


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _fit_one(z, h, w, p, xtol, ftol, max_iter, estimator, psf, covariance, profiles, matrices, vectors, grams, centred):
    """Fit one ROI in place. Returns (objective, iterations, status code).

    Levenberg–Marquardt from the seed in ``p``: solve the damped system (:func:`_damp`) for a
    step to a trial point (:func:`_trial_point`), damping raised tenfold until the objective does
    not rise there and lowered tenfold after each accepted step. Stops when :func:`_converged`
    or when no damping up to 1e16 lowers the objective (status 0, converged), after
    ``max_iter`` steps (1), when no damping makes the system solvable (2, singular) or when
    :func:`_diverged` (3); then the covariance (:func:`_covariance`; NaN for status 2 and 3).
    ``z`` is the ROI row-major, (h * w,); ``p`` (5,) and ``covariance`` (5, 5) are written in
    place.

    ``profiles`` (7, >= max(h, w)), ``matrices`` (4, 5, 5), ``vectors`` (7, 5), ``grams``
    (4, 4, 4) and ``centred`` (>= h * w,) are scratch space, allocated once per thread rather than
    once per fit; ``centred`` receives the data less their mean for ``lsq`` (:func:`_centred`).
    """
    ex = profiles[0, :w]
    dex = profiles[1, :w]
    dsx = profiles[2, :w]
    ey = profiles[3, :h]
    dey = profiles[4, :h]
    dsy = profiles[5, :h]
    jtj = matrices[0]
    jtj_new = matrices[1]
    damped = matrices[2]
    factor = matrices[3]
    jtr = vectors[0]
    grad = vectors[1]
    jtr_new = vectors[2]
    delta = vectors[3]
    trial = vectors[4]
    column = vectors[5]
    unit = vectors[6]
    zc = centred[: h * w]
    level = sum_squares = total = 0.0
    if estimator == 0:
        level, sum_squares, total = _centred(z, h * w, zc)

    objective = _objective(z, zc, h, w, p, estimator, psf, level, sum_squares, total, profiles, grams, jtj, jtr, grad)
    if not math.isfinite(objective):
        return objective, 0, 3
    lam = 1e-3
    status = 1
    iterations = 0
    while iterations < max_iter:
        iterations += 1
        # damping raised tenfold until a step does not raise the objective
        accepted = False
        while not accepted:
            _damp(jtj, lam, damped)
            if not _cholesky_solve(damped, jtr, delta, factor):
                lam *= 10.0
                if lam > 1e16:
                    status = 2  # no damping makes the system positive definite
                    break
                continue
            _trial_point(p, delta, trial)
            new_objective = _objective(
                z, zc, h, w, trial, estimator, psf, level, sum_squares, total, profiles, grams, jtj_new, jtr_new, grad
            )
            if math.isfinite(new_objective) and new_objective <= objective:
                accepted = True
            else:
                lam *= 10.0
                if lam > 1e16:
                    status = 0  # no step lowers the objective: at its minimum to working precision
                    break
        if not accepted:
            break
        predicted = _predicted_reduction(jtj, jtr, delta)
        small_step = _small_step(delta, p, xtol)
        _take_step(p, trial, jtj, jtj_new, jtr, jtr_new)
        previous = objective
        objective = new_objective
        lam = max(lam * 0.1, 1e-12)
        if _diverged(p, h, w):
            status = 3
            break
        if _converged(small_step, previous - objective, predicted, previous, ftol):
            status = 0
            break
    if status == 3 or status == 2:
        _fill_nan(covariance)
        return objective, iterations, status
    if not _covariance(
        z,
        h,
        w,
        p,
        objective,
        estimator,
        psf,
        jtj,
        covariance,
        ex,
        dex,
        dsx,
        ey,
        dey,
        dsy,
        jtj_new,
        damped,
        factor,
        jtr_new,
        grad,
        column,
        unit,
        grams,
    ):
        return objective, iterations, 2
    return objective, iterations, status


@numba.njit(parallel=True, nogil=True, cache=True, error_model="numpy")
def _fit_batch(
    data,
    offsets,
    heights,
    widths,
    params,
    xtol,
    ftol,
    max_iter,
    estimator,
    psf,
    objective_out,
    iterations_out,
    status_out,
    covariance_out,
    ssr_out,
    n_threads,
):
    n = heights.shape[0]
    side = 1
    area = 1
    for k in range(n):
        side = max(side, heights[k], widths[k])
        area = max(area, heights[k] * widths[k])
    # 32 chunks a thread, handed out one at a time as threads free up (fit_ragged sets the
    # parallel chunk size to 1), so that a thread slowed by another process on its core does not
    # hold up the batch
    n_chunks = min(n, 32 * n_threads)
    for chunk in numba.prange(n_chunks):
        profiles = np.empty((7, side))
        matrices = np.zeros((4, 5, 5))
        vectors = np.empty((7, 5))
        grams = np.empty((4, 4, 4))
        centred = np.empty(area)
        for k in range(chunk * n // n_chunks, (chunk + 1) * n // n_chunks):
            z = data[offsets[k] : offsets[k + 1]]
            objective, iterations, status = _fit_one(
                z,
                heights[k],
                widths[k],
                params[k],
                xtol,
                ftol,
                max_iter,
                estimator,
                psf,
                covariance_out[k],
                profiles,
                matrices,
                vectors,
                grams,
                centred,
            )
            objective_out[k] = objective
            iterations_out[k] = iterations
            status_out[k] = status
            if estimator == 0:
                ssr_out[k] = objective
            else:
                ssr_out[k] = _accumulate(
                    z,
                    heights[k],
                    widths[k],
                    params[k],
                    0,
                    psf,
                    profiles[0],
                    profiles[1],
                    profiles[2],
                    profiles[3],
                    profiles[4],
                    profiles[5],
                    matrices[1],
                    vectors[2],
                    vectors[1],
                )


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
        ``params`` (n, 5), ``covariance`` (n, 5, 5), ``objective`` (n,), ``ssr`` (n,, the plain
        sum of squared residuals whatever the estimator), ``iterations`` (n,), ``status`` (n,)
        codes into :data:`STATUS_NAMES`.
    """
    estimator_code, psf_code = _codes(estimator, psf)
    n = len(heights)
    params = np.array(initial, dtype=np.float64, copy=True).reshape(n, 5)
    objective = np.empty(n)
    iterations = np.zeros(n, np.int64)
    status = np.zeros(n, np.int64)
    covariance = np.empty((n, 5, 5))
    ssr = np.empty(n)
    if n:
        previous_chunksize = numba.set_parallel_chunksize(1)  # dynamic scheduling of the chunks
        try:
            _fit_batch(
                np.ascontiguousarray(data, np.float64),
                np.asarray(offsets, np.int64),
                np.asarray(heights, np.int64),
                np.asarray(widths, np.int64),
                params,
                float(xtol),
                float(ftol),
                int(max_iterations),
                estimator_code,
                psf_code,
                objective,
                iterations,
                status,
                covariance,
                ssr,
                numba.get_num_threads(),
            )
        finally:
            numba.set_parallel_chunksize(previous_chunksize)
    return {
        "params": params,
        "covariance": covariance,
        "objective": objective,
        "iterations": iterations,
        "status": status,
        "ssr": ssr,
    }


def model_image(params, shape: tuple[int, int], psf: str = "gaussian") -> np.ndarray:
    """Eq. (3) (or its pixel-integrated form) evaluated on an ROI.

    Parameters
    ----------
    params : sequence
        ``(A, sigma, x0, y0, C)`` in ROI-local pixels.
    shape : (h, w)

    Returns
    -------
    ndarray, (h, w) float64
    """
    from scipy.special import erf

    amplitude, sigma, x0, y0, offset = (float(v) for v in params)
    h, w = shape
    if psf == "gaussian":
        ex = np.exp(-((np.arange(w) - x0) ** 2) / (2 * sigma**2))
        ey = np.exp(-((np.arange(h) - y0) ** 2) / (2 * sigma**2))
        return amplitude * np.outer(ey, ex) + offset
    _codes("lsq", psf)
    scale = 1.0 / (np.sqrt(2.0) * sigma)
    ex = 0.5 * (erf((np.arange(w) - x0 + 0.5) * scale) - erf((np.arange(w) - x0 - 0.5) * scale))
    ey = 0.5 * (erf((np.arange(h) - y0 + 0.5) * scale) - erf((np.arange(h) - y0 - 0.5) * scale))
    return 2 * np.pi * sigma**2 * amplitude * np.outer(ey, ex) + offset


def _real_array(name: str, value) -> np.ndarray:
    """``value`` as float64, refused if it is not real numbers (complex, text, bool, objects)."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} is not an array of numbers; give real pixel values") from None
    if array.dtype.kind not in "iuf":
        what = {"c": "complex", "b": "boolean", "U": "text", "S": "bytes"}.get(array.dtype.kind, str(array.dtype))
        hint = " (a complex image's magnitude or real part, as you mean it)" if array.dtype.kind == "c" else ""
        raise InputError(f"{name} holds {what} values ({array.dtype}); give real numbers{hint}")
    return array.astype(np.float64, copy=False)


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

    Raises
    ------
    InputError
        For ROIs that are not real numbers (complex data is refused, not cut to its real part),
        of the wrong shape, or options outside the ranges of :class:`~napari_mems_kin.Parameters`.
    """
    for name, value in (
        ("estimator", estimator),
        ("psf", psf),
        ("xtol", xtol),
        ("ftol", ftol),
        ("max_iterations", max_iterations),
    ):
        spec_of(name).check(name, value)  # the parameter model's checks: finite, in range, typed
    stack = _real_array("rois", rois)
    if stack.ndim == 2:
        stack = stack[None]
    if stack.ndim != 3:
        raise InputError(f"rois has shape {stack.shape}; give an array of shape (n, h, w)")
    n, h, w = stack.shape
    if h * w <= 5:
        raise InputError(f"ROIs of {h} x {w} pixels cannot constrain 5 parameters; use larger ROIs")
    if initial is None:
        initial = default_initial(stack) if n else np.zeros((0, 5))
    initial = _real_array("initial", initial)
    if not np.isfinite(initial).all():
        raise InputError("initial holds NaN or infinite values; give finite starting (A, sigma, x0, y0, C)")
    if initial.shape != (n, 5):
        raise InputError(f"initial has shape {initial.shape}; give (n, 5) = ({n}, 5) values (A, sigma, x0, y0, C)")
    result = fit_ragged(
        stack.reshape(-1),
        np.arange(n + 1, dtype=np.int64) * h * w,
        np.full(n, h, np.int64),
        np.full(n, w, np.int64),
        initial,
        estimator,
        psf,
        xtol,
        ftol,
        max_iterations,
    )
    return _result_table(result)


def standard_errors(covariance: np.ndarray) -> np.ndarray:
    """Standard errors of fitted parameters: the square roots of the covariances' diagonals.

    Parameters
    ----------
    covariance : ndarray, (n, 5, 5) float64
        One covariance a fit (as :func:`fit_ragged` gives), of ``(A, sigma, x0, y0, C)``:
        squared data units, px^2 and their products.

    Returns
    -------
    ndarray, (n, 5) float64
        Standard errors of ``(A, sigma, x0, y0, C)``: data units, px, px, px, data units. A
        negative variance (round-off) gives 0; NaN (a failed fit) stays NaN.
    """
    return np.sqrt(np.clip(np.diagonal(covariance, axis1=1, axis2=2), 0, None))


def _result_table(result: dict[str, np.ndarray]) -> pd.DataFrame:
    params = result["params"]
    se = standard_errors(result["covariance"])
    return pd.DataFrame(
        {
            "x_px": params[:, 2],
            "y_px": params[:, 3],
            "amplitude": params[:, 0],
            "sigma_px": params[:, 1],
            "offset": params[:, 4],
            "ssr": result["ssr"],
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
