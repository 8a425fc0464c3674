"""The aggregate statistics (tools/aggregate.py, method §10) against planted data: IQM, the bootstrap
intervals, rliable's probability of improvement in both metric directions, performance profiles,
the curves and the stability means of a study group, and the tables that print them."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tools import aggregate as A
from tools import aggregate_report as R

REPS = 100  # bootstrap draws: enough for the interval checks here, and cheap (mutation runs repeat these tests)


def poi_by_hand(x, y, sign: int) -> float:
    """P(X improves on Y): the share of pairs (x_i, y_j) where x is better (higher for sign +1, lower for
    −1), ties counting one half (the Mann–Whitney U statistic over n·m)."""
    s = 0.0
    for a in x:
        for b in y:
            s += 1.0 if sign * a > sign * b else 0.5 if a == b else 0.0
    return s / (len(x) * len(y))


def test_iqm_is_the_mean_of_the_middle_half():
    assert A.iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert A.iqm(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0])) == 0.0  # the mean would be 12.5
    np.testing.assert_allclose(A.iqm(np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]]), axis=0), [2.5, 25])


def test_estimate_of_planted_values():
    e = A.estimate([1.0, 2.0, 3.0, 4.0, 100.0, math.nan], "t/est", REPS)
    assert e["n"] == 5 and e["values"][:5] == [1.0, 2.0, 3.0, 4.0, 100.0] and e["values"][5] is None
    assert e["iqm"] == pytest.approx(3.0)  # scipy trims int(0.25·5) = 1 run at each end
    assert e["mean"] == pytest.approx(22.0)
    for k in ("iqm", "mean"):
        lo, hi = e[f"{k}_ci"]
        assert 1.0 <= lo <= e[k] <= hi <= 100.0 and lo < hi
    assert e["mean_ci"][1] > 50  # the bootstrap sees the outlier in the mean's interval
    c = A.estimate([2.0, 2.0, 2.0], "t/const", REPS)
    assert c["iqm"] == c["mean"] == 2.0 and c["iqm_ci"] == [2.0, 2.0] and c["mean_ci"] == [2.0, 2.0]
    none = A.estimate([math.nan], "t/none", REPS)
    assert none["n"] == 0 and none["iqm"] is None and none["mean_ci"] == [None, None]


def test_estimates_are_seeded_by_name_and_leave_numpy_alone():
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    a = A.estimate([1.0, 5.0, 2.0, 8.0, 3.0], "t/seeded", REPS)
    assert np.array_equal(np.random.get_state()[1], before)  # the global generator is restored
    assert A.estimate([1.0, 5.0, 2.0, 8.0, 3.0], "t/seeded", REPS) == a  # same name, same draws


@pytest.mark.parametrize("sign", [+1, -1])
def test_probability_of_improvement_in_both_directions(sign):
    x, y = np.array([1.0, 2.0, 3.0, 7.0]), np.array([2.0, 4.0, 5.0])
    out = A.improvement(x, y, sign, f"t/poi/{sign}", REPS)
    hand = poi_by_hand(x, y, sign)
    assert hand == pytest.approx(4.5 / 12 if sign > 0 else 7.5 / 12)
    assert out["p"] == pytest.approx(hand, abs=1e-6)
    assert out["n"] == [4, 3]
    assert 0.0 <= out["ci"][0] <= out["p"] <= out["ci"][1] <= 1.0


def test_probability_of_improvement_is_one_when_every_run_is_better():
    low, high = np.array([0.01, 0.02, 0.03]), np.array([0.10, 0.20])
    assert A.improvement(low, high, -1, "t/all", REPS)["p"] == 1.0  # lower RMSE everywhere
    assert A.improvement(low, high, +1, "t/none", REPS)["p"] == 0.0


def test_performance_profile_by_hand():
    v, taus = np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.0, 2.5, 5.0])
    up = A.profile(v, taus, +1, "t/prof+", REPS)
    down = A.profile(v, taus, -1, "t/prof-", REPS)
    assert up["profile"] == [1.0, 0.5, 0.0]  # share of runs with score ≥ τ
    assert down["profile"] == [0.0, 0.5, 1.0]  # share with score ≤ τ (lower is better)
    for p in (up, down):
        assert all(lo <= m <= hi for lo, m, hi in zip(p["lo"], p["profile"], p["hi"]))


# --- a study group of planted trials -----------------------------------------------------------------
LEVELS = [0.0, 0.1]
RMSE = {"gt": [0.010, 0.012, 0.020, 0.100], "mlp": [0.015, 0.030, 0.040, 0.050]}
RETURN = {"gt": [100.0, 120.0, 90.0, 60.0], "mlp": [95.0, 80.0, 110.0, 70.0]}
DLS = {"rmse": 0.011, "return": 105.0}


def planted_trial(actor: str, seed: int) -> dict:
    rmse, ret = RMSE[actor][seed], RETURN[actor][seed]
    final = {m: 0.5 for m in A.METRICS} | {"step": 1000, "rmse": rmse, "return": ret, "max_deviation": 2 * rmse,
                                           "end_point_error": rmse / 2, "success": 1.0 - 5 * rmse}  # fmt: skip
    curve = [{"step": 500, "return": ret / 2, "success": 0.5, "time_to_success": 40.0 + seed, "min_distance": rmse},
             final | {"time_to_success": 20.0 + seed, "min_distance": rmse / 2}]  # fmt: skip
    summary = {str(s): {"summary": {m: {"mean": (seed + 1) * (1 + s)} for m in A.STABILITY}} for s in LEVELS}
    dls_summary = {str(s): {"summary": {m: {"mean": 0.5 + s} for m in A.STABILITY}} for s in LEVELS}
    ref = {m: {"mean": DLS.get(m, 0.25)} for m in A.METRICS}
    ev = {"episodes": 5, "levels": LEVELS, "stability": summary, "dls_stability": dls_summary}
    name = f"iiwa_tracking_td3_{actor}_seed{seed}"
    return {"name": name, "robot": "iiwa", "task": "tracking", "algo": "td3", "actor": actor, "seed": seed,
            "step": 1000, "final": final, "curve": curve, "ref": ref, "eval": ev}  # fmt: skip


@pytest.fixture(scope="module")
def group():
    trials = [planted_trial(a, s) for a in ("mlp", "gt") for s in range(4)]
    return A.group_stats(trials, ["gt", "mlp"], REPS), trials


def test_group_finals_are_iqm_and_mean_over_seeds(group):
    g, _ = group
    assert g["actors"] == ["gt", "mlp"] and g["seeds"]["gt"] == [0, 1, 2, 3]
    rmse = g["final"]["gt"]["rmse"]
    assert rmse["iqm"] == pytest.approx(0.016) and rmse["mean"] == pytest.approx(0.0355)
    assert g["final"]["mlp"]["return"]["iqm"] == pytest.approx(np.mean([80.0, 95.0]))
    assert g["dls"]["rmse"] == DLS["rmse"] and g["episodes"] == 5 and g["step"] == 1000


def test_group_probability_of_improvement_respects_each_metrics_direction(group):
    g, _ = group
    poi = g["probability_of_improvement"]
    assert set(poi) == set(A.POI_METRICS)
    assert poi["rmse"]["mlp"]["p"] == pytest.approx(poi_by_hand(RMSE["gt"], RMSE["mlp"], -1))  # 11/16
    assert poi["rmse"]["mlp"]["p"] == pytest.approx(11 / 16)
    assert poi["return"]["mlp"]["p"] == pytest.approx(poi_by_hand(RETURN["gt"], RETURN["mlp"], +1))  # 9/16
    assert poi["return"]["mlp"]["p"] == pytest.approx(9 / 16)
    assert poi["rmse"]["dls"]["p"] == pytest.approx(0.25)  # only 0.010 m is below DLS's 0.011 m
    assert poi["return"]["dls"]["p"] == pytest.approx(0.25)  # only 120 is above DLS's 105
    assert "gt" not in poi["rmse"]  # GT against the others, not itself


def test_group_profiles_curves_and_stability_by_hand(group):
    g, _ = group
    prof = g["profiles"]["rmse"]
    taus = np.array(prof["taus"])
    assert prof["unit"] == "RMSE (mm)" and prof["dls"] == pytest.approx(11.0)
    gt_mm = np.array(RMSE["gt"]) * 1000
    np.testing.assert_allclose(prof["gt"]["profile"], [(gt_mm <= t).mean() for t in taus], atol=1e-9)
    assert taus.min() <= 10.0 and taus.max() >= 100.0  # the range covers every run
    ret = g["profiles"]["return"]
    r_taus = np.array(ret["taus"])
    np.testing.assert_allclose(ret["mlp"]["profile"], [(np.array(RETURN["mlp"]) >= t).mean() for t in r_taus])
    curves = g["curves"]
    assert curves["steps"] == [500, 1000]
    assert curves["return"]["gt"]["iqm"] == pytest.approx([np.mean([45.0, 50.0]), np.mean([90.0, 100.0])])
    assert curves["time_to_success"]["mlp"]["iqm"] == pytest.approx([41.5, 21.5])
    st = g["stability"]
    assert st["levels"] == LEVELS and st["violin_sigma"] == 0.1
    # per-seed means (seed + 1)(1 + σ): the mean over seeds 0–3 is 2.5 (1 + σ)
    assert st["actors"]["rmse"]["gt"]["mean"] == pytest.approx([2.5, 2.75])
    assert st["dls"]["final_error"] == pytest.approx([0.5, 0.6])


def test_aggregate_and_tables_print_the_planted_numbers(group):
    _, trials = group
    grid = SimpleNamespace(tasks=("tracking",), algos=("td3",), actors=("gt", "mlp"), to_dict=lambda: {"grid": 1})
    agg = A.aggregate({"grid": grid, "trials": trials, "missing": ["iiwa_tracking_td3_gt_seed9"]}, reps=REPS)
    assert len(agg["groups"]) == 1 and agg["trials"]["missing"] == ["iiwa_tracking_td3_gt_seed9"]
    text = R.tables(agg)
    rows = {line.split(" | ")[0]: line for line in text.splitlines() if line.startswith("| ")}
    assert rows["| RMSE (mm)"].split(" | ")[1].startswith("0.69 [")  # P(GT > mlp) = 11/16 on RMSE
    assert rows["| return"].split(" | ")[2].startswith("0.25 [")  # P(GT > DLS) on return
    iqm_block = text.split("**")[1:3]
    assert "IQM" in iqm_block[0]
    assert "| gt | 4 | " in text and "16.0 [" in text  # GT's RMSE IQM, 16 mm
    assert "Not finished (left out): iiwa_tracking_td3_gt_seed9" in text
    rows_csv = R.trial_rows({"trials": trials})
    assert [r["rmse"] for r in rows_csv if r["actor"] == "gt"] == RMSE["gt"]
    assert rows_csv[0]["stab_rmse"] == pytest.approx(1.1)  # seed 0 at the top level σ = 0.1


def test_the_intervals_cover_a_known_value_at_five_seeds():
    """Planted data with a known answer: 5 draws of N(0, 1), 60 times; the IQM and mean CIs must
    contain 0 about as often as RESULTS.md bootstrap_coverage measured (0.83–0.91 for a nominal
    0.95) — not never (lo/hi swapped, a zero-width or shifted interval), not always (too wide)."""
    rng = np.random.default_rng(7)
    hits = {"iqm": 0, "mean": 0}
    for k in range(60):
        e = A.estimate(list(rng.normal(0.0, 1.0, 5)), f"coverage/{k}", 200)
        for m in hits:
            lo, hi = e[f"{m}_ci"]
            assert lo <= e[m] <= hi
            hits[m] += lo <= 0.0 <= hi
    assert 0.65 <= hits["iqm"] / 60 < 1.0 and 0.65 <= hits["mean"] / 60 < 1.0, hits
