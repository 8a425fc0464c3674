"""`train` / `evaluate` end to end on tiny configs: outputs, exact resume after a kill, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import on_quick, one_line_error
from conftest import quick_train as train_main

from agents import NetConfig, make_actor
from agents.checkpoint import load_checkpoint
from structprior.layout import ObsLayout
from structprior.prior import StructuralPrior
from tools.evaluate import main as evaluate_main

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--steps", "1200", "--warmup", "200", "--batch-size", "32", "--eval-every", "600", "--eval-episodes", "1"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


def train_proc(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.train", "--device", "cpu", *on_quick(list(args))],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def final_actor(run: Path) -> dict:
    return load_checkpoint(run)["agent"]["actor"]


def kill_and_resume(tmp_path: Path, common: list[str], kill_after: int, total: int) -> tuple[Path, Path]:
    """Train ``common`` to the end in ref/; train it again in killed/, SIGKILL it once a checkpoint
    of step ≥ ``kill_after`` is on disk, then ``--resume`` it to the end. Returns (ref, killed)."""
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    p = train_proc("--out", str(ref), *common)
    assert p.wait(timeout=300) == 0, p.stderr.read()[-2000:]
    p = train_proc("--out", str(killed), *common)
    t0 = time.time()
    while time.time() - t0 < 300:
        if (killed / "checkpoint.pt").exists() and load_checkpoint(killed)["step"] >= kill_after:
            break
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert kill_after <= load_checkpoint(killed)["step"] < total  # killed mid-run, not after the end
    p = train_proc("--resume", str(killed))
    assert p.wait(timeout=300) == 0, p.stderr.read()[-2000:]
    return ref, killed


def test_tiny_gt_run_writes_metrics_checkpoint_and_evaluates(tmp_path, capsys):
    run = tmp_path / "gt"
    args = ["--steps", "600", "--warmup", "200", "--batch-size", "32", "--eval-every", "600", "--eval-episodes", "2"]
    code = train_main(["--actor", "gt", "--device", "cpu", "--out", str(run), *args])
    assert code == 0
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [600] and {"success", "rmse", "max_deviation", "negative_dV_ratio"} <= set(
        rows[0]
    )
    assert json.loads((run / "reference.json").read_text())["success"]["mean"] == 1.0
    assert json.loads((run / "config.json").read_text())["td3"]["batch_size"] == 32
    ck = load_checkpoint(run, robot="iiwa", actor="gt")
    assert ck["step"] == 600 and ck["buffer"]["size"] == 600
    capsys.readouterr()
    assert evaluate_main([str(run), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "dls" in out and "rmse" in out and (run / "evaluation.json").exists()


def test_killed_run_resumes_to_identical_weights(tmp_path):
    common = ["--actor", "mlp", "--checkpoint-every", "400", *TINY]
    ref, killed = kill_and_resume(tmp_path, common, kill_after=400, total=1200)
    a, b = final_actor(ref), final_actor(killed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    rows = [json.loads(x)["step"] for x in (killed / "metrics.jsonl").read_text().splitlines()]
    assert rows == [600, 1200]  # no duplicated evaluation lines after the resume


def test_sigint_saves_at_episode_end(tmp_path):
    run = tmp_path / "int"
    long = ["--steps", "100000", "--warmup", "200", "--batch-size", "32", "--eval-every", "100000"]
    p = train_proc("--out", str(run), "--actor", "mlp", "--checkpoint-every", "100000", *long)
    t0 = time.time()
    while not (run / "reference.json").exists() and time.time() - t0 < 120:
        time.sleep(0.05)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=120) == 130
    ck = load_checkpoint(run)
    assert ck["step"] % 200 == 0 and 0 < ck["step"] < 100000
    assert "--resume" in p.stderr.read()


def _err(capsys, argv, main=train_main) -> str:
    return one_line_error(capsys, main, argv)


def test_bad_runs_and_checkpoints(tmp_path, capsys):
    assert "not a run directory" in _err(capsys, ["--resume", str(tmp_path / "missing")])
    half = tmp_path / "half"
    half.mkdir()
    (half / "config.json").write_text("{}")
    assert "not a valid run config" in _err(capsys, ["--resume", str(half)])
    (half / "notes.txt").write_text("mine")  # not a run directory: never reused as one
    assert "did not write" in _err(capsys, ["--out", str(half), "--steps", "10"])
    assert (half / "config.json").read_text() == "{}"  # nothing overwritten
    assert "no checkpoint" in _err(capsys, [str(tmp_path / "nope")], evaluate_main)


class Evil:
    def __reduce__(self):
        return (os.system, (f"touch {Evil.marker}",))


def test_code_running_pickle_is_refused(tmp_path, capsys):
    Evil.marker = tmp_path / "pwned"
    torch.save({"schema": "structprior.checkpoint", "x": Evil()}, tmp_path / "checkpoint.pt")
    err = _err(capsys, [str(tmp_path)], evaluate_main)
    assert "refused" in err and not Evil.marker.exists()


def test_checkpoint_of_other_robot_or_schema(tmp_path, capsys):
    run = tmp_path / "r"
    assert (
        train_main(
            [
                "--actor",
                "mlp",
                "--device",
                "cpu",
                "--out",
                str(run),
                "--steps",
                "200",
                "--warmup",
                "200",
                "--eval-episodes",
                "1",
            ]
        )
        == 0
    )
    assert "robot 'iiwa', not 'panda'" in _err(capsys, ["--resume", str(run), "--robot", "panda"])
    assert "actor 'mlp', not 'gt'" in _err(capsys, ["--resume", str(run), "--actor", "gt"])
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    ck["version"] = 7
    torch.save(ck, tmp_path / "v7.pt")
    assert "schema version 7" in _err(capsys, [str(tmp_path / "v7.pt")], evaluate_main)


@pytest.mark.parametrize("bad", [["--steps", "0"], ["--robot", "kuka"]])
def test_bad_options(bad, tmp_path, capsys):
    _err(capsys, ["--out", str(tmp_path / "x"), *bad])


def test_kinematic_training_resumes_exactly_and_evaluates_in_pybullet(tmp_path):
    common = [
        "--actor",
        "mlp",
        "--sim",
        "kinematic",
        "--num-envs",
        "8",
        "--steps",
        "2400",
        "--warmup",
        "400",
        "--batch-size",
        "32",
        "--eval-every",
        "1200",
        "--eval-episodes",
        "1",
        "--checkpoint-every",
        "800",
    ]
    ref, killed = kill_and_resume(tmp_path, common, kill_after=800, total=2400)
    a, b = final_actor(ref), final_actor(killed)
    assert all(torch.equal(a[k], b[k]) for k in a)
    rows = [json.loads(x) for x in (ref / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows][-1] == 2400 and "rmse" in rows[0]  # PyBullet evaluation rows


def test_compiled_kinematic_run_saves_plain_weights_that_evaluate(tmp_path, capsys):
    run = tmp_path / "compiled"
    args = ["--actor", "mlp", "--sim", "kinematic", "--num-envs", "8", "--compile", "--out", str(run)]
    p = train_proc(*args, "--steps", "1600", "--warmup", "400", "--batch-size", "32", "--eval-every", "1600")
    assert p.wait(timeout=400) == 0, p.stderr.read()[-2000:]
    ck = load_checkpoint(run, robot="iiwa", actor="mlp")
    assert ck["config"]["compile"] and ck["step"] == 1600
    layout = ObsLayout.from_dict(ck["layout"])
    plain = make_actor("mlp", StructuralPrior.from_dict(ck["prior"]), NetConfig(), ck["a_max"], layout)
    assert set(ck["agent"]["actor"]) == set(plain.state_dict())  # no torch.compile wrapper prefixes
    capsys.readouterr()
    assert evaluate_main([str(run), "--episodes", "1"]) == 0
    assert "rmse" in capsys.readouterr().out


def test_evaluate_targets_validation_or_test_and_test_use_is_logged(tmp_path, capsys, monkeypatch):
    """Three disjoint target sets (issue 26): train evaluates on validation; evaluate --targets test
    scores other targets and appends the use to the test log."""
    import tools.common
    import tools.evaluate as ev
    from envs.evaluation import TARGET_SET_SIZE, TARGET_SETS

    lo = sorted(TARGET_SETS.values())
    assert lo[0] + TARGET_SET_SIZE <= lo[1] and lo[1] + TARGET_SET_SIZE <= 2**32  # disjoint, below training's
    log = tmp_path / "test_log.jsonl"
    monkeypatch.setattr(tools.common, "TEST_LOG", log)
    run = tmp_path / "r"
    assert train_main(["--actor", "mlp", "--device", "cpu", "--out", str(run), "--steps", "200", "--warmup", "200",
                       "--eval-episodes", "2", "--eval-every", "200"]) == 0  # fmt: skip
    row = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    assert row["target_seed0"] == TARGET_SETS["validation"] and "tracked" in row
    assert ev.main([str(run), "--episodes", "2"]) == 0 and not log.exists()
    val = json.loads((run / "evaluation.json").read_text())
    assert val["targets"] == "validation"
    assert ev.main([str(run), "--episodes", "2", "--targets", "test"]) == 0
    test = json.loads((run / "evaluation.json").read_text())
    assert test["targets"] == "test" and test["metrics"]["dls"] != val["metrics"]["dls"]
    assert json.loads(log.read_text())["command"][-2:] == ["--targets", "test"]
    ref = json.loads((run / "reference.json").read_text())  # DLS on what training evaluated on
    assert val["metrics"]["dls"]["rmse"]["mean"] == pytest.approx(ref["rmse"]["mean"], rel=1e-9)


def test_a_new_run_refused_under_its_lock_leaves_no_folder(tmp_path, capsys, monkeypatch):
    """A refusal after the run folder was made (under the lock: the --init-from source re-read, the
    trainer built) removes the folder it made, lock file and all; a folder that existed stays."""
    import tools.train as tr
    from structprior.errors import StructPriorError

    def refuse(*a, **k):
        raise StructPriorError("refused after the folder was made")

    monkeypatch.setattr(tr, "start", refuse)
    argv = ["--actor", "mlp", "--device", "cpu", "--steps", "200", "--warmup", "200", "--eval-episodes", "1"]
    new = tmp_path / "new"
    assert "refused after the folder was made" in one_line_error(capsys, train_main, [*argv, "--out", str(new)])
    assert not new.exists()
    old = tmp_path / "old"
    old.mkdir()
    one_line_error(capsys, train_main, [*argv, "--out", str(old)])
    assert old.is_dir() and not any(p.name != ".train.lock" for p in old.iterdir())
