"""`train --algo shac` and `train --init-from` end to end on tiny runs: logs, checkpoints, exact
resume after a kill, evaluation in PyBullet, Rerun, fine-tuning a SHAC actor with TD3, bad input."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import one_line_error
from conftest import quick_train as train_main
from test_train_cli import final_actor, kill_and_resume

from agents.checkpoint import load_checkpoint
from tools.evaluate import main as evaluate_main

# h·E = 8·8 = 64 transitions per window
SHAC = ["--algo", "shac", "--task", "tracking", "--num-envs", "8", "--set", "shac.horizon=8", "--eval-episodes", "1"]


def rows(path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


def test_shac_run_logs_checkpoints_and_evaluates_in_pybullet(tmp_path, capsys):
    run = tmp_path / "shac"
    argv = ["--actor", "gnn", "--device", "cpu", "--out", str(run), *SHAC, "--steps", "1000", "--eval-every", "512"]
    assert train_main([*argv, "--rerun"]) == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["algo"] == "shac" and cfg["sim"] == "kinematic" and cfg["shac"]["horizon"] == 8
    metrics = rows(run / "metrics.jsonl")
    # windows end at multiples of 64: evaluations at the first window past 512, and at the end (1024)
    assert [r["step"] for r in metrics] == [512, 1024]
    assert all(0 < r["train_s"] <= r["wall_s"] for r in metrics) and "rmse" in metrics[0]
    episodes = rows(run / "episodes.jsonl")
    assert episodes and {"return", "actor_loss", "critic_loss", "grad_norm"} <= set(episodes[-1])
    assert sum(e["episodes"] for e in episodes) == episodes[-1]["episode"]
    ck = load_checkpoint(run, robot="iiwa", actor="gnn")
    assert ck["step"] == 1024 and ck["buffer"] is None and ck["agent"]["windows"] == 16
    assert (run / "recording.rrd").stat().st_size > 0
    capsys.readouterr()
    assert evaluate_main([str(run), "--episodes", "1"]) == 0
    assert "rmse" in capsys.readouterr().out
    assert json.loads((run / "evaluation.json").read_text())["followable"] is False
    assert evaluate_main([str(run), "--episodes", "1", "--followable"]) == 0  # recorded: what was measured
    assert json.loads((run / "evaluation.json").read_text())["followable"] is True


def test_a_run_without_critic_fit_logs_strict_json(tmp_path):
    """critic_iterations = 0 (no value fit) leaves critic_loss out of episodes.jsonl instead of
    writing NaN, which strict JSON readers refuse."""
    run = tmp_path / "nocritic"
    argv = ["--actor", "mlp", "--device", "cpu", "--out", str(run), *SHAC, "--steps", "640", "--eval-every", "100000"]
    assert train_main([*argv, "--set", "shac.critic_iterations=0", "--set", "shac.bootstrap_grad=0"]) == 0

    def refuse(name):
        raise ValueError(name)

    episodes = [json.loads(x, parse_constant=refuse) for x in (run / "episodes.jsonl").read_text().splitlines()]
    assert episodes and all("critic_loss" not in e and "actor_loss" in e for e in episodes)


def test_killed_shac_run_resumes_to_identical_weights(tmp_path):
    common = ["--actor", "mlp", *SHAC, "--steps", "2048", "--eval-every", "1024", "--checkpoint-every", "512"]
    ref, killed = kill_and_resume(tmp_path, common, kill_after=512, total=2048)
    a, b = load_checkpoint(ref)["agent"], load_checkpoint(killed)["agent"]
    for net in ("actor", "critic", "critic_target"):
        assert all(torch.equal(a[net][k], b[net][k]) for k in a[net]), net
    strip = ("wall_s", "train_s")
    ra, rb = ([{k: v for k, v in r.items() if k not in strip} for r in rows(d / "metrics.jsonl")] for d in (ref, killed))
    assert ra == rb and [r["step"] for r in ra] == [1024, 2048]


def test_minutes_ends_the_session_with_a_checkpoint_that_resumes(tmp_path, capsys):
    run = tmp_path / "timed"
    argv = ["--actor", "mlp", "--device", "cpu", "--out", str(run), *SHAC, "--steps", "10000000"]
    assert train_main([*argv, "--eval-every", "10000000", "--minutes", "0.02"]) == 0
    out = capsys.readouterr().out
    at = load_checkpoint(run)["step"]
    assert 0 < at < 10_000_000 and f"--minutes reached at step {at}" in out and "--resume" in out
    assert rows(run / "metrics.jsonl")[-1]["step"] == at  # a timed session ends with an evaluation
    assert train_main(["--resume", str(run), "--steps", str(at + 128)]) == 0
    assert load_checkpoint(run)["step"] == at + 128


def test_td3_fine_tune_starts_from_the_shac_actor(tmp_path):
    src, tuned = tmp_path / "src", tmp_path / "tuned"
    assert train_main(["--actor", "gt", "--device", "cpu", "--out", str(src), *SHAC, "--steps", "256"]) == 0
    # warm-up covers the whole run: TD3 makes no update, so the actor must be the source's
    argv = ["--init-from", str(src), "--task", "tracking", "--sim", "kinematic", "--num-envs", "4", "--device", "cpu"]
    tail = ["--steps", "200", "--warmup", "200", "--eval-every", "200", "--eval-episodes", "1", "--out", str(tuned)]
    assert train_main([*argv, *tail]) == 0
    cfg = json.loads((tuned / "config.json").read_text())
    assert cfg["algo"] == "td3" and cfg["actor"] == "gt" and cfg["init_from"]["run"] == str(src)
    assert cfg["init_from"]["sha256"] == load_checkpoint(src)["digest"]["sha256"]
    a, b = final_actor(src), load_checkpoint(tuned)["agent"]
    for net in ("actor", "actor_target"):
        assert all(torch.equal(a[k], b[net][k]) for k in a), net


def test_shac_fine_tune_starts_the_value_critic_too_when_it_fits(tmp_path):
    src = tmp_path / "src"
    assert train_main(["--actor", "mlp", "--device", "cpu", "--out", str(src), *SHAC, "--steps", "128"]) == 0
    source = load_checkpoint(src)["agent"]
    # critic_iterations=0: the critic is never fitted here, so it must still be the source's
    tail = ["--steps", "64", "--eval-every", "64", "--set", "shac.critic_iterations=0"]
    for name, extra, taken in (("same", [], True), ("wider", ["--set", "shac.critic_hidden=64"], False)):
        run = tmp_path / name
        assert train_main(["--init-from", str(src), "--device", "cpu", "--out", str(run), *SHAC, *tail, *extra]) == 0
        assert json.loads((run / "config.json").read_text())["init_from"].get("critic", False) is taken
        if taken:
            tuned = load_checkpoint(run)["agent"]
            assert all(torch.equal(source["critic"][k], tuned["critic"][k]) for k in source["critic"])
            assert tuned["obs_rms"]["count"] > source["obs_rms"]["count"]  # the statistics go on from the source's


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--algo", "shac", "--sim", "pybullet"], "use sim kinematic"),
        (["--algo", "shac", "--batch-size", "32"], "--batch-size is a TD3 setting"),
        (["--algo", "shac", "--set", "shac.horizon=0"], "shac.horizon must be"),
        (["--algo", "shac", "--set", "shac.betas=[1, 2]"], "shac.betas must be two numbers"),
        (["--minutes", "0"], "--minutes must be a positive"),
        (["--init-from", "nowhere"], "is not a trained run"),
    ],
)
def test_bad_algo_options_are_one_line(argv, says, tmp_path, capsys):
    err = one_line_error(capsys, train_main, [*argv, "--out", str(tmp_path / "r")])
    assert says in err
    assert not (tmp_path / "r" / "config.json").exists()


def test_init_from_an_unfit_run_is_refused_before_anything_is_written(tmp_path, capsys):
    src = tmp_path / "src"
    assert train_main(["--actor", "mlp", "--device", "cpu", "--out", str(src), *SHAC, "--steps", "128"]) == 0
    for extra, says in (
        (["--actor", "gt"], "its actor differs"),
        (["--task", "paper"], "its observation layout"),
        (["--robot", "panda"], "its robot differs"),
        (["--set", "net.mlp_hidden=32"], "its networks"),
    ):
        out = tmp_path / "new"
        err = one_line_error(capsys, train_main, ["--init-from", str(src), "--task", "tracking", *extra, "--out", str(out)])
        assert says in err, err
        assert not out.exists() or not any(out.iterdir())
    err = one_line_error(capsys, train_main, ["--resume", str(src), "--init-from", str(src)])
    assert "--init-from cannot change" in err


def test_init_from_takes_the_sources_networks_and_task(tmp_path):
    """A source trained with other networks and task settings than the preset's (--set net.*, task.*)
    starts a run with no flags; --task given names the task afresh."""
    src = tmp_path / "src"
    assert train_main(["--actor", "mlp", "--device", "cpu", "--out", str(src), *SHAC, "--steps", "128",
                       "--set", "net.mlp_hidden=32", "--set", "task.followable=true"]) == 0  # fmt: skip
    bare = [a for a in SHAC if a not in ("--task", "tracking")]
    for flags, followable in (([], True), (["--task", "tracking"], False)):
        out = tmp_path / f"ft{len(flags)}"
        assert train_main(["--init-from", str(src), "--device", "cpu", "--out", str(out), *bare, *flags,
                           "--steps", "128"]) == 0  # fmt: skip
        cfg = json.loads((out / "config.json").read_text())
        assert cfg["net"]["mlp_hidden"] == 32 and cfg["task"]["followable"] is followable


def test_init_from_a_damaged_checkpoint_is_one_line(tmp_path, capsys):
    src = tmp_path / "src"
    assert train_main(["--actor", "mlp", "--device", "cpu", "--out", str(src), *SHAC, "--steps", "128"]) == 0
    ck = src / "checkpoint.pt"
    data = bytearray(ck.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte in the middle
    ck.write_bytes(bytes(data))
    err = one_line_error(capsys, train_main, ["--init-from", str(src), "--task", "tracking", "--out", str(tmp_path / "n")])
    assert "checkpoint" in err and ("damaged" in err or "digest" in err), err


def test_init_from_a_run_whose_config_is_a_pipe_does_not_hang(tmp_path, capsys):
    import os

    src = tmp_path / "src"
    src.mkdir()
    os.mkfifo(src / "config.json")
    (src / "checkpoint.pt").write_bytes(b"PK")
    err = one_line_error(capsys, train_main, ["--init-from", str(src), "--out", str(tmp_path / "n")])
    assert "not a regular file" in err
