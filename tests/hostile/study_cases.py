"""Hostile inputs to `study` and its aggregation (issue 30): grid overrides, unbounded settings, study
files that lead out of the study or are malformed, and two studies on one folder. Every case is
refused before Ray starts or any trial trains."""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

from hostile import SECRET, Result, case, cli

TINY = ["--actors", "mlp", "--seeds", "0", "--steps", "200", "--warmup", "100", "--eval-episodes", "1",
        "--no-progress", "--workers", "1"]  # fmt: skip


def study(*args) -> Result:
    return cli("study", [*args])


def fake_study(tmp: Path, trials: list, finished: dict | None = None) -> Path:
    """A study folder whose study.json lists ``trials`` (as a run of the grid would write it)."""
    from tools.study_plan import SCHEMA, VERSION, StudyGrid

    d = tmp / "st"
    (d / "trials").mkdir(parents=True)
    (d / "logs").mkdir()
    doc = {"schema": SCHEMA, "version": VERSION, "grid": StudyGrid(actors=("mlp",)).to_dict(), "trials": trials}
    (d / "study.json").write_text(json.dumps(doc))
    for name, files in (finished or {}).items():
        (d / "trials" / name).mkdir()
        for f, text in files.items():
            (d / "trials" / name / f).write_text(text)
    return d


def nothing_written(tmp: Path, result: Result) -> str | None:
    return "a refused study wrote its folder" if (tmp / "st" / "study.json").exists() else None


@case(9, check=nothing_written)
def set_seed_overrides_the_grid(tmp: Path) -> Result:
    """Two trials named seed0/seed1 would both train seed 7: their intervals would be wrong."""
    return study(tmp / "st", *TINY, "--seeds", "0", "1", "--set", "seed=7")


@case(9, check=nothing_written)
def set_robot_overrides_the_grid(tmp: Path) -> Result:
    return study(tmp / "st", *TINY, "--set", "robot=panda")


@case(9, check=nothing_written)
def set_dotted_total_steps_overrides_the_grid(tmp: Path) -> Result:
    return study(tmp / "st", *TINY, "--set", "td3.total_steps=5")


@case(9, check=nothing_written)
def config_file_sets_the_task_variant(tmp: Path) -> Result:
    (tmp / "s.toml").write_text('actors = ["mlp"]\nset = { "task.variant" = "paper" }\n')
    return study(tmp / "st", "--config", tmp / "s.toml")


@case(9, check=nothing_written)
def toml_date_as_a_set_value(tmp: Path) -> Result:
    (tmp / "s.toml").write_text('actors = ["mlp"]\nset = { "td3.tau" = 1979-05-27 }\n')
    return study(tmp / "st", "--config", tmp / "s.toml")


@case(9, check=nothing_written)
def list_as_preset_in_toml(tmp: Path) -> Result:
    (tmp / "s.toml").write_text('actors = ["mlp"]\npreset = ["quick", "paper"]\n')
    return study(tmp / "st", "--config", tmp / "s.toml")


@case(9, check=nothing_written)
def reps_a_billion(tmp: Path) -> Result:
    """2000 resamples give intervals to ~1 %; 10⁹ would need gigabytes per statistic."""
    return study(tmp / "st", *TINY, "--reps", "1000000000")


@case(9, check=nothing_written)
def cpus_per_trial_inf(tmp: Path) -> Result:
    return study(tmp / "st", *TINY, "--cpus-per-trial", "inf")


@case(9, check=nothing_written)
def cpus_per_trial_1e12(tmp: Path) -> Result:
    return study(tmp / "st", *TINY, "--cpus-per-trial", "1e12")


@case(9, check=nothing_written)
def stability_episodes_unbounded(tmp: Path) -> Result:
    return study(tmp / "st", *TINY, "--stability-episodes", "100000000")


@case(9)
def aggregate_only_trial_name_leads_out(tmp: Path) -> Result:
    """A trial name from study.json becomes a path: ../../ must not reach files outside the study."""
    (tmp / "secret").mkdir()
    (tmp / "secret" / "study_eval.json").write_text(SECRET)
    d = fake_study(tmp, ["../../secret"])
    return study(d, "--aggregate-only")


@case(9)
def aggregate_only_non_string_trial_names(tmp: Path) -> Result:
    return study(fake_study(tmp, [1, {"a": 2}, None]), "--aggregate-only")


@case(9)
def aggregate_only_deeply_nested_study_file(tmp: Path) -> Result:
    d = fake_study(tmp, [])
    (d / "study.json").write_text("[" * 100_000 + "]" * 100_000)
    return study(d, "--aggregate-only")


@case(9)
def aggregate_only_trial_folder_is_a_symlink_out(tmp: Path) -> Result:
    (tmp / "elsewhere").mkdir()
    d = fake_study(tmp, ["iiwa_tracking_td3_mlp_seed0"])
    os.symlink(tmp / "elsewhere", d / "trials" / "iiwa_tracking_td3_mlp_seed0")
    return study(d, "--aggregate-only")


def _bad_trial(kind: str) -> dict:
    name = "iiwa_tracking_td3_mlp_seed0"
    ev = {"schema": "structprior.study_eval", "trial": name, "step": 200, "final": {}, "robot": "iiwa",
          "task": "tracking", "actor": "mlp", "seed": 0}  # fmt: skip
    from tools.study_plan import EVAL_SCHEMA, EVAL_VERSION

    ev |= {"schema": EVAL_SCHEMA, "version": EVAL_VERSION}
    metrics = {"step": 200, "rmse": 0.01, "success": 1.0}
    if kind == "strings":
        metrics |= {"rmse": "small", "success": "yes"}
    if kind == "missing":
        ev.pop("robot"), ev.pop("seed")
    files = {"study_eval.json": json.dumps(ev), "metrics.jsonl": json.dumps(metrics) + "\n", "config.json": "{}"}
    if kind == "nested":
        files["study_eval.json"] = "[" * 100_000 + "]" * 100_000
        files["reference.json"] = "[" * 100_000 + "]" * 100_000
    return {name: files}


@case(9)
def aggregate_only_strings_for_numbers_in_metrics(tmp: Path) -> Result:
    """A hand-edited metrics.jsonl: the trial does not count as finished, one line says none has."""
    trial = _bad_trial("strings")
    return study(fake_study(tmp, list(trial), trial), "--aggregate-only")


@case(9)
def aggregate_only_study_eval_missing_keys(tmp: Path) -> Result:
    trial = _bad_trial("missing")
    return study(fake_study(tmp, list(trial), trial), "--aggregate-only")


@case(9)
def aggregate_only_deeply_nested_trial_files(tmp: Path) -> Result:
    trial = _bad_trial("nested")
    return study(fake_study(tmp, list(trial), trial), "--aggregate-only")


@case(9)
def two_studies_on_one_folder(tmp: Path) -> Result:
    """While one study holds the folder (its lock), a second is refused: it would delete .stop."""
    d = tmp / "st"
    (d / "trials").mkdir(parents=True)
    fd = os.open(d / ".study.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.pwrite(fd, b"4242\n", 0)
        (d / ".stop").write_text("")
        r = study(d, *TINY)
    finally:
        os.close(fd)
    if not (d / ".stop").exists():
        return Result(1, err="the second study deleted the first one's .stop")
    return r
