"""Uncertainties and statistics: the paper's numbers, and comparing two devices."""

import math

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin.budget import Component, gum_budget
from napari_mems_kin.cli import main
from napari_mems_kin.hac import mean_estimate, ratio_estimate
from napari_mems_kin.uncertainty import compare_devices, uncertainty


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
    budget = gum_budget("mean step size", 47.3, "nm", [
        Component("rest-pair scatter", "A", 0.06, "nm", dof=500),
        Component("step-to-step variability", "A", 1.0, "nm", dof=80),
        Component("pixel size", "B", 0.20, "nm", 47.3 / 46.82, "nm/nm"),
    ])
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
