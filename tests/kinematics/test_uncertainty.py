"""Uncertainties and statistics: the paper's numbers, and comparing two devices."""

import math

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin.cli import main
from napari_mems_kin.kinematics.budget import Component, gum_budget
from napari_mems_kin.kinematics.compare import compare_devices
from napari_mems_kin.kinematics.hac import mean_estimate, ratio_estimate
from napari_mems_kin.kinematics.uncertainties import uncertainty, uncertainty_budget


def test_paper_uncertainty_numbers():
    displacement, rotation = uncertainty(0.91, 0.94, 70.7)
    assert displacement == pytest.approx(1.85, abs=0.005)
    assert rotation == pytest.approx(100.0, abs=0.05)


def test_compare_command_refuses_what_is_not_a_steps_table(tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "steps.csv").write_text("")
    (tmp_path / "b" / "steps.csv").write_text("x,y\n1,2\n")
    for folders in (["a", "b"], ["b", "b"]):
        assert main(["compare", *(str(tmp_path / f) for f in folders)]) == 2
        assert capsys.readouterr().err.count("\n") == 1
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--first-n", "0"]) == 2


def test_budget_arithmetic_against_a_hand_worked_example():
    """Mean step 47.3 nm; pixel 46.82 +- 0.20 nm (Type B); rest-pair scatter 0.06 nm (500 dof)
    and step-to-step variability 1.0 nm (80 dof), Type A. By hand: c_pixel = 47.3 / 46.82 =
    1.01025 nm/nm, its contribution 0.20205 nm; u_c = sqrt(0.06^2 + 1.0^2 + 0.20205^2) = 1.02197
    nm; nu_eff = 1.02197^4 / (0.06^4 / 500 + 1.0^4 / 80) = 87.27; k = t_0.975(87.27) = 1.9875;
    U = 2.0312 nm."""
    budget = gum_budget(
        "mean step size",
        47.3,
        "nm",
        [
            Component("rest-pair scatter", "A", 0.06, "nm", dof=500),
            Component("step-to-step variability", "A", 1.0, "nm", dof=80),
            Component("pixel size", "B", 0.20, "nm", 47.3 / 46.82, "nm/nm"),
        ],
    )
    pixel = budget["components"][2]
    assert pixel["sensitivity_coefficient"] == pytest.approx(1.01025, abs=1e-5)
    assert pixel["contribution"] == pytest.approx(0.20205, abs=1e-5)
    assert budget["combined_standard_uncertainty"] == pytest.approx(1.02197, abs=1e-5)
    assert budget["effective_dof"] == pytest.approx(87.27, abs=0.01)
    assert budget["coverage_factor"] == pytest.approx(1.9875, abs=1e-4)
    assert budget["expanded_uncertainty"] == pytest.approx(2.0312, abs=1e-4)
    assert budget["coverage_probability"] == 0.95
    exact = gum_budget("x", 1.0, "nm", [Component("pixel size", "B", 0.1, "nm")])
    assert math.isinf(exact["effective_dof"]) and exact["coverage_factor"] == pytest.approx(1.95996, abs=1e-5)


def test_hac_standard_error_of_an_ar1_mean():
    """The long-run variance of AR(1) of coefficient phi is var (1 + phi) / (1 - phi): for 0.7 the
    naive standard error is 2.4 times too small; HAC finds the right one, and the naive one for
    independent terms."""
    rng = np.random.default_rng(7)
    n, phi = 4000, 0.7
    shocks = rng.normal(size=n)
    series = np.empty(n)
    series[0] = shocks[0]
    for i in range(1, n):
        series[i] = phi * series[i - 1] + math.sqrt(1 - phi**2) * shocks[i]
    estimate = mean_estimate(series)
    assert estimate.se == pytest.approx(math.sqrt((1 + phi) / (1 - phi) / n), rel=0.15)
    assert estimate.se / estimate.naive_se == pytest.approx(math.sqrt((1 + phi) / (1 - phi)), rel=0.15)
    assert estimate.n_effective == pytest.approx(n * (1 - phi) / (1 + phi), rel=0.3)
    independent = mean_estimate(shocks)
    assert independent.se == pytest.approx(independent.naive_se, rel=0.1)
    ratio = ratio_estimate(2.0 * np.ones(10), np.ones(10))
    assert ratio.value == 2.0 and ratio.se == 0.0


def test_compare_reports_the_difference_its_uncertainty_and_welch_labelled():
    rng = np.random.default_rng(3)
    steps = [pd.DataFrame({"kind": "step", "distance_nm": rng.normal(mean, 10.0, 200)}) for mean in (47.0, 40.0)]
    result = compare_devices(*steps)
    assert result["difference_nm"] == pytest.approx(result["mean_a_nm"] - result["mean_b_nm"])
    assert result["difference_se_nm"] == pytest.approx(math.hypot(result["mean_a_se_nm"], result["mean_b_se_nm"]))
    assert result["p_value"] < 1e-5 and result["welch_p_value"] < 1e-5
    assert "independent" in result["welch_assumes"] and "HAC" in result["method"]
    assert 100 < result["n_effective_a"] < 300


