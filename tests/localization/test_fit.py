"""The fit engine against the literal method (scipy LM on eq. 3) and the precision limit."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from napari_mems_kin import InputError, fit_rois, localization_precision, simulate
from napari_mems_kin.localization.seed import default_initial

QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, n_transients=0)


def spots(n_positions=6, box=15, **overrides):
    stack, truth = simulate("paper", n_positions=n_positions, seed=4, **{**QUIET, **overrides})
    half = box // 2
    out, true_xy = [], []
    for row in truth.particles.itertuples():
        cx, cy = int(round(row.x_px)), int(round(row.y_px))
        out.append(stack[row.frame, cy - half : cy + half + 1, cx - half : cx + half + 1])
        true_xy.append((row.x_px - cx + half, row.y_px - cy + half))
    return np.asarray(out, np.float64), np.asarray(true_xy), truth


def test_agrees_with_scipy_least_squares_lm_to_1e_4_px():
    rois, _, _ = spots()
    initial = default_initial(rois)
    ours = fit_rois(rois, initial)
    ys, xs = np.mgrid[0:15, 0:15].astype(float)

    def residual(p, z):
        a, s, x0, y0, c = p
        return (a * np.exp(-((xs - x0) ** 2 + (ys - y0) ** 2) / (2 * s * s)) + c - z).ravel()

    reference = np.array(
        [
            least_squares(residual, initial[i], args=(rois[i],), method="lm", xtol=1e-6, ftol=1e-6).x
            for i in range(len(rois))
        ]
    )
    assert (ours["status"] == "converged").all()
    np.testing.assert_allclose(ours[["x_px", "y_px"]].to_numpy(), reference[:, 2:4], atol=1e-4)
    np.testing.assert_allclose(ours["sigma_px"], reference[:, 1], rtol=1e-4)
    # eq. (4) lands within a pixel of the optimum ("generally", the paper says: the brightest
    # pixel can be one further out when shot noise tops it up)
    seed_error = np.abs(initial[:, 2:4] - ours[["x_px", "y_px"]].to_numpy()).max(axis=1)
    assert np.mean(seed_error <= 1.0) >= 0.95 and seed_error.max() < 1.5
    # reported SSR is the sum of squared residuals at the optimum
    ssr = np.array([(residual(reference[i], rois[i]) ** 2).sum() for i in range(len(rois))])
    np.testing.assert_allclose(ours["ssr"], ssr, rtol=1e-6)


@pytest.mark.parametrize(
    "estimator, psf",
    [("lsq", "gaussian"), ("lsq", "integrated"), ("wlsq", "gaussian"), ("mle", "gaussian"), ("mle", "integrated")],
)
def test_estimators_are_unbiased_and_at_their_limit(estimator, psf):
    rois, true_xy, truth = spots(n_positions=15, box=25)
    fitted = fit_rois(rois, estimator=estimator, psf=psf)
    assert (fitted["status"] == "converged").all()
    a = truth.parameters.pixel_size_nm
    error_nm = (fitted[["x_px", "y_px"]].to_numpy() - true_xy) * a
    limit = localization_precision(160.0, a, 257000.0, 15.0, estimator="mle" if estimator != "lsq" else "lsq")
    # 300 fits: the SD itself is known to ~4 % per axis; both axes pooled
    assert np.std(error_nm) == pytest.approx(limit, rel=0.12)
    assert np.abs(error_nm.mean(axis=0)).max() < 0.1
    # the standard errors the fit reports match the scatter
    assert fitted["x_se_px"].mean() * a == pytest.approx(np.std(error_nm), rel=0.15)
    photons = 2 * np.pi * fitted["amplitude"] * fitted["sigma_px"] ** 2
    assert photons.mean() == pytest.approx(257000, rel=0.02)


def test_bad_shapes_are_clear_errors():
    with pytest.raises(InputError, match=r"\(n, h, w\)"):
        fit_rois(np.zeros((2, 3, 4, 5)))
    with pytest.raises(InputError, match="cannot constrain"):
        fit_rois(np.zeros((3, 2, 2)))
    with pytest.raises(InputError, match="initial has shape"):
        fit_rois(np.ones((2, 7, 7)), initial=np.ones((3, 5)))
    with pytest.raises(InputError, match="estimator"):
        fit_rois(np.ones((1, 7, 7)), estimator="magic")


def test_flat_roi_is_reported_not_raised():
    result = fit_rois(np.full((2, 7, 7), 5.0))
    assert len(result) == 2
    assert set(result["status"]) <= {"singular", "diverged", "converged", "max_iterations"}
    assert fit_rois(np.zeros((0, 7, 7))).empty


@pytest.mark.parametrize("psf", [0, 1])
def test_separable_lsq_sums_equal_the_per_pixel_sums(psf):
    """The lsq path's SSR, J^T J and J^T r (from 1-D Gram matrices) equal the pixel-by-pixel sums."""
    from napari_mems_kin.localization import fit as engine

    rng = np.random.default_rng(psf)
    for h, w in [(7, 7), (15, 15), (9, 13), (3, 40)]:
        z = rng.poisson(20 + 500 * rng.random((h, w))).astype(float).ravel()
        p = np.array([300.0, 1.0 + 3 * rng.random(), rng.uniform(0, w - 1), rng.uniform(0, h - 1), 15.0])
        side = max(h, w)
        profiles, jtj, jtr = np.empty((6, side)), np.empty((5, 5)), np.empty(5)
        reference = engine._accumulate(z, h, w, p, 0, psf, *profiles, jtj, jtr, np.empty(5))
        jtj_ref, jtr_ref = jtj.copy(), jtr.copy()
        centred = np.empty(h * w)
        level, sum_squares, total = engine._centred(z, h * w, centred)
        np.testing.assert_allclose(centred, z - z.mean(), atol=1e-12 * z.max())
        ssr = engine._accumulate_lsq(
            centred, h, w, p, psf, level, sum_squares, total, *profiles, np.empty(side), np.empty((2, 4, 4)), jtj, jtr
        )
        assert ssr == pytest.approx(reference, rel=1e-10)
        np.testing.assert_allclose(jtj, jtj_ref, rtol=1e-10, atol=1e-12 * np.abs(jtj_ref).max())
        np.testing.assert_allclose(jtr, jtr_ref, rtol=1e-8, atol=1e-10 * np.abs(jtr_ref).max())


