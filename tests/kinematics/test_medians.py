"""The batched medians equal NumPy's ``nanmedian`` and pandas' grouped running median, to the bit."""

import warnings

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin.kinematics.medians import nanmedian_columns, running_median_by_group


def _numpy_columns(values):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a column of NaN only
        return np.nanmedian(values, axis=0)


@pytest.mark.parametrize("rows", [1, 2, 3, 10, 599, 600, 1201])  # NumPy's masked path below 600 rows
def test_nanmedian_columns_is_numpys(rows):
    rng = np.random.default_rng(rows)
    values = rng.normal(50.0, 7.0, (rows, 23)) * rng.choice([1e-3, 1.0, 1e6], 23)
    values[rng.random(values.shape) < 0.3] = np.nan
    values[:, 0] = np.nan  # no value
    values[:, 1] = 3.25  # all equal
    values[: rows // 2, 2] = np.inf  # inf is a value
    values[rows // 3 :, 3] = -np.inf
    np.testing.assert_array_equal(nanmedian_columns(values), _numpy_columns(values))
    assert np.array_equal(nanmedian_columns(values), _numpy_columns(values), equal_nan=True)


def test_nanmedian_columns_of_no_row_and_a_bad_shape():
    assert np.isnan(nanmedian_columns(np.empty((0, 3)))).all()
    with pytest.raises(ValueError, match="expected"):
        nanmedian_columns(np.ones(4))


def _pandas_running(values, groups, window):
    series = pd.Series(values)
    return series.groupby(groups).transform(lambda v: v.rolling(window, center=True, min_periods=1).median()).to_numpy()


@pytest.mark.parametrize("window", [1, 2, 4, 9, 10])
def test_running_median_by_group_is_pandas(window):
    rng = np.random.default_rng(window)
    lengths = rng.integers(1, 40, 30)
    groups = np.repeat(rng.permutation(100)[: len(lengths)], lengths)  # runs, not in sorted order
    values = rng.lognormal(2.0, 1.0, len(groups))
    values[rng.random(len(values)) < 0.25] = np.nan
    values[: lengths[0]] = np.nan  # a group without a value
    ours = running_median_by_group(values, groups, window)
    np.testing.assert_array_equal(ours, _pandas_running(values, groups, window))


def test_running_median_by_group_refuses_groups_not_in_runs():
    assert running_median_by_group(np.empty(0), np.empty(0, int), 9).shape == (0,)
    with pytest.raises(ValueError, match="not in runs"):
        running_median_by_group(np.ones(3), np.array([1, 2, 1]), 3)
    with pytest.raises(ValueError, match="at least 1"):
        running_median_by_group(np.ones(3), np.array([1, 1, 1]), 0)


def test_running_median_by_group_leaves_rows_without_a_group_out_as_pandas_does():
    groups = np.array([0.0, 1.0, 1.0, 1.0, 2.0, 2.0, np.nan, np.nan])  # (row 1's key is a row number)
    values = np.array([6.0, 1.0, 5.0, 2.0, 7.0, 3.0, 4.0, 9.0])
    for window in (1, 3, 9):
        ours = running_median_by_group(values, groups, window)
        np.testing.assert_array_equal(ours, _pandas_running(values, groups, window))
    objects = np.array([0, 1, 1, None], dtype=object)
    np.testing.assert_array_equal(running_median_by_group(values[:4], objects, 3), [6.0, 3.0, 3.0, np.nan])