def test_the_budgets_are_assembled_as_worked_by_hand():
    """Four steps of 40, 50, 45, 45 nm (a path of 180 nm = 1.8e-4 mm), pixel 46.82 +- 0.2 nm.
    Mean step 45 nm, HAC SE 2.0 nm (n_eff 4); one step's distance uncertainty 1.2 nm (100 rest
    dof): the noise in the mean is 1.2 / sqrt(4) = 0.6 nm, the variability sqrt(2.0^2 - 0.6^2) =
    1.9079 nm, the pixel's c = 45 / 46.82 = 0.96113, contribution 0.19223 nm; u_c =
    sqrt(2.0^2 + 0.19223^2) = 2.0092 nm, nu_eff = 2.0092^4 / (0.6^4 / 100 + 1.9079^4 / 3) = 3.689.
    Curvature -2.0 rad/mm, SE 0.5 (n_eff 3); rotation per step 20 urad: noise 20e-6 sqrt(4) /
    1.8e-4 = 0.2222 rad/mm, variability 0.4479; pixel c = 2.0 / 46.82 = 0.042717 rad/mm per nm;
    u_c = 0.50007. One step: sqrt(1.2^2 + 0.19223^2) = 1.2153 nm."""
    steps = pd.DataFrame({"kind": ["rest", "step"] * 4, "distance_nm": [0.5, 40, 0.5, 50, 0.5, 45, 0.5, 45]})
    summary = {
        "step_mean_nm": 45.0,
        "step_mean_se_nm": 2.0,
        "step_n_effective": 4.0,
        "rest_dof": 100,
        "step_distance_uncertainty_nm": 1.2,
        "curvature_rad_per_mm": -2.0,
        "curvature_se_rad_per_mm": 0.5,
        "curvature_n_effective": 3.0,
        "rotation_uncertainty_urad": 20.0,
    }
    budgets = uncertainty_budget(summary, steps, 46.82, 0.2)
    mean = budgets["step_mean"]
    noise, variability, pixel, direction = mean["components"]
    assert math.isnan(direction["standard_uncertainty"])  # no across-path SD given: left out
    assert noise["standard_uncertainty"] == pytest.approx(0.6) and noise["dof"] == 100
    assert variability["standard_uncertainty"] == pytest.approx(1.90788, abs=1e-5) and variability["dof"] == 3
    assert pixel["sensitivity_coefficient"] == pytest.approx(0.96113, abs=1e-5)
    assert pixel["contribution"] == pytest.approx(0.19223, abs=1e-5)
    assert mean["combined_standard_uncertainty"] == pytest.approx(2.00922, abs=1e-5)
    assert mean["effective_dof"] == pytest.approx(3.689, abs=1e-3)
    kappa = budgets["curvature"]
    noise, variability, pixel = kappa["components"]
    assert noise["standard_uncertainty"] == pytest.approx(0.22222, abs=1e-5)
    assert variability["standard_uncertainty"] == pytest.approx(0.44790, abs=1e-5)
    assert pixel["sensitivity_coefficient"] == pytest.approx(0.042717, abs=1e-6)
    assert kappa["combined_standard_uncertainty"] == pytest.approx(0.50007, abs=1e-5)
    assert budgets["step_distance"]["combined_standard_uncertainty"] == pytest.approx(1.21530, abs=1e-5)
    # without the mean's own scatter (one step) there is no combined uncertainty to claim
    lone = uncertainty_budget(
        {**summary, "step_mean_se_nm": float("nan"), "step_n_effective": float("nan")}, steps, 46.82, 0.2
    )
    assert math.isnan(lone["step_mean"]["combined_standard_uncertainty"])
    # the direction of travel: 0.9 nm across per frame, 2 frames a position, S_jj = 484, 45 nm steps
    along = uncertainty_budget({**summary, "sigma_across_nm": 0.9}, steps, 46.82, 0.2)["step_mean"]["components"][3]
    assert along["standard_uncertainty"] == pytest.approx(0.81 / 2 / 484 / (2 * 45))


def test_hac_never_claims_more_independent_steps_than_it_has():
    short = mean_estimate(np.array([47.0, 48.0, 50.0, 44.0]))
    assert short.n_effective <= 4 and short.se >= short.naive_se
    two = mean_estimate(np.array([46.0, 48.0]))
    assert two.se == pytest.approx(two.naive_se)


def _ar_order_by_solves(e: np.ndarray) -> int:
    """The AR order by AIC as it was chosen before one QR gave all orders: a solve per order."""
    n = len(e)
    highest = int(max(1, min(round(12 * (n / 100) ** 0.25), n // 4)))
    target = e[highest:]
    lagged = np.column_stack([e[highest - k : n - k] for k in range(1, highest + 1)])
    best, best_order = np.inf, 0
    for order in range(highest + 1):
        residuals = target
        if order:
            coefficients, *_ = np.linalg.lstsq(lagged[:, :order], target, rcond=None)
            residuals = target - lagged[:, :order] @ coefficients
        squares = float(residuals @ residuals) / len(target)
        if squares <= 0:
            return order
        criterion = len(target) * math.log(squares) + 2 * (order + 1)
        if criterion < best:
            best, best_order = criterion, order
    return best_order


def test_the_ar_order_from_one_qr_is_the_order_of_a_solve_per_order():
    from napari_mems_kin.kinematics.hac import _ar_order

    rng = np.random.default_rng(0)
    for trial in range(240):
        n = int(rng.choice([8, 12, 30, 100, 400, 2000]))
        x = rng.normal(size=n)
        kind = trial % 6
        if kind == 1:  # persistent
            for i in range(1, n):
                x[i] += 0.7 * x[i - 1]
        elif kind == 2:  # a walk
            x = np.cumsum(x)
        elif kind == 3:  # nearly periodic
            x = np.sin(np.arange(n) * 0.3) + 0.01 * x
        elif kind == 4:  # exactly periodic: the lagged matrix has rank 2
            x = np.sin(np.arange(n) * 0.3)
        elif kind == 5 and trial % 12 == 5:  # constant
            x = np.zeros(n)
        x = x - x.mean()
        assert _ar_order(x) == _ar_order_by_solves(x), (trial, n, kind)
