"""`train --robot ARM` with no other flag trains the `track` preset: the measured tracking recipe
(SHAC in the twin, no value function, tracking task), named in tools.config, with no default
written by the CLI itself (issue 25, item 2)."""

from __future__ import annotations

import json

from conftest import one_line_error

from agents.shac import SHACConfig
from envs.task import make_task
from tools.config import DEFAULT_PRESET, PRESETS, SHAC_ON_TD3
from tools.run_dir import default_out
from tools.train import main as train_main
from tools.train import new_config, parser


def config(*argv: str):
    return new_config(parser().parse_args(["--device", "cpu", *argv]))


def test_no_flags_is_the_track_recipe():
    cfg = config()
    assert DEFAULT_PRESET == "track" and cfg.preset == "track"
    assert (cfg.robot, cfg.actor, cfg.algo, cfg.sim, cfg.num_envs) == ("iiwa", "gt", "shac", "kinematic", 16)
    assert cfg.task == make_task("tracking")
    assert cfg.shac == SHACConfig(horizon=8, bootstrap_grad=0.0, critic_iterations=0, actor_lr=2e-4)
    assert cfg.total_steps == 100_000 and cfg.eval_episodes == 20 and cfg.prior == "urdf"
    assert str(default_out(cfg)) == "runs/iiwa_gt_track_seed0"


def test_preset_config_equals_the_table_entry():
    """Everything but the resolved robot comes from the preset: the CLI adds no default of its own."""
    cfg = config()
    want = PRESETS["track"].to_dict()
    got = cfg.to_dict()
    got.pop("robot_spec"), want.pop("robot_spec")
    assert got == want


def test_td3_on_the_track_preset_and_shac_on_quick():
    td3 = config("--algo", "td3")
    assert (td3.algo, td3.sim, td3.num_envs, td3.task.variant) == ("td3", "kinematic", 16, "tracking")
    assert td3.td3.batch_size == 128 and td3.total_steps == 100_000
    shac = config("--preset", "quick", "--algo", "shac")
    assert (shac.sim, shac.num_envs, shac.total_steps) == ("kinematic", 16, SHAC_ON_TD3["total_steps"])
    assert shac.shac == SHACConfig() and shac.task.variant == "paper"
    assert str(default_out(config("--preset", "quick", "--task", "tracking"))) == "runs/iiwa_gt_quick_tracking_seed0"
    assert str(default_out(config("--task", "paper"))) == "runs/iiwa_gt_track_paper_seed0"


def test_flags_override_the_preset():
    cfg = config("--steps", "5000", "--num-envs", "4", "--set", "shac.horizon=4", "--seed", "3")
    assert (cfg.total_steps, cfg.num_envs, cfg.shac.horizon, cfg.seed) == (5000, 4, 4, 3)
    assert cfg.shac.actor_lr == 2e-4  # the rest of the recipe stays
    pyb = config("--algo", "td3", "--sim", "pybullet")
    assert (pyb.sim, pyb.num_envs) == ("pybullet", 1)


def test_several_arms_get_an_env_each_at_least():
    assert config("--actor", "ugt", "--robot", "iiwa,panda,ur5").num_envs == 16  # the preset's
    # the quick preset has one env; in the twin each arm needs one (MultiRobotTwinEnv refuses fewer)
    cfg = config("--preset", "quick", "--actor", "ugt", "--robot", "iiwa,panda,ur5", "--task", "tracking")
    assert (cfg.sim, cfg.num_envs) == ("kinematic", 3)


def test_a_td3_flag_on_the_default_names_the_way_to_td3(capsys):
    err = one_line_error(capsys, train_main, ["--warmup", "100", "--out", "/nonexistent/never"])
    assert err.endswith(
        "--warmup is a TD3 setting, which SHAC does not read; preset track trains SHAC (for TD3 add --algo td3); "
        "SHAC's settings are shac.* (train --settings lists them)"
    )


def test_default_run_trains_and_records_its_preset(tmp_path):
    run = tmp_path / "run"
    argv = ["--device", "cpu", "--threads", "1", "--steps", "256", "--eval-every", "256", "--eval-episodes", "1"]
    assert (
        train_main([*argv, "--out", str(run), "--set", "d_model=32", "--set", "ff_dim=32", "--set", "head_hidden=32"])
        == 0
    )
    cfg = json.loads((run / "config.json").read_text())
    assert (cfg["preset"], cfg["algo"], cfg["task"]["variant"], cfg["shac"]["horizon"]) == (
        "track",
        "shac",
        "tracking",
        8,
    )
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] >= 256 and 0.0 <= rows[-1]["success"] <= 1.0
