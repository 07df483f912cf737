"""Uncertainty budgets in the form of the GUM (JCGM 100:2008).

A budget lists, for one measurand, each input's standard uncertainty ``u(x_i)``, its type (A:
evaluated statistically from the data; B: from other knowledge, such as a calibration
certificate), its sensitivity coefficient ``c_i = dy/dx_i``, its contribution ``|c_i| u(x_i)``
and its degrees of freedom ``nu_i``; then the combined standard uncertainty
``u_c = sqrt(sum (c_i u(x_i))^2)`` (uncorrelated inputs, GUM 5.1.2), the effective degrees of
freedom by the Welch-Satterthwaite formula ``nu_eff = u_c^4 / sum (c_i u(x_i))^4 / nu_i``
(GUM G.4.1), the coverage factor ``k = t_0.975(nu_eff)`` and the expanded uncertainty
``U = k u_c`` for a coverage probability of 95 % (GUM 6.2, G.3).

Infinite degrees of freedom (an input known exactly, the usual assumption for a Type B
component without stated reliability) are ``inf`` here and ``null`` in JSON.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pandas as pd
from scipy import stats

__all__ = ["COVERAGE_PROBABILITY", "Component", "budget_table", "gum_budget"]

COVERAGE_PROBABILITY = 0.95


@dataclass(frozen=True)
class Component:
    """One input of a budget.

    Attributes
    ----------
    quantity : str
        What the input is (``"pixel size"``, ``"rest-pair scatter"``, ...).
    type : str
        ``"A"`` or ``"B"``.
    standard_uncertainty : float
        ``u(x_i)``, in ``unit``.
    unit : str
        The input's unit.
    sensitivity : float
        ``c_i = dy/dx_i``, in ``sensitivity_unit`` (1 when the input is in the measurand's unit).
    sensitivity_unit : str
    dof : float
        Degrees of freedom of ``u(x_i)`` (``inf`` when exactly known).
    note : str
        How it was evaluated.
    required : bool
        Whether the budget cannot be combined without it; False for a component whose share is
        otherwise held by another (a noise that the step-to-step scatter also contains).
    """

    quantity: str
    type: str
    standard_uncertainty: float
    unit: str
    sensitivity: float = 1.0
    sensitivity_unit: str = "1"
    dof: float = math.inf
    note: str = ""
    required: bool = True

    @property
    def contribution(self) -> float:
        """``|c_i| u(x_i)``, in the measurand's unit."""
        return abs(self.sensitivity) * self.standard_uncertainty


def _welch_satterthwaite(contributions: list[float], dofs: list[float]) -> float:
    """Effective degrees of freedom of the combination (``inf`` when every input is exact)."""
    combined4 = sum(c**2 for c in contributions) ** 2
    if combined4 == 0 or any(math.isnan(nu) for c, nu in zip(contributions, dofs) if c > 0):
        return math.nan  # a contribution whose reliability is unknown
    denominator = sum(c**4 / nu for c, nu in zip(contributions, dofs) if math.isfinite(nu) and nu > 0)
    return combined4 / denominator if denominator > 0 else math.inf


def gum_budget(measurand: str, value: float, unit: str, components: list[Component]) -> dict:
    """The budget of one measurand as a JSON-ready dict.

    A component whose standard uncertainty is not finite is listed with a note; if it is
    ``required`` the combined uncertainty is NaN (a budget missing its main term must not look
    complete), otherwise it is left out of the combination.

    Returns
    -------
    dict
        ``measurand, value, unit, components`` (each: ``quantity, type, standard_uncertainty,
        unit, sensitivity_coefficient, sensitivity_unit, contribution, dof, note``),
        ``combined_standard_uncertainty, effective_dof, coverage_factor,
        coverage_probability, expanded_uncertainty``.
    """
    usable = [c for c in components if math.isfinite(c.standard_uncertainty) and math.isfinite(c.sensitivity)]
    complete = bool(usable) and all(c in usable or not c.required for c in components)
    contributions = [c.contribution for c in usable]
    combined = math.sqrt(sum(x**2 for x in contributions)) if complete else math.nan
    nu = _welch_satterthwaite(contributions, [c.dof for c in usable]) if complete else math.nan
    if math.isnan(nu):
        k = math.nan
    else:
        k = (
            float(stats.norm.ppf(0.5 + COVERAGE_PROBABILITY / 2))
            if math.isinf(nu)
            else float(stats.t.ppf(0.5 + COVERAGE_PROBABILITY / 2, nu))
        )
    return {
        "measurand": measurand,
        "value": float(value),
        "unit": unit,
        "components": [
            {
                "quantity": c.quantity,
                "type": c.type,
                "standard_uncertainty": float(c.standard_uncertainty),
                "unit": c.unit,
                "sensitivity_coefficient": float(c.sensitivity),
                "sensitivity_unit": c.sensitivity_unit,
                "contribution": float(c.contribution),
                "dof": float(c.dof),
                "note": c.note if c in usable else (c.note + "; not evaluated (no data)").lstrip("; "),
            }
            for c in components
        ],
        "combined_standard_uncertainty": combined,
        "effective_dof": nu,
        "coverage_factor": k,
        "coverage_probability": COVERAGE_PROBABILITY,
        "expanded_uncertainty": k * combined,
    }


def budget_table(budgets: dict) -> pd.DataFrame:
    """The budgets of ``summary["uncertainty_budget"]`` as one table, a row per component and a
    combined row per measurand (``u`` the combined standard uncertainty, ``U`` the expanded).

    Columns: ``measurand, component, type, u, unit, sensitivity, contribution, dof``; on the
    combined rows ``component`` is ``combined (k = ...)``, ``u`` is u_c, ``contribution`` is U.
    """
    rows = []
    for budget in budgets.values():
        for c in budget["components"]:
            rows.append(
                {
                    "measurand": budget["measurand"],
                    "component": c["quantity"],
                    "type": c["type"],
                    "u": c["standard_uncertainty"],
                    "unit": c["unit"],
                    "sensitivity": c["sensitivity_coefficient"],
                    "contribution": c["contribution"],
                    "dof": c["dof"],
                }
            )
        rows.append(
            {
                "measurand": budget["measurand"],
                "component": f"combined; U at k = {budget['coverage_factor']:.3g}",
                "type": "",
                "u": budget["combined_standard_uncertainty"],
                "unit": budget["unit"],
                "sensitivity": math.nan,
                "contribution": budget["expanded_uncertainty"],
                "dof": budget["effective_dof"],
            }
        )
    return pd.DataFrame(
        rows, columns=["measurand", "component", "type", "u", "unit", "sensitivity", "contribution", "dof"]
    )
