"""Eq. (1) and (2) of the paper, Mortensen's form, against the paper's printed numbers."""

import math

import numpy as np
import pytest

from napari_mems_kin import displacement_precision, localization_precision

PAPER = dict(sigma_nm=160.0, pixel_nm=46.82, photons=257000.0, background_photons=15.0)


def test_paper_numbers():
    assert round(localization_precision(**PAPER), 2) == 0.42
    assert round(localization_precision(**PAPER, n_particles=10), 2) == 0.13
    assert round(displacement_precision(**PAPER, n_particles=10), 2) == 0.19
    # the paper rounds the centroid first: 0.13 * sqrt(2) = 0.18
    assert round(0.13 * math.sqrt(2), 2) == 0.18


def test_mortensen_form_and_the_printed_form_agree_for_the_paper():
    s2 = PAPER["sigma_nm"] ** 2 + PAPER["pixel_nm"] ** 2 / 12
    n, b2, a = PAPER["photons"], PAPER["background_photons"], PAPER["pixel_nm"]
    printed = math.sqrt(16 * s2 / (9 * n) + 8 * math.pi * b2 * s2 / (a**2 * n**2))
    assert round(printed, 2) == round(localization_precision(**PAPER), 2) == 0.42


def test_mle_bound_is_below_lsq_and_tends_to_s2_over_n_without_background():
    lsq = localization_precision(**PAPER)
    mle = localization_precision(**PAPER, estimator="mle")
    assert mle < lsq
    no_background = dict(PAPER, background_photons=0.0)
    s2 = PAPER["sigma_nm"] ** 2 + PAPER["pixel_nm"] ** 2 / 12
    assert localization_precision(**no_background, estimator="mle") == pytest.approx(math.sqrt(s2 / PAPER["photons"]))


def test_broadcasts_over_arrays():
    values = localization_precision(160.0, 46.82, np.array([1e3, 1e4, 1e5]), 15.0)
    assert values.shape == (3,) and np.all(np.diff(values) < 0)
