"""Hostile settings for the newer learners and run inputs (issue 30): a SHAC window too large for
memory, a diverging run, TD3 settings under SHAC, --init-from given a checkpoint file, one arm
under two names. Each ends in one line before any harm, or as a user would expect."""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

import torch

import robots
from hostile import Result, api, case, cli
from hostile.run_cases import run_copy

SHAC = ["--preset", "quick", "--algo", "shac", "--actor", "mlp", "--device", "cpu", "--threads", "1",
        "--num-envs", "4", "--eval-episodes", "1", "--set", "mlp_hidden=32"]  # fmt: skip


def _no_run_folder(tmp: Path, result: Result) -> str | None:
    return "a refused run left its folder" if (tmp / "run").exists() else None


@case(11, check=_no_run_folder)
def shac_window_past_memory(tmp: Path) -> Result:
    """h = 100000 is inside shac.horizon's range; × 16 envs its one graph would exhaust memory."""
    return cli("train", [*SHAC, "--num-envs", "16", "--set", "shac.horizon=100000", "--out", tmp / "run"])


def _no_nan_checkpoint(tmp: Path, result: Result) -> str | None:
    ck = tmp / "run" / "checkpoint.pt"
    if not ck.exists():
        return None
    sd = torch.load(ck, weights_only=True)["agent"]
    from agents.checkpoint import non_finite

    return None if non_finite(sd) is None else "a checkpoint holding NaN/inf was written"


@case(11, check=_no_nan_checkpoint)
def shac_reward_scale_1e308(tmp: Path) -> Result:
    """The run diverges at once: it stops with one line and writes no checkpoint of NaNs."""
    return cli("train", [*SHAC, "--set", "shac.reward_scale=1e308", "--steps", "256", "--eval-every", "128",
                         "--checkpoint-every", "128", "--out", tmp / "run"])  # fmt: skip


@case(11, check=_no_run_folder)
def td3_setting_under_shac(tmp: Path) -> Result:
    return cli("train", [*SHAC, "--set", "td3.tau=0.1", "--out", tmp / "run"])


@case(11, check=_no_run_folder)
def bare_learning_rate_under_shac(tmp: Path) -> Result:
    """`--set actor_lr=…` is TD3's actor_lr: SHAC would ignore it; its own is shac.actor_lr."""
    return cli("train", [*SHAC, "--set", "actor_lr=1e-3", "--out", tmp / "run"])


@case(11, check=_no_run_folder)
def one_arm_under_two_names(tmp: Path) -> Result:
    urdf = robots.get("ur5").urdf
    return cli("train", [*SHAC, "--actor", "ugt", "--task", "tracking", "--robot", f"ur5,{urdf}",
                         "--out", tmp / "run"])  # fmt: skip


@case(11, expect="handled")
def init_from_a_checkpoint_file(tmp: Path) -> Result:
    """RUN/checkpoint.pt names the run as well as RUN does."""
    src = run_copy(tmp, "src")
    return cli("train", ["--preset", "quick", "--init-from", src / "checkpoint.pt", "--sim", "kinematic",
                         "--num-envs", "2", "--threads", "1", "--steps", "200", "--warmup", "100", "--batch-size",
                         "16", "--eval-episodes", "1", "--set", "mlp_hidden=32", "--set", "critic_hidden=32",
                         "--out", tmp / "run"])  # fmt: skip


@case(11)
def results_folder_is_the_study(tmp: Path) -> Result:
    from tools.study_results import check_results_dir

    (tmp / "st").mkdir()
    return api(lambda: check_results_dir(tmp / "st", tmp / "st" / "aggregate" / ".."))


