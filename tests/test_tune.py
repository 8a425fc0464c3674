"""`structprior-tune`: Ray Tune with Optuna's TPE and ASHA over one learner's settings, on the validation targets
(issue 26, item 3): a bad search file is one line; a real search's sampled settings reach each
trial's run, every evaluation is reported, and the best is the best by the metric."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import one_line_error
from structprior.errors import StructPriorError
from tools.tune import Search
from tools.tune import main as tune_main

TINY = {"net.mlp_hidden": 16, "net.critic_hidden": 16, "td3.warmup_steps": 64, "td3.batch_size": 32}


def write(tmp_path, text: str):
    p = tmp_path / "search.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, says", [
    ('robot = "iiwa"\n[space]\n"td3.tau" = { uniform = [0.001, 0.01] }', "has no name"),
    ('name = "x"', "the search space is empty"),
    ('name = "x"\n[space]\n"td3.tau" = { uniform = [0.01, 0.001] }', "low < high"),
    ('name = "x"\n[space]\n"td3.tau" = { gaussian = [0, 1] }', "give one of log_uniform"),
    ('name = "x"\n[space]\n"td3.actor_lr" = { log_uniform = [0, 1e-3] }', "log_uniform needs low > 0"),
    ('name = "x"\n[space]\n"td3.no_such" = { uniform = [0, 1] }', "no_such"),
    ('name = "x"\nmetric = "luck"\n[space]\n"td3.tau" = { uniform = [0.001, 0.01] }', "unknown metric"),
    ('name = "x"\ncolour = "red"\n[space]\n"td3.tau" = { uniform = [0.001, 0.01] }', "unknown setting 'colour'"),
    ('name = "x"\n[space\n', "is not TOML"),
    ('name = "x"\n[space]\n"td3.tau" = { uniform = [0.001, 2.0] }', "td3.tau must be"),  # the high end, before Ray
    ('name = "x"\n[space]\n"td3.batch_size" = { choice = [128, 0] }', "td3.batch_size must be"),
    ('name = "x"\nrobot = "baxter_left"\n[space]\n"td3.tau" = { uniform = [0.001, 0.01] }', "test arm"),
    ('name = "x"\neval_every_s = -1\n[space]\n"td3.tau" = { uniform = [0.001, 0.01] }', "eval_every_s must be"),
    ('name = "x"\neval_every_s = 500\n[space]\n"td3.tau" = { uniform = [0.001, 0.01] }', "up to the budget"),
    ('name = "x"\neval_every_s = "often"\n[space]\n"td3.tau" = { uniform = [0.001, 0.01] }', "eval_every_s must be"),
])  # fmt: skip
def test_a_bad_search_file_is_one_line(tmp_path, capsys, text, says):
    assert says in one_line_error(capsys, tune_main, [str(write(tmp_path, text)), "--out", str(tmp_path / "o")])


def test_a_search_checks_each_setting_as_train_does(tmp_path):
    with pytest.raises(StructPriorError, match="td3.tau must be"):
        Search.from_file(write(tmp_path, 'name = "x"\n[space]\n"td3.tau" = { uniform = [2.0, 3.0] }'))


def test_a_real_search_reaches_its_trials_and_picks_the_best(tmp_path, capsys):
    sets = "\n".join(f'"{k}" = {v}' for k, v in TINY.items())
    text = (f'name = "mlp_twin"\nactor = "mlp"\nsim = "kinematic"\nnum_envs = 4\ntrials = 3\nminutes = 0.04\n'
            f'eval_every = 128\neval_episodes = 1\n[set]\n{sets}\n'
            '[space]\n"td3.actor_lr" = { log_uniform = [1e-4, 1e-2] }\n"td3.policy_delay" = { choice = [1, 2] }\n')
    out = tmp_path / "out"
    assert tune_main([str(write(tmp_path, text)), "--out", str(out), "--workers", "2"]) == 0
    doc = json.loads((out / "tune.json").read_text())
    assert len(doc["trials"]) == 3 and all(t["error"] is None for t in doc["trials"])
    for t in doc["trials"]:
        assert 1e-4 <= t["params"]["td3.actor_lr"] <= 1e-2 and t["params"]["td3.policy_delay"] in (1, 2)
        assert t["reports"] and all(r["train_s"] >= 0 and r["rmse"] > 0 for r in t["reports"])
    configs = [json.loads(p.read_text()) for p in (out / "trials").glob("*/config.json")]
    assert sorted(c["td3"]["actor_lr"] for c in configs) == sorted(t["params"]["td3.actor_lr"] for t in doc["trials"])
    assert all(c["net"]["mlp_hidden"] == 16 and c["task"]["variant"] == "tracking" for c in configs)
    best = min(doc["trials"], key=lambda t: t["reports"][-1]["rmse"])
    assert doc["best"]["params"] == best["params"]
    assert "best of 3 trials" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["td3_twin", "shac_no_value", "shac_value", "td3_pybullet", "sb3_td3", "sb3_sac",
                                  "sb3_td3_gt"])
def test_the_committed_searches_parse_and_share_one_budget(name):
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "benchmarks" / "tuning"
    assert {p.stem for p in root.glob("*.toml")} == {"td3_twin", "shac_no_value", "shac_value", "td3_pybullet", "sb3_td3",
                                                 "sb3_sac", "sb3_td3_gt"}
    s = Search.from_file(root / f"{name}.toml")
    assert (s.trials, s.minutes, s.robot, s.task, s.metric) == (16, 2.0, "iiwa", "tracking", "rmse")
    assert s.sb3 == name.startswith("sb3") and (s.sb3 or s.actor == "gt")


@pytest.mark.parametrize("text, says", [
    ('algo = "sb3_td3"\n[space]\n"sb3.lr" = { uniform = [0.001, 0.01] }', "sb3.lr: not a setting of the SB3"),
    ('algo = "sb3_sac"\n[space]\n"sb3.action_noise" = { uniform = [0.1, 0.2] }', "a TD3 setting"),
    ('algo = "sb3_td3"\n[space]\n"sb3.gamma" = { uniform = [0.5, 2.0] }', "sb3.gamma must be a number in [0, 1]"),
    ('algo = "sb3_td3"\n[space]\n"sb3.batch_size" = { choice = [1.5] }', "sb3.batch_size must be an integer"),
    ('algo = "sb3_td3"\nsim = "kinematic"\n[space]\n"sb3.tau" = { uniform = [0.001, 0.01] }', "trains in PyBullet"),
    ('algo = "sb3_td3"\ntask = "juggling"\n[space]\n"sb3.tau" = { uniform = [0.001, 0.01] }', "unknown task"),
])  # fmt: skip
def test_a_bad_sb3_search_is_one_line(tmp_path, capsys, text, says):
    path = write(tmp_path, 'name = "x"\n' + text)
    assert says in one_line_error(capsys, tune_main, [str(path), "--out", str(tmp_path / "o")])


def test_sb3_learns_on_our_task_against_our_clock(tmp_path):
    """An SB3 TD3 run of a few seconds: validation rows with train_s, stops at its budget, saves its model."""
    from tools.sb3_learner import SB3Policy, train_sb3

    model = train_sb3("sb3_td3", {"sb3.learning_starts": 50, "sb3.batch_size": 32, "sb3.learning_rate": 1e-3},
                      "iiwa", "tracking", 0, 0.05, 100, 1, tmp_path)
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert rows and all(r["rmse"] > 0 and 0 <= r["tracked"] <= 1 for r in rows)
    assert rows[-1]["train_s"] >= 3.0 and rows[-1]["step"] == model.num_timesteps > 100  # the budget, 3 s
    assert (tmp_path / "model.zip").is_file()
    assert SB3Policy(model).act(np.zeros(model.observation_space.shape, np.float32)).shape == model.action_space.shape


def test_sb3_evaluates_on_the_seconds_clock(tmp_path):
    """eval_every_s = 1: an evaluation as each whole training second passes (evaluations not counted), none by
    steps (eval_every is out of reach), the last at the 3 s budget — the schedule our loop keeps (issue 26)."""
    from tools.sb3_learner import train_sb3

    train_sb3("sb3_td3", {"sb3.learning_starts": 50, "sb3.batch_size": 32}, "iiwa", "tracking", 0, 0.05, 10**9, 1,
              tmp_path, eval_every_s=1.0)
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [int(r["train_s"]) for r in rows] == [1, 2, 3]
    assert all(r["train_s"] - int(r["train_s"]) < 0.5 for r in rows)  # each soon after its second, not late


def test_a_real_sb3_search(tmp_path):
    text = ('name = "sb3"\nalgo = "sb3_sac"\ntrials = 2\nminutes = 0.03\neval_every = 100\neval_episodes = 1\n'
            '[set]\n"sb3.learning_starts" = 50\n"sb3.batch_size" = 32\n'
            '[space]\n"sb3.learning_rate" = { log_uniform = [1e-4, 1e-2] }\n')
    out = tmp_path / "out"
    assert tune_main([str(write(tmp_path, text)), "--out", str(out), "--workers", "2"]) == 0
    doc = json.loads((out / "tune.json").read_text())
    assert len(doc["trials"]) == 2 and all(t["error"] is None and t["reports"] for t in doc["trials"])
    assert all(1e-4 <= t["params"]["sb3.learning_rate"] <= 1e-2 for t in doc["trials"])
    assert len(list((out / "trials").glob("*/model.zip"))) == 2


def _planted(out, learner: str, rmses: list[float]) -> None:
    for seed, r in enumerate(rmses):
        d = out / f"{learner}_seed{seed}"
        d.mkdir(parents=True)
        summary = {"rmse": {"mean": r}, "max_deviation": {"mean": 2 * r}, "tracked": {"mean": float(r < 0.01)},
                   "success": {"mean": 1.0}}
        dls = {"rmse": {"mean": 0.001}, "max_deviation": {"mean": 0.002}, "tracked": {"mean": 1.0}, "success": {"mean": 1.0}}
        doc = {"learner": learner, "seed": seed, "step": 1000 + seed, "final": {"summary": summary},
               "dls_final": {"summary": dls}}
        (d / "test_eval.json").write_text(json.dumps(doc))


def test_tuned_report_tables_come_from_the_raw_files(tmp_path):
    """benchmarks/tuned_report.py: the IQM of each learner's planted per-seed test RMSE, and P(improvement)."""
    import sys
    from pathlib import Path

    import numpy as np
    import scipy.stats

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from tuned_report import aggregate

    a, b = [0.004, 0.006, 0.008, 0.010, 0.030], [0.020, 0.025, 0.030, 0.035, 0.040]
    _planted(tmp_path, "fast", a)
    _planted(tmp_path, "slow", b)
    table = aggregate(tmp_path, reps=200)
    stats = json.loads((tmp_path / "aggregate.json").read_text())
    assert stats["fast"]["rmse"]["iqm"] == pytest.approx(scipy.stats.trim_mean(a, 0.25), rel=1e-5)
    assert stats["slow"]["tracked"]["iqm"] == 0.0 and stats["DLS"]["rmse"]["n"] == 10
    assert stats["improvement"]["fast<slow rmse"]["p"] == pytest.approx(np.mean([[x < y for y in b] for x in a]) +
                                                                         0.5 * np.mean([[x == y for y in b] for x in a]))
    assert "| fast | 5 | 1002 (median) |" in table and (tmp_path / "tables.md").read_text().strip() == table.strip()


