"""Results pinned before the package was reorganised: every table identical to the fit's tolerance."""

import json

import numpy as np
import pandas as pd
import pytest
from regression_cases import CASES, HERE, TABLES, run_case, scalar_summary

#: the fits stop at 1e-6 relative tolerances (3e-4 px on a position of 300 px), and fast-math
#: sums round with the scratch arrays' alignment, so a fit may stop an iteration apart from one
#: run to the next: compare to the fit's tolerance in the tables' units (px, nm, urad, photons),
#: far inside the fits' standard errors (~1e-2 px)
RTOL, ATOL = 1e-6, 1e-3
#: columns added since the pins, on purpose: each localization's rigid body (issue 23)
ADDED_COLUMNS = {"localizations": ["body", "noise_scale"], "steps": ["step_nm"]}


def assert_same_table(ours: pd.DataFrame, pinned: pd.DataFrame, name: str, added=()) -> None:
    ours = pd.read_csv(pd.io.common.StringIO(ours.to_csv(index=False)))  # as the CSV holds it
    ours = ours.drop(columns=[c for c in added if c in ours.columns])
    assert list(ours.columns) == list(pinned.columns), name
    assert len(ours) == len(pinned), name
    for column in pinned.columns:
        a, b = ours[column], pinned[column]
        if column == "iterations":
            assert (a - b).abs().max() <= 1, (name, column)
        elif pd.api.types.is_numeric_dtype(b):
            np.testing.assert_allclose(
                a.to_numpy(float), b.to_numpy(float), rtol=RTOL, atol=ATOL, equal_nan=True, err_msg=f"{name}: {column}"
            )
        else:
            assert (a.fillna("") == b.fillna("")).all(), (name, column)


@pytest.mark.parametrize("case", sorted(CASES))
def test_tables_are_as_pinned(case):
    result = run_case(case)
    for table in TABLES:
        pinned = pd.read_csv(HERE / f"{case}.{table}.csv.gz")
        assert_same_table(getattr(result, table), pinned, f"{case} {table}", ADDED_COLUMNS.get(table, ()))
    pinned_summary = json.loads((HERE / f"{case}.summary.json").read_text())
    ours = scalar_summary(result.summary)
    assert set(ours) >= set(pinned_summary)
    for key, value in pinned_summary.items():
        assert ours[key] == pytest.approx(value, rel=1e-4, abs=1e-3, nan_ok=True), key
