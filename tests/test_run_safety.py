"""Units behind the hostile run cases (tests/hostile/run_cases.py): digest, config checks, lock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from agents.checkpoint import LOCK_NAME, digest, load_checkpoint, non_finite, run_lock, save_checkpoint
from agents.config import NetConfig, TD3Config
from structprior.errors import StructPriorError

ROOT = Path(__file__).resolve().parents[1]


def _payload() -> dict:
    return {"config": {"robot": "iiwa", "actor": "mlp"}, "w": torch.arange(6.0).reshape(2, 3), "n": [1, 2.5, None]}


def test_digest_survives_save_and_load_and_sees_one_flipped_bit(tmp_path):
    save_checkpoint(tmp_path / "checkpoint.pt", _payload())
    ck = load_checkpoint(tmp_path)
    assert ck["digest"]["sha256"] == digest(ck)
    ck["w"].view(torch.int32)[0, 0] ^= 1  # the lowest bit of one float
    assert ck["digest"]["sha256"] != digest(ck)


def test_digest_ignores_key_order_but_not_values():
    a = {"x": 1, "y": torch.zeros(2)}
    assert digest(a) == digest({"y": torch.zeros(2), "x": 1})
    assert digest(a) != digest({"x": 1.0, "y": torch.zeros(2)})  # 1 and 1.0 are different values here


def test_non_finite_names_the_tensor():
    assert non_finite({"a": {"b": torch.tensor([1.0, float("inf")])}}) == "a.b"
    assert non_finite({"a": torch.tensor([1, 2]), "b": [torch.zeros(1)]}) is None


def test_configs_coerce_integral_floats_and_refuse_bools():
    assert TD3Config(warmup_steps=1e5).warmup_steps == 100000 and type(TD3Config(gamma=1).gamma) is float
    with pytest.raises(StructPriorError, match="td3.batch_size must be an integer"):
        TD3Config(batch_size=True)
    with pytest.raises(StructPriorError, match="net.mlp_hidden must be ≥ 1 and ≤ 8192"):
        NetConfig(mlp_hidden=10**6)


def test_lock_refuses_a_second_holder_and_is_released(tmp_path):
    with run_lock(tmp_path):
        assert (tmp_path / LOCK_NAME).read_text().strip() == str(os.getpid())
        with pytest.raises(StructPriorError, match=f"PID {os.getpid()}"), run_lock(tmp_path):
            pass
    with run_lock(tmp_path):  # released when the first one ended
        pass


def test_lock_of_a_killed_process_is_free(tmp_path):
    code = f"from agents.checkpoint import run_lock; from pathlib import Path; import time\n" \
           f"with run_lock(Path({str(tmp_path)!r})): print('locked', flush=True); time.sleep(60)"  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(StructPriorError, match=f"PID {p.pid}"), run_lock(tmp_path):
            pass
    finally:
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    time.sleep(0.05)
    with run_lock(tmp_path):
        pass


def test_lock_file_symlink_is_not_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / LOCK_NAME).symlink_to(victim)
    with pytest.raises(StructPriorError, match="symlink"), run_lock(tmp_path / "run"):
        pass
    assert victim.read_text() == "keep"