def test_tuned_report_time_table_reads_each_runs_curve_and_clock(tmp_path):
    """Time to 90 % tracked: the first validation evaluation at ≥ 0.9, an unreached run at its last (a lower
    bound, marked ≥), and the evaluation clock each learner's runs were on (seconds, or steps)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from tuned_report import aggregate

    _planted(tmp_path, "a", [0.004] * 5)
    _planted(tmp_path, "b", [0.004] * 5)
    for seed in range(5):
        curve = [(10.0, 0.2), (20.0, 0.95), (30.0, 1.0)]
        (tmp_path / f"a_seed{seed}" / "config.json").write_text(json.dumps({"eval_every": 100, "eval_every_s": 10.0}))
        (tmp_path / f"b_seed{seed}" / "config.json").write_text(
            json.dumps({"search": {"eval_every": 500, "eval_every_s": None}}))
        b_curve = [(40.0, 0.5), (80.0, 0.95 if seed < 2 else 0.6), (120.0, 0.8)]
        for name, rows in (("a", curve), ("b", b_curve)):
            text = "".join(json.dumps({"train_s": t, "tracked": k}) + "\n" for t, k in rows)
            (tmp_path / f"{name}_seed{seed}" / "metrics.jsonl").write_text(text)
    table = aggregate(tmp_path, reps=200)
    stats = json.loads((tmp_path / "aggregate.json").read_text())
    assert stats["a"]["time_to_90_tracked"]["iqm"] == pytest.approx(20.0)
    assert stats["b"]["time_to_90_tracked"]["reached"] == 2
    assert stats["b"]["time_to_90_tracked"]["iqm"] == pytest.approx((80 + 120 + 120) / 3, abs=0.01)  # 80 80 120 120 120, trimmed
    assert "| a | 10 s | 5 of 5 | 20 [" in table and "| b | 500 steps | 2 of 5 | ≥ 107 [" in table


def test_tuned_report_refuses_an_empty_folder_and_a_used_seed(tmp_path, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from tuned_report import main as report_main

    assert "no */test_eval.json" in one_line_error(capsys, report_main, ["--out", str(tmp_path), "--aggregate-only"])
    tune_json = tmp_path / "t.json"
    tune_json.write_text(json.dumps({"search": {"name": "x", "seed": 3, "space": {"td3.tau": {"uniform": [0.001, 0.01]}}},
                                     "best": {"params": {"td3.tau": 0.005}}}))
    assert "report on fresh seeds" in one_line_error(capsys, report_main, [str(tune_json), "--seeds", "3", "--out",
                                                                           str(tmp_path / "o")])
    bad_clock = [str(tune_json), "--seeds", "4", "--out", str(tmp_path / "o"), "--eval-every-s", "-5"]
    assert "eval_every_s must be" in one_line_error(capsys, report_main, bad_clock)
    assert not (tmp_path / "o").exists()  # refused before anything is written
