"""The aggregate's curve statistics on planted data, by hand (issue 32: its surviving mutants):
per-column IQM and its bootstrap band with and without missing cells, the stability study's mean
curve, estimates of partly missing values, and the cell lookup of learning curves."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from tools import aggregate as A


def test_curve_estimate_without_missing_cells_by_hand():
    mat = np.array([[2.0, 1.0, 5.0], [2.0, 2.0, 6.0], [2.0, 3.0, 7.0], [2.0, 4.0, 8.0], [2.0, 100.0, 9.0]])
    out = A.curve_estimate(mat, "c", 500)
    assert out["iqm"] == [2.0, 3.0, 7.0]  # trim 1 of 5 at each end: the mean of the middle three
    assert out["lo"][0] == out["hi"][0] == 2.0  # a constant column has no spread
    for j in (1, 2):
        assert out["lo"][j] < out["iqm"][j] < out["hi"][j]
        assert mat[:, j].min() <= out["lo"][j] and out["hi"][j] <= mat[:, j].max()
    assert out == A.curve_estimate(mat, "c", 500)  # seeded by its name
    assert out["lo"] != A.curve_estimate(mat, "other", 500)["lo"]


def test_curve_estimate_with_missing_cells_works_column_by_column():
    mat = np.array([[1.0, np.nan, np.nan], [2.0, 4.0, np.nan], [3.0, 6.0, np.nan], [4.0, 8.0, np.nan]])
    out = A.curve_estimate(mat, "m", 500)
    assert out["iqm"][0] == pytest.approx(scipy.stats.trim_mean([1, 2, 3, 4], 0.25))  # 2.5
    assert out["iqm"][1] == pytest.approx(6.0)  # the three present values, trimmed: 6
    assert out["iqm"][2] is None and out["lo"][2] is None and out["hi"][2] is None  # no run reached it
    assert out["lo"][0] <= 2.5 <= out["hi"][0] and 4.0 <= out["lo"][1] <= 6.0 <= out["hi"][1] <= 8.0
    assert out["lo"][1] < out["hi"][1]


def test_mean_curve_by_hand():
    mat = np.array([[1.0, 10.0], [3.0, 10.0], [5.0, 10.0]])
    out = A.mean_curve(mat, "s", 500)
    assert out["mean"] == [3.0, 10.0] and out["lo"][1] == out["hi"][1] == 10.0
    assert 1.0 <= out["lo"][0] < 3.0 < out["hi"][0] <= 5.0


def test_estimate_leaves_out_missing_values_but_lists_them():
    out = A.estimate([1.0, None, 3.0, math.nan, 2.0], "e", 500)
    assert out["n"] == 3 and out["values"] == [1.0, None, 3.0, None, 2.0]
    assert out["mean"] == 2.0 and out["iqm"] == pytest.approx(scipy.stats.trim_mean([1, 2, 3], 0.25))
    assert out["mean_ci"][0] <= 2.0 <= out["mean_ci"][1] and out["iqm_ci"][0] <= out["iqm_ci"][1]
    empty = A.estimate([None, math.nan], "e", 500)
    assert empty == {"n": 0, "values": [None, None], "iqm": None, "iqm_ci": [None, None], "mean": None,
                     "mean_ci": [None, None]}  # fmt: skip


def test_interval_shapes_and_bounds():
    scores = np.array([[1.0, 5.0], [2.0, 6.0], [3.0, 7.0], [4.0, 8.0]])
    point, ci = A.interval(scores, lambda a: np.mean(a, axis=0), "i", 400)
    assert point.tolist() == [2.5, 6.5] and ci.shape == (2, 2)
    assert np.all(ci[0] <= point) and np.all(point <= ci[1]) and np.all(ci[0] >= [1, 5]) and np.all(ci[1] <= [4, 8])


def test_improvement_and_profile_record_their_inputs():
    x, y = np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.5, 1.0, 1.5])
    out = A.improvement(x, y, 1, "p", 300)
    assert out["n"] == [3, 4] and 0.5 < out["p"] <= 1.0 and out["ci"][0] <= out["p"] <= out["ci"][1]
    low = A.improvement(x, y, -1, "p", 300)  # lower is better: x is worse
    assert low["p"] == pytest.approx(1 - out["p"])
    prof = A.profile(np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.5, 2.5, 4.5]), 1, "f", 300)
    assert prof["profile"] == [1.0, 0.5, 0.0]
    assert all(lo <= p <= hi for lo, p, hi in zip(prof["lo"], prof["profile"], prof["hi"]))
    down = A.profile(np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.5, 2.5, 4.5]), -1, "f", 300)
    assert down["profile"] == [0.0, 0.5, 1.0]  # lower is better: the share at or below τ


def test_cell_and_num_read_a_curve_row():
    rows = [{"step": 10, "rmse": 0.5}, {"step": 20, "rmse": None}, {"step": 30}]
    assert A._cell(rows, 10, "rmse") == 0.5
    assert math.isnan(A._cell(rows, 20, "rmse")) and math.isnan(A._cell(rows, 30, "rmse"))
    assert math.isnan(A._cell(rows, 40, "rmse"))  # no row at that step
    assert A._num(3) == 3.0 and type(A._num(3)) is float and math.isnan(A._num(None))