@pytest.mark.parametrize("psf", [0, 1])
def test_separable_meat_equals_the_per_pixel_sum(psf):
    """The sandwich's meat sum mu g g^T from weighted Gram matrices equals the pixel-by-pixel sum."""
    from napari_mems_kin.localization import fit as engine

    rng = np.random.default_rng(10 + psf)
    for h, w in [(7, 7), (15, 15), (9, 13), (3, 40)]:
        z = np.zeros(h * w)
        p = np.array([300.0, 1.0 + 3 * rng.random(), rng.uniform(0, w - 1), rng.uniform(0, h - 1), 15.0])
        side = max(h, w)
        profiles, meat_ref, meat = np.empty((6, side)), np.empty((5, 5)), np.empty((5, 5))
        engine._accumulate(z, h, w, p, 3, psf, *profiles, meat_ref, np.empty(5), np.empty(5))
        assert engine._meat_separable(h, w, p, psf, *profiles, np.empty((4, 4, 4)), meat, np.empty((5, 5)))
        np.testing.assert_allclose(meat, meat_ref, rtol=1e-10, atol=1e-12 * np.abs(meat_ref).max())
        p[4] = -1.0  # a negative offset may make mu < 0: the clipped sum is left to the pixel loop
        assert not engine._meat_separable(h, w, p, psf, *profiles, np.empty((4, 4, 4)), meat, np.empty((5, 5)))


def test_gaussian_profile_recurrence_matches_exp():
    from napari_mems_kin.localization import fit as engine

    for n, centre, sigma in [(7, 3.2, 1.0), (60, 30.3, 1.0), (60, -5.0, 2.0), (25, 40.0, 0.7), (15, 7.1, 3.4)]:
        e, de_dc, de_ds = np.empty(n), np.empty(n), np.empty(n)
        engine._profiles(n, centre, sigma, 0, e, de_dc, de_ds)
        d = np.arange(n) - centre
        exact = np.exp(-(d**2) / (2 * sigma**2))
        np.testing.assert_allclose(e, exact, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(de_dc, exact * d / sigma**2, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(de_ds, exact * d**2 / sigma**3, rtol=1e-12, atol=1e-300)


def test_standard_errors_are_the_roots_of_the_covariance_diagonal():
    from napari_mems_kin.localization.fit import fit_ragged, standard_errors

    covariance = np.zeros((3, 5, 5))
    covariance[0] = np.diag([4.0, 1.0, 0.25, 9.0, 16.0])
    covariance[1, 2, 2] = -1e-20  # round-off below zero
    covariance[2] = np.nan  # a failed fit
    se = standard_errors(covariance)
    assert se.shape == (3, 5)
    np.testing.assert_array_equal(se[0], [2.0, 1.0, 0.5, 3.0, 4.0])
    assert se[1, 2] == 0.0
    assert np.isnan(se[2]).all()
    rois, _, _ = spots(n_positions=2)
    n, h, w = rois.shape
    result = fit_ragged(rois.reshape(-1), np.arange(n + 1) * h * w, np.full(n, h), np.full(n, w), default_initial(rois))
    table = fit_rois(rois)
    np.testing.assert_array_equal(
        table[["amplitude_se", "sigma_se_px", "x_se_px", "y_se_px", "offset_se"]], standard_errors(result["covariance"])
    )


@pytest.mark.parametrize("psf", ["gaussian", "integrated"])
def test_model_image_is_what_the_fit_minimised(psf):
    from napari_mems_kin.localization.fit import model_image

    rois, _, _ = spots(n_positions=2)
    fitted = fit_rois(rois[:3], psf=psf)
    for roi, row in zip(rois[:3], fitted.itertuples()):
        model = model_image((row.amplitude, row.sigma_px, row.x_px, row.y_px, row.offset), roi.shape, psf)
        assert ((roi - model) ** 2).sum() == pytest.approx(row.ssr, rel=1e-9)
