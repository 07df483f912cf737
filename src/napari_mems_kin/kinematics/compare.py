"""Two devices compared: the difference of their mean step sizes, with an honest uncertainty.

The steps of a device are autocorrelated (a device that steps long keeps stepping long a while),
so each mean's standard error is a HAC estimate (:mod:`.hac`) and the test's degrees of freedom
come from the effective sample sizes; ``napari-mems-kin compare`` prints :func:`compare_devices`'s
result for two folders written by ``analyze``.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

from ..errors import InputError
from .hac import METHOD, mean_estimate
from .steps import step_sizes

__all__ = ["compare_devices"]


#: How ``compare_devices`` tests, as its output names it.
COMPARE_METHOD = (
    "difference of means with HAC standard errors (" + METHOD + "); t test with Welch-Satterthwaite "
    "degrees of freedom from the effective sample sizes"
)


def compare_devices(steps_a: pd.DataFrame, steps_b: pd.DataFrame, first_n: int | None = None) -> dict:
    """Two devices' step sizes over their first ``first_n`` steps: the difference of their means,
    its standard uncertainty and a test that accounts for the steps' autocorrelation.

    Each mean's standard error is a HAC estimate (:mod:`.hac`); the difference's is their root sum
    of squares (the devices are independent); the t statistic is referred to Student's t with
    the Welch-Satterthwaite degrees of freedom of the two effective sample sizes. Welch's t-test
    is kept beside it (``welch_*``), labelled as assuming independent steps: with persistent
    steps it rejects equal means far more often than its nominal rate.

    Raises
    ------
    InputError
        If either table is not a steps table (a DataFrame with ``kind`` and ``step_nm`` or
        ``distance_nm``), ``first_n`` is not a whole number of at least 2, or either device has
        fewer than 2 steps.
    """
    for name, steps in (("steps_a", steps_a), ("steps_b", steps_b)):
        if not isinstance(steps, pd.DataFrame):
            raise InputError(
                f"{name}: a steps table (a DataFrame, as steps.csv) is expected, not {type(steps).__name__}"
            )
        if "kind" not in steps.columns or not ({"step_nm", "distance_nm"} & set(steps.columns)):
            raise InputError(
                f"{name}: a steps table needs the columns kind and step_nm (or distance_nm); it has "
                f"{', '.join(map(str, steps.columns[:12])) or 'none'}"
            )
    if first_n is not None and (isinstance(first_n, bool) or not isinstance(first_n, (int, np.integer)) or first_n < 2):
        raise InputError(
            f"first_n {first_n!r}: give the number of first steps to compare (at least 2), or None for all"
        )

    def sizes(steps: pd.DataFrame) -> np.ndarray:
        values = step_sizes(steps)
        values = values[:first_n] if first_n else values
        return values[np.isfinite(values)]

    a, b = sizes(steps_a), sizes(steps_b)
    if len(a) < 2 or len(b) < 2:
        raise InputError("each device needs at least 2 steps to compare; check the steps tables")
    mean_a, mean_b = mean_estimate(a), mean_estimate(b)
    difference = mean_a.value - mean_b.value
    se = math.hypot(mean_a.se, mean_b.se)
    denominator = (mean_a.se**4 / mean_a.dof if mean_a.se > 0 else 0) + (
        mean_b.se**4 / mean_b.dof if mean_b.se > 0 else 0
    )
    dof = se**4 / denominator if denominator > 0 else float("inf")
    t_statistic = difference / se if se > 0 else (0.0 if difference == 0 else math.copysign(math.inf, difference))
    p_value = float(2 * stats.t.sf(abs(t_statistic), dof))
    welch = stats.ttest_ind(a, b, equal_var=False)
    return {
        "n_a": int(len(a)),
        "n_b": int(len(b)),
        "mean_a_nm": mean_a.value,
        "mean_b_nm": mean_b.value,
        "mean_a_se_nm": mean_a.se,
        "mean_b_se_nm": mean_b.se,
        "sd_a_nm": float(a.std(ddof=1)),
        "sd_b_nm": float(b.std(ddof=1)),
        "n_effective_a": mean_a.n_effective,
        "n_effective_b": mean_b.n_effective,
        "autocorrelation_a": mean_a.autocorrelation,
        "autocorrelation_b": mean_b.autocorrelation,
        "difference_nm": float(difference),
        "difference_se_nm": float(se),
        "difference_expanded_uncertainty_nm": float(stats.t.ppf(0.975, dof) * se),
        "dof": float(dof),
        "t_statistic": float(t_statistic),
        "p_value": p_value,
        "method": COMPARE_METHOD,
        "welch_t_statistic": float(welch.statistic),
        "welch_p_value": float(welch.pvalue),
        "welch_assumes": "independent steps (no autocorrelation); kept for reference",
    }
