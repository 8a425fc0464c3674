"""`study` end to end on a tiny grid (Ray, rliable aggregates, resume after Ctrl-C, a failed trial),
its bad-input lines, and the stability study's perturbed start (the reference starts at home)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error

from envs import TrackingEnv
from envs.dls import DLSController
from envs.evaluation import run_episode
from envs.task import make_task
from structprior.errors import StructPriorError
from tools.study import grid_from_args, parser
from tools.study import main as study_main
from tools.study_plan import StudyGrid, plan

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
# 3 trials: seeds 0 and 1 train; seed 2's run directory is blocked by a file, so that trial fails
TINY = ["--actors", "mlp", "--seeds", "0", "1", "2", "--steps", "300", "--warmup", "100", "--eval-every", "150",
        "--eval-episodes", "1", "--num-envs", "4", "--checkpoint-every", "100", "--paths", "1", "--reps", "200",
        "--no-progress"]  # fmt: skip
BLOCKED = "iiwa_tracking_td3_mlp_seed2"


def study_proc(study: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.study", str(study), *TINY, *extra],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def block(study: Path) -> None:
    (study / "trials").mkdir(parents=True)
    (study / "trials" / BLOCKED).write_text("not a run directory\n")


def agg(study: Path) -> dict:
    return json.loads((study / "aggregate" / "aggregate.json").read_text())


def test_study_runs_aggregates_and_resumes_exactly(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    block(a)
    block(b)
    p = study_proc(a, "--workers", "2")
    out, err = p.communicate(timeout=600)  # a hang guard, not a speed test (benchmarks time the study)
    # the blocked trial fails, is reported, and the other two finish: exit 1, aggregate written
    assert p.returncode == 1, err[-2000:]
    assert f"trial {BLOCKED} failed" in err and "is a regular file" in err
    A = agg(a)
    assert A["trials"]["finished"] == ["iiwa_tracking_td3_mlp_seed0", "iiwa_tracking_td3_mlp_seed1"]
    assert A["trials"]["missing"] == [BLOCKED]
    g = A["groups"][0]
    assert (g["robot"], g["task"], g["algo"]) == ("iiwa", "tracking", "td3")
    for m in ("rmse", "return", "success"):
        e = g["final"]["mlp"][m]
        assert e["n"] == 2 and e["iqm_ci"][0] <= e["iqm"] <= e["iqm_ci"][1]
        assert e["mean_ci"][0] <= e["mean"] <= e["mean_ci"][1]
    assert g["dls"]["success"] == 1.0  # the DLS reference line, from reference.json
    assert len(g["stability"]["levels"]) == 5 and g["stability"]["dls"]["final_error"][-1] < 0.05
    figs = {f.name for f in (a / "aggregate" / "figures").iterdir()}
    for kind in ("curves", "fidelity", "stability", "stability_violins", "paths", "profiles"):
        assert f"{kind}_iiwa_tracking_td3.png" in figs and f"{kind}_iiwa_tracking_td3.json" in figs
    assert "| DLS reference |" in (a / "aggregate" / "tables.md").read_text()
    assert json.loads((a / "timing.json").read_text())["sessions"][0]["ray_init_s"] > 0
    # each trial is an ordinary run directory
    run = a / "trials" / "iiwa_tracking_td3_mlp_seed0"
    assert {"config.json", "checkpoint.pt", "metrics.jsonl", "reference.json", "study_eval.json"} <= {
        f.name for f in run.iterdir()
    }

    # the same study, one worker, Ctrl-C once the first trial has checkpointed: stops cleanly
    p = study_proc(b, "--workers", "1")
    first = b / "trials" / "iiwa_tracking_td3_mlp_seed0" / "checkpoint.pt"
    deadline = time.monotonic() + 120
    while not first.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err[-2000:]
    assert "interrupted" in err and "Traceback" not in err
    assert not (b / "trials" / "iiwa_tracking_td3_mlp_seed1" / "study_eval.json").exists()
    # the same command again: skips what finished, resumes the rest, same aggregates as uninterrupted
    p = study_proc(b, "--workers", "1")
    out, err = p.communicate(timeout=240)
    assert p.returncode == 1, err[-2000:]
    assert agg(b) == A
    assert (b / "aggregate" / "trials.csv").read_text() == (a / "aggregate" / "trials.csv").read_text()
    assert "2/3 trials finished, 1 failed" in err


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--actors", "mlp", "foo"], "unknown actor 'foo'"),
        (["--tasks", "tracking", "nope"], "unknown task 'nope'"),
        (["--algos", "ppo"], "unknown algo 'ppo'; known: td3, shac"),
        (["--seeds", "-1"], "seeds must be integers"),
        (["--actors", "gt", "gt"], "twice"),
        (["--robots", "no_such_robot"], "neither a registered robot"),
        (["--set", "no_such_field=1"], "unknown config field 'no_such_field'"),
        (["--steps", "0"], "steps must be an integer ≥ 1"),
    ],
)
def test_bad_grid_is_one_line(capsys, tmp_path, argv, expected):
    err = one_line_error(capsys, study_main, [str(tmp_path / "s"), *argv])
    assert expected in err and err.startswith("study: error:")
    assert not (tmp_path / "s").exists()  # refused before anything is written


def test_bad_config_and_study_dir(capsys, tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("actors = []\nseeds = [0]\n")
    assert "empty grid: no actors" in one_line_error(capsys, study_main, [str(tmp_path / "s"), "--config", str(empty)])
    bad = tmp_path / "bad.toml"
    bad.write_text("actors = [mlp\n")
    assert "is not valid TOML" in one_line_error(capsys, study_main, [str(tmp_path / "s"), "--config", str(bad)])
    js = tmp_path / "bad.json"
    js.write_text('{"actors": ["mlp"], "colour": 1}')
    assert "unknown setting 'colour'" in one_line_error(capsys, study_main, [str(tmp_path / "s"), "--config", str(js)])
    assert "is not a file" in one_line_error(
        capsys, study_main, [str(tmp_path / "s"), "--config", str(tmp_path / "missing.toml")]
    )
    f = tmp_path / "file"
    f.write_text("x")
    assert "is a file, not a folder" in one_line_error(capsys, study_main, [str(f), "--actors", "mlp"])
    assert "which is a file" in one_line_error(capsys, study_main, [str(f / "sub"), "--actors", "mlp"])
    assert "holds no study yet" in one_line_error(capsys, study_main, [str(tmp_path / "none")])


def test_grid_from_config_file_and_flags(tmp_path):
    cfg = tmp_path / "study.toml"
    cfg.write_text('actors = ["mlp", "gt"]\nseeds = [0, 42]\nsteps = 500\nset = {"td3.tau" = 0.01}\n')
    args = parser().parse_args([str(tmp_path / "s"), "--config", str(cfg), "--seeds", "1", "--set", "actor_lr=3e-4"])
    grid = grid_from_args(args)
    assert grid.actors == ("mlp", "gt") and grid.seeds == (1,) and grid.steps == 500
    assert grid.set == {"td3.tau": 0.01, "actor_lr": 3e-4}
    assert StudyGrid.from_dict(grid.to_dict()) == grid
    trials = plan(tmp_path / "s", grid)
    assert [t.name for t in trials] == ["iiwa_tracking_td3_mlp_seed1", "iiwa_tracking_td3_gt_seed1"]
    assert trials[0].total_steps == 500 and trials[0].config["td3"]["tau"] == 0.01
    assert trials[0].config["td3"]["actor_lr"] == 3e-4 and trials[0].config["seed"] == 1
    # the grid recorded in study.json must match a re-run's
    from tools.study_plan import settle_grid, write_study_file

    (tmp_path / "s").mkdir()
    write_study_file(tmp_path / "s", grid, trials)
    assert settle_grid(tmp_path / "s", None) == grid
    with pytest.raises(StructPriorError, match="other settings \\(steps: 500 there, 600 here\\)"):
        settle_grid(tmp_path / "s", StudyGrid.from_dict(grid.to_dict() | {"steps": 600}))


def test_grid_of_both_algorithms_trains_shac_in_the_twin(tmp_path):
    args = parser().parse_args([str(tmp_path / "s"), "--actors", "mlp", "--seeds", "0", "--algos", "td3", "shac",
                                "--steps", "2000", "--warmup", "500", "--batch-size", "64"])  # fmt: skip
    td3, shac = plan(tmp_path / "s", grid_from_args(args))
    assert (td3.name, shac.name) == ("iiwa_tracking_td3_mlp_seed0", "iiwa_tracking_shac_mlp_seed0")
    assert (td3.config["td3"]["warmup_steps"], td3.config["td3"]["batch_size"]) == (500, 64)
    assert (shac.config["td3"]["warmup_steps"], shac.config["td3"]["batch_size"]) != (500, 64)  # TD3's: not SHAC's
    assert (shac.config["sim"], shac.config["algo"], shac.total_steps) == ("kinematic", "shac", 2000)


def test_stability_start_is_off_the_reference():
    """The stability study perturbs the arm away from the reference: the line starts at the
    unperturbed home end-effector position (method §7), so there is an error to recover from."""
    env = TrackingEnv("iiwa", make_task("tracking"))
    try:
        obs0, info0 = env.reset(seed=7)
        home_ee = env.layout.get(obs0, "p_ee").astype(float)
        obs, info = env.reset(seed=7, options={"init_noise_std": 0.25})
        assert np.allclose(info["p_ref"], env.layout.get(obs, "p_ee"), atol=1e-6)  # default: from the start
        obs, info = env.reset(seed=7, options={"init_noise_std": 0.25, "reference_start": "home"})
        assert np.allclose(info["p_ref"], home_ee, atol=1e-5)  # the line starts at home ...
        assert np.linalg.norm(info["p_ref"] - env.layout.get(obs, "p_ee")) > 0.02  # ... the arm elsewhere
        with pytest.raises(StructPriorError, match="reference_start must be"):
            env.reset(seed=7, options={"reference_start": "elsewhere"})
        rec = run_episode(env, DLSController.for_env(env), 1_000_000, 0.25, reference_start="home")
        m = rec.metrics()
        a = rec.arrays()
        assert np.linalg.norm(a["p_ee"][0] - a["p_ref"][0]) > 0.02  # e_0 > 0
        assert m["recovery_step"] > 0 and m["final_error"] < 0.005 and m["stability_success"] == 1.0
    finally:
        env.close()


def test_a_study_killed_with_sigkill_leaves_no_ray_process_behind(tmp_path):
    """kill -9 of a study: its Ray (daemons, agents, workers) is gone within seconds, not the minute
    Ray's agents wait on their own (tools.reaper), and the trials' train processes stop by
    themselves with a checkpoint (PR_SET_PDEATHSIG)."""
    from tools.reaper import ray_of_group

    study = tmp_path / "s"
    argv = [a if a != "300" else "200000" for a in TINY]  # trials that outlive the kill
    p = subprocess.Popen([sys.executable, "-m", "tools.study", str(study), *argv], cwd=ROOT, env=ENV,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
    logs = study / "trials"
    try:
        t0 = time.monotonic()  # wait until a trial has saved a checkpoint: Ray, workers and train all run
        while not list(logs.glob("*/checkpoint.pt")) and time.monotonic() - t0 < 120:
            time.sleep(0.5)
        assert list(logs.glob("*/checkpoint.pt")), "no trial started within 120 s"
        assert ray_of_group(p.pid), "the study's Ray runs in its process group"
    finally:
        p.kill()
        p.wait()
    t0 = time.monotonic()
    while (ray_of_group(p.pid) or _trainers(study)) and time.monotonic() - t0 < 20:
        time.sleep(0.5)
    assert not ray_of_group(p.pid), "Ray processes outlived the study by 20 s"
    assert not _trainers(study), "a trial's train process outlived the study by 20 s"


def _trainers(study: Path) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and str(study).encode() in (d / "cmdline").read_bytes():
                out.append(int(d.name))
        except OSError:
            pass
    return out