def _pinned_run(tmp: Path) -> Path:
    """A tiny finished run on a URDF copied into tmp (the file the run pins by sha256)."""
    src = robots.get("iiwa").urdf
    shutil.copytree(src.parent / "meshes", tmp / "arm" / "meshes")
    urdf = tmp / "arm" / "arm.urdf"
    shutil.copy(src, urdf)
    r = cli("train", ["--preset", "quick", "--robot", urdf, "--actor", "mlp", "--sim", "kinematic", "--num-envs", "2",
                      "--threads", "1", "--steps", "200", "--warmup", "100", "--batch-size", "16", "--eval-episodes",
                      "1", "--set", "mlp_hidden=32", "--set", "critic_hidden=32", "--out", tmp / "run"])  # fmt: skip
    if r.code != 0:
        raise RuntimeError(r.err[-2000:])
    urdf.write_text(urdf.read_text().replace("</robot>", "<!-- edited --></robot>"))
    return tmp / "run"


def _says_urdf_changed(tmp: Path, result: Result) -> str | None:
    return None if "changed since the run recorded it" in result.err else f"not named: {result.err.strip()!r}"


@case(11, check=_says_urdf_changed)
def resume_after_its_urdf_changed(tmp: Path) -> Result:
    """A run pins its URDF: resuming on an edited file would train another arm under the same name."""
    run = _pinned_run(tmp)
    return cli("train", ["--resume", run, "--steps", "400", "--threads", "1"])


@case(11, check=_says_urdf_changed)
def evaluate_after_its_urdf_changed(tmp: Path) -> Result:
    run = _pinned_run(tmp)
    return cli("evaluate", [run, "--episodes", "1"])


@case(11, expect="handled")
def urdf_path_with_a_comma(tmp: Path) -> Result:
    """A --robot value that is an existing file is one URDF, commas in its name and all."""
    src = robots.get("iiwa").urdf
    shutil.copytree(src.parent / "meshes", tmp / "meshes")
    shutil.copy(src, tmp / "arm,v2.urdf")
    return cli("train", ["--preset", "quick", "--robot", tmp / "arm,v2.urdf", "--actor", "mlp", "--sim", "kinematic",
                         "--num-envs", "2", "--threads", "1", "--steps", "200", "--warmup", "100", "--batch-size",
                         "16", "--eval-episodes", "1", "--set", "mlp_hidden=32", "--set", "critic_hidden=32",
                         "--out", tmp / "run"])  # fmt: skip


@case(11, expect="handled")
def evaluate_a_branching_urdf_with_ee(tmp: Path) -> Result:
    """An arm with a gripper branches at the hand: --ee picks the chain, as for structprior build."""
    return cli("evaluate", ["dls", "--robot", robots.get("panda").urdf, "--ee", "panda_hand", "--episodes", "1"])


@functools.cache
def _ugt_run() -> Path:
    """One tiny robot-agnostic run (iiwa + UR5), built once for the evaluate cases."""
    root = Path(tempfile.mkdtemp(prefix="structprior-hostile-ugt-"))
    atexit.register(shutil.rmtree, root, True)
    r = cli("train", [*SHAC, "--actor", "ugt", "--task", "tracking", "--robot", "iiwa,ur5", "--steps", "128",
                      "--eval-every", "128", "--out", root / "run"])  # fmt: skip
    if r.code != 0:
        raise RuntimeError(r.err[-2000:])
    return root / "run"


@case(11)
def evaluate_the_same_arm_twice(tmp: Path) -> Result:
    urdf = robots.get("ur5").urdf
    return cli("evaluate", [_ugt_run(), "--robot", f"ur5,{urdf}", "--episodes", "1"])


def _names_the_arm_first(tmp: Path, result: Result) -> str | None:
    if "arm11" not in result.err:
        return f"the message names no arm: {result.err.strip()!r}"
    return "an arm was evaluated before the refusal" if "held-out episodes" in result.out else None


@case(11, check=_names_the_arm_first)
def evaluate_an_arm_with_too_many_joints(tmp: Path) -> Result:
    """An 11-joint arm after a good one: refused first, naming the arm, before any is evaluated."""
    from conftest import urdf_text

    joints = [(f"j{i}", "revolute", f"l{i}", f"l{i + 1}", "0.08 0 0.02") for i in range(11)]
    (tmp / "arm11.urdf").write_text(urdf_text(joints, name="arm11"))
    return cli("evaluate", [_ugt_run(), "--robot", f"ur5,{tmp / 'arm11.urdf'}", "--episodes", "1"])
