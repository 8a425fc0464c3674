"""The pretrained robot-agnostic GT that ships in the package (issue 29, item 1; tools/pretrained.py):
an actor-only file, unpacked once per machine into a run directory that ``evaluate``, ``train
--init-from`` and ``structprior export`` read under the name ``pretrained``."""

from __future__ import annotations

import json

import pytest
import torch

import robots
from agents.actors import AGNOSTIC_ACTORS
from agents.checkpoint import CHECKPOINT_NAME, load_checkpoint
from structprior.errors import StructPriorError
from tests.conftest import one_line_error
from tools import pretrained as P
from tools.evaluate import main as evaluate_main
from tools.train import main as train_main


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "structprior" / "pretrained"


def test_the_shipped_file_is_an_actor_alone_that_unpacks_with_this_machines_arms(cache):
    assert P.FILE.stat().st_size < 5 * 2**20  # "a few MB"
    shipped = load_checkpoint(P.FILE)  # digest and finite values checked
    assert shipped["config"]["actor"] in AGNOSTIC_ACTORS
    assert set(shipped["agent"]) == {"actor"} and "buffer" not in shipped and shipped["config"]["robot_spec"] is None
    info = shipped["pretrained"]
    assert info["registered"] and set(info["registered"]) <= set(robots.names()) <= set(info["trained_on"])
    run = P.pretrained_run()
    assert run.parent == cache
    cfg = json.loads((run / "config.json").read_text())
    assert [s["name"] for s in cfg["robot_spec"]] == info["registered"]
    assert all(robots.RobotSpec.from_dict(s).urdf.is_file() for s in cfg["robot_spec"])  # this machine's paths
    unpacked = load_checkpoint(run)
    assert all(torch.equal(unpacked["agent"]["actor"][k], v) for k, v in shipped["agent"]["actor"].items())
    stamp = (run / CHECKPOINT_NAME).stat().st_mtime_ns
    assert P.pretrained_run() == run and (run / CHECKPOINT_NAME).stat().st_mtime_ns == stamp  # unpacked once


def test_evaluate_pretrained_tracks_a_training_arm_and_runs_zero_shot_on_another(cache, capsys):
    assert evaluate_main(["pretrained", "--robot", "iiwa,so101", "--episodes", "1"]) == 0
    out = json.loads((P.pretrained_run() / "evaluation.json").read_text())
    iiwa, so101, kind = out["robots"]["iiwa"], out["robots"]["so101"], out["actor"]
    assert iiwa["seen"] and not so101["seen"] and "zero-shot" in capsys.readouterr().out
    assert iiwa["metrics"][kind]["rmse"]["mean"] < 0.02  # an untrained or damaged actor misses by decimetres
    assert 0 <= so101["metrics"][kind]["rmse"]["mean"] < 1.0


def test_train_init_from_pretrained_starts_a_new_arm_from_its_actor(cache, tmp_path):
    out = tmp_path / "tuned"
    # TD3 in the twin with the warm-up over the whole run: no update, so the actor is still the source's
    argv = ["--init-from", "pretrained", "--robot", "so101", "--preset", "quick", "--task", "tracking", "--sim",
            "kinematic", "--steps", "100", "--warmup", "100", "--eval-episodes", "1", "--device", "cpu",
            "--out", str(out)]  # fmt: skip
    assert train_main(argv) == 0
    src = load_checkpoint(P.pretrained_run())
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["actor"] == src["config"]["actor"] and cfg["init_from"]["sha256"] == src["digest"]["sha256"]
    assert "critic" not in cfg["init_from"]  # the file ships no critic to start
    mine = load_checkpoint(out)["agent"]["actor"]
    assert all(torch.equal(mine[k], v) for k, v in src["agent"]["actor"].items())


def test_ship_round_trips_the_actor(cache, tmp_path):
    again = tmp_path / "ugt.pt"
    info = P.ship(P.pretrained_run(), again)
    a, b = load_checkpoint(again), load_checkpoint(P.FILE)
    assert info["registered"] == b["pretrained"]["registered"] and set(a["agent"]) == {"actor"}
    assert all(torch.equal(a["agent"]["actor"][k], v) for k, v in b["agent"]["actor"].items())


def test_ship_can_drop_the_null_space_motion(cache, tmp_path):
    again = tmp_path / "hand.pt"
    P.ship(P.pretrained_run(), again, null_space=False)
    assert load_checkpoint(again)["config"]["net"]["null_space"] is False
    assert load_checkpoint(P.pretrained_run(again))["config"]["net"]["null_space"] is False


def test_refusals_are_one_line(cache, tmp_path, capsys, monkeypatch):
    with pytest.raises(StructPriorError, match="is not installed"):
        P.pretrained_run(tmp_path / "nowhere.pt")
    sha = load_checkpoint(P.FILE)["digest"]["sha256"][:16]
    cache.mkdir(parents=True)
    (cache / sha).write_text("a file where the run directory goes")
    err = one_line_error(capsys, evaluate_main, ["pretrained", "--episodes", "1"])
    assert "is not a directory" in err and "move it away" in err
    (cache / sha).unlink()
    tampered = tmp_path / "tampered.pt"
    tampered.write_bytes(P.FILE.read_bytes()[:-200])
    monkeypatch.setattr(P, "FILE", tampered)
    assert "is damaged" in one_line_error(capsys, evaluate_main, ["pretrained", "--episodes", "1"])


def test_ship_refuses_a_single_arm_actor_in_one_line(tmp_path, capsys):
    run = tmp_path / "gt"
    argv = ["--robot", "iiwa", "--preset", "quick", "--task", "tracking", "--steps", "50", "--warmup", "50",
            "--eval-episodes", "1", "--device", "cpu", "--out", str(run)]  # fmt: skip
    assert train_main(argv) == 0
    err = one_line_error(capsys, P.main, ["ship", str(run), "--out", str(tmp_path / "x.pt")])
    assert "actor 'gt'" in err and "robot-agnostic" in err and not (tmp_path / "x.pt").exists()
