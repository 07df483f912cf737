"""Medians the kinematics take over many short series at once, to the bit as NumPy and pandas give them.

``np.nanmedian(values, axis=0)`` of a (T, K) array goes through masked arrays below 600 rows and a
Python call a column above; ``groupby(...).transform(lambda v: v.rolling(...).median())`` costs a
pandas rolling object a track. Both run at each live update (:meth:`~napari_mems_kin.watch.LiveAnalysis.update`),
over every pair of tracks and every track. Here each is one sort: the same order statistics, and the
mean of the two middle ones as both libraries take it, ``(a + b) / 2``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["nanmedian_columns", "running_median_by_group"]


def _middle(ordered: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The median of each column of ``ordered`` (sorted along axis 0, NaN last) over its first
    ``counts`` values; NaN where a column has none."""
    low = np.maximum(counts - 1, 0) // 2
    high = counts // 2
    columns = np.arange(ordered.shape[1])
    with np.errstate(invalid="ignore"):  # inf and -inf as the two middle values: NaN, as NumPy gives
        median = (ordered[low, columns] + ordered[high, columns]) / 2  # (high <= rows // 2)
    return np.where(counts > 0, median, np.nan)


def nanmedian_columns(values: np.ndarray) -> np.ndarray:
    """``np.nanmedian(values, axis=0)`` without its warning for a column of NaN only.

    Parameters
    ----------
    values : ndarray, (T, K) float
        NaN where missing (inf is a value, as for NumPy).

    Returns
    -------
    ndarray, (K,) float64
        Each column's median over its values that are not NaN; NaN for a column without one.
    """
    values = np.asarray(values, dtype=float)
    if values.ndim != 2:
        raise ValueError(f"values of shape {values.shape}: expected (T, K)")
    if values.shape[0] == 0:
        return np.full(values.shape[1], np.nan)
    counts = np.count_nonzero(~np.isnan(values), axis=0)
    return _middle(np.sort(values, axis=0), counts)


def running_median_by_group(values: np.ndarray, groups: np.ndarray, window: int) -> np.ndarray:
    """Each group's centred running median over ``window`` rows, as pandas'
    ``Series(values).groupby(groups).transform(lambda v: v.rolling(window, center=True,
    min_periods=1).median())`` gives it for groups that are runs of rows.

    Parameters
    ----------
    values : ndarray, (N,) float
        NaN where missing: skipped, as pandas skips it.
    groups : ndarray, (N,)
        The group of each row; each group's rows consecutive (a table sorted by group). A row
        without a group (NaN, None) gets NaN, as pandas leaves it out of every group.
    window : int
        Rows in the window, ``>= 1``, centred as pandas centres it: row ``i``'s window ends at
        row ``i + (window - 1) // 2`` (rows ``i - 4`` to ``i + 4`` for 9).

    Returns
    -------
    ndarray, (N,) float64
        The median of the values that are not NaN in each row's window within its group; NaN
        where there is none.
    """
    values = np.asarray(values, dtype=float)
    groups = np.asarray(groups)
    n = len(values)
    if window < 1:
        raise ValueError(f"window {window}: expected at least 1 row")
    if len(groups) != n:
        raise ValueError(f"{len(groups)} groups for {n} values: expected one a value")
    if n == 0:
        return np.empty(0)
    absent = np.asarray(pd.isna(groups), bool)  # each its own run, of no value
    values = np.where(absent, np.nan, values)
    changes = (groups[1:] != groups[:-1]) | absent[1:] | absent[:-1]
    starts = np.flatnonzero(np.r_[True, changes])
    present = starts[~absent[starts]]
    if len(pd.unique(groups[present])) != len(present):
        raise ValueError("groups not in runs: sort the rows by group first")
    lengths = np.diff(np.r_[starts, n])
    first = np.repeat(starts, lengths)  # each row's group's first row
    last = np.repeat(starts + lengths, lengths)  # ... and one past its last
    end = np.arange(n) + (window - 1) // 2  # pandas' centred window: its last row
    rows = end[None, :] + np.arange(1 - window, 1)[:, None]  # (window, N)
    inside = (rows >= first) & (rows < last)
    taken = np.where(inside, values[np.clip(rows, 0, n - 1)], np.nan)
    counts = np.count_nonzero(~np.isnan(taken), axis=0)
    return np.where(absent, np.nan, _middle(np.sort(taken, axis=0), counts))
