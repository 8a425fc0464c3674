"""Hostile run directories, checkpoints and configs against `train` and `evaluate` (classes 3, 4, 5, 7).

Most cases start from one small finished run (kinematic twin, 2 envs, 400 steps, tiny networks)
built once per process by :func:`template` and copied per case, so each case costs a resume of a
few hundred steps at most. A tampered checkpoint is re-saved with :func:`resave` (the digest is
then valid: the case tests the content checks behind it), a damaged one is edited byte by byte.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import fcntl
import functools
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from unittest import mock

import torch

from hostile import Result, api, case, cli

ROOT = Path(__file__).resolve().parents[2]
# every train command: the quick preset's TD3 in the twin, 2 envs, tiny networks, one held-out episode
TINY = [
    "--preset", "quick", "--sim", "kinematic", "--num-envs", "2", "--threads", "1", "--actor", "mlp", "--device", "cpu",
    "--warmup", "100", "--batch-size", "16", "--eval-episodes", "1",
    "--set", "mlp_hidden=32", "--set", "critic_hidden=32",
]  # fmt: skip
LOCK = ".train.lock"


def train(*args) -> Result:
    return cli("train", [*TINY, *args])


def resume(run: Path, *args) -> Result:
    return cli("train", ["--resume", run, "--threads", "1", *args])


@functools.cache
def template() -> Path:
    """One finished run (step 400, checkpoints every 200, an episode ended at 400), built once."""
    root = Path(tempfile.mkdtemp(prefix="structprior-hostile-"))
    atexit.register(shutil.rmtree, root, True)
    r = train("--steps", "400", "--eval-every", "400", "--checkpoint-every", "200", "--out", root / "run")
    if r.code != 0:
        raise RuntimeError(f"template run failed: {r.err[-2000:]}")
    return root / "run"


def run_copy(tmp: Path, name: str = "run") -> Path:
    dst = tmp / name
    shutil.copytree(template(), dst)
    return dst


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def snapshot(run: Path) -> None:
    """Remember config.json and checkpoint.pt (in tmp) so a check can tell whether they changed."""
    (run.parent / "before.json").write_text(
        json.dumps({"config": (run / "config.json").read_text(), "ck": sha(run / "checkpoint.pt")})
    )


def unchanged(tmp: Path, result: Result) -> str | None:
    """A check: config.json and checkpoint.pt of ``tmp/run`` are as :func:`snapshot` saw them."""
    before, run = json.loads((tmp / "before.json").read_text()), tmp / "run"
    if (run / "config.json").read_text() != before["config"]:
        return "config.json was rewritten by a refused command"
    if sha(run / "checkpoint.pt") != before["ck"]:
        return "checkpoint.pt changed"
    return None


def ck_step(run: Path) -> int:
    return int(torch.load(run / "checkpoint.pt", weights_only=True)["step"])


def resave(run: Path, edit) -> None:
    """Load the checkpoint, let ``edit(ck)`` change it, save it back the way `train` saves."""
    from agents.checkpoint import save_checkpoint

    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    edit(ck)
    ck.pop("digest", None)
    save_checkpoint(run / "checkpoint.pt", ck)


def flip_tensor_bytes(path: Path, n: int = 1000, seed: int = 0) -> None:
    """Flip ``n`` bytes inside the largest tensor record of a torch zip (the pickle stays intact)."""
    with zipfile.ZipFile(path) as zf:
        info = max((i for i in zf.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    data = bytearray(path.read_bytes())
    name_len, extra_len = (int.from_bytes(data[info.header_offset + k : info.header_offset + k + 2], "little")
                           for k in (26, 28))  # fmt: skip
    start = info.header_offset + 30 + name_len + extra_len
    rng = random.Random(seed)
    for i in rng.sample(range(start, start + info.file_size), min(n, info.file_size)):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def one_line_mentions(*words: str):
    """A check: the one-line message names each of ``words`` (case-insensitive)."""

    def check(tmp: Path, result: Result) -> str | None:
        missing = [w for w in words if w.lower() not in result.err.lower()]
        return f"message does not mention {missing}: {result.err.strip()!r}" if missing else None

    return check


def both(*checks):
    def check(tmp: Path, result: Result) -> str | None:
        return next((p for c in checks if (p := c(tmp, result)) is not None), None)

    return check


def logs_valid(tmp: Path, result: Result) -> str | None:
    """A check: every line of the run's logs is a JSON object with a step; steps never go back."""
    for name in ("metrics.jsonl", "episodes.jsonl"):
        p = tmp / "run" / name
        if not p.exists():
            continue
        try:
            steps = [json.loads(ln)["step"] for ln in p.read_text().splitlines()]
        except (ValueError, KeyError, TypeError) as exc:
            return f"{name} is not valid JSON lines after the resume ({exc})"
        if steps != sorted(steps):
            return f"{name} steps go back: {steps}"
    return None


def resumed_to(step: int):
    def check(tmp: Path, result: Result) -> str | None:
        got = ck_step(tmp / "run")
        return None if got == step else f"checkpoint is at step {got}, expected {step}"

    return check


# --- class 3: outputs -----------------------------------------------------------------------------
@case(3)
def out_is_a_regular_file(tmp: Path) -> Result:
    (tmp / "f").write_text("keep me")
    return train("--steps", "100", "--out", tmp / "f")


@case(3)
def out_under_a_regular_file(tmp: Path) -> Result:
    (tmp / "f").write_text("keep me")
    return train("--steps", "100", "--out", tmp / "f" / "run")


@case(3)
def out_is_a_device(tmp: Path) -> Result:
    return train("--steps", "100", "--out", "/dev/null")


@case(3)
def out_under_a_device(tmp: Path) -> Result:
    return train("--steps", "100", "--out", "/dev/null/run")


@case(3)
def out_is_empty(tmp: Path) -> Result:
    return train("--steps", "100", "--out", "")


@case(3)
def out_is_a_symlink_loop(tmp: Path) -> Result:
    (tmp / "loop").symlink_to(tmp / "loop")
    return train("--steps", "100", "--out", tmp / "loop")


@case(3, check=unchanged)
def config_json_is_a_directory(tmp: Path) -> Result:
    run = run_copy(tmp)
    snapshot(run)
    (tmp / "other").mkdir()
    (tmp / "other" / "config.json").mkdir()
    return train("--steps", "100", "--out", tmp / "other")


def _old_checkpoint_survives(tmp: Path, result: Result) -> str | None:
    from agents.checkpoint import load_checkpoint

    if sha(tmp / "run" / "checkpoint.pt") != json.loads((tmp / "before.json").read_text())["ck"]:
        return "the old checkpoint was replaced or damaged"
    load_checkpoint(tmp / "run")  # still a loadable checkpoint
    if [p.name for p in (tmp / "run").glob(".*.tmp")]:
        return "a temp file was left behind"
    return None


def _disk_full(*a, **k):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@case(3, check=_old_checkpoint_survives)
def checkpoint_disk_full(tmp: Path) -> Result:
    run = run_copy(tmp)
    snapshot(run)
    with mock.patch("agents.checkpoint.torch.save", _disk_full):
        return resume(run, "--steps", "600")


@case(3, check=_old_checkpoint_survives)
def checkpoint_rename_read_only(tmp: Path) -> Result:
    """Root ignores permission bits: a read-only file system is simulated at the rename."""
    run = run_copy(tmp)
    snapshot(run)

    real_replace = os.replace

    def read_only(src, dst, *a, **k):
        if str(dst).endswith("checkpoint.pt"):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS))
        return real_replace(src, dst, *a, **k)

    with mock.patch("structprior.files.os.replace", read_only):
        return resume(run, "--steps", "600")


@case(3, check=one_line_mentions(".jsonl", "--resume"))
def log_append_disk_full(tmp: Path) -> Result:
    run = run_copy(tmp)
    real_open = Path.open

    def full_open(self, mode="r", *a, **k):
        if self.name.endswith(".jsonl") and "a" in mode:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_open(self, mode, *a, **k)

    with mock.patch.object(Path, "open", full_open):
        return resume(run, "--steps", "800")


@case(3)
def evaluation_json_is_a_directory(tmp: Path) -> Result:
    run = run_copy(tmp)
    (run / "evaluation.json").mkdir()
    return cli("evaluate", [run, "--episodes", "1"])


@case(3, check=lambda tmp, r: None if (tmp / "run" / "evaluation.json").read_text() == "old" else "old file lost")
def evaluation_json_disk_full(tmp: Path) -> Result:
    run = run_copy(tmp)
    (run / "evaluation.json").write_text("old")

    def full_fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with mock.patch("structprior.files.os.fsync", full_fsync):
        return cli("evaluate", [run, "--episodes", "1"])


# --- class 4: checkpoints -------------------------------------------------------------------------
@case(4, check=unchanged)
def resume_zero_byte_checkpoint(tmp: Path) -> Result:
    run = run_copy(tmp)
    (run / "checkpoint.pt").write_bytes(b"")
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_flipped_tensor_bytes(tmp: Path) -> Result:
    run = run_copy(tmp)
    flip_tensor_bytes(run / "checkpoint.pt")
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4)
def evaluate_flipped_tensor_bytes(tmp: Path) -> Result:
    run = run_copy(tmp)
    flip_tensor_bytes(run / "checkpoint.pt", seed=1)
    return cli("evaluate", [run, "--episodes", "1"])


@case(4)
def evaluate_flipped_bytes_anywhere(tmp: Path) -> Result:
    run = run_copy(tmp)
    data = bytearray((run / "checkpoint.pt").read_bytes())
    for i in random.Random(2).sample(range(len(data)), 1000):
        data[i] ^= 0x5A
    (run / "checkpoint.pt").write_bytes(bytes(data))
    return cli("evaluate", [run, "--episodes", "1"])


@case(4)
def evaluate_truncated_checkpoint(tmp: Path) -> Result:
    run = run_copy(tmp)
    data = (run / "checkpoint.pt").read_bytes()
    (run / "checkpoint.pt").write_bytes(data[: len(data) // 2])
    return cli("evaluate", [run, "--episodes", "1"])


@case(4)
def evaluate_nan_weights_with_valid_digest(tmp: Path) -> Result:
    run = run_copy(tmp)

    def poison(ck):
        w = next(iter(ck["agent"]["actor"].values()))
        w.view(-1)[0] = float("nan")

    resave(run, poison)
    return cli("evaluate", [run, "--episodes", "1"])


@case(4, check=unchanged)
def resume_nan_optimiser_state(tmp: Path) -> Result:
    run = run_copy(tmp)

    def poison(ck):
        state = ck["agent"]["critic_opt"]["state"]
        next(iter(state.values()))["exp_avg_sq"].fill_(float("inf"))

    resave(run, poison)
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_digest_stripped(tmp: Path) -> Result:
    run = run_copy(tmp)
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    ck.pop("digest", None)
    ck["agent"]["actor"][next(iter(ck["agent"]["actor"]))] *= 1e28
    torch.save(ck, run / "checkpoint.pt")
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_wrong_actor_shape(tmp: Path) -> Result:
    run = run_copy(tmp)

    def reshape(ck):
        k = next(iter(ck["agent"]["actor"]))
        ck["agent"]["actor"][k] = torch.zeros(3, 3)

    resave(run, reshape)
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_missing_buffer(tmp: Path) -> Result:
    run = run_copy(tmp)
    resave(run, lambda ck: ck.pop("buffer"))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_missing_agent_key(tmp: Path) -> Result:
    run = run_copy(tmp)
    resave(run, lambda ck: ck["agent"].pop("critic_target"))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_bogus_rng_state(tmp: Path) -> Result:
    run = run_copy(tmp)
    resave(run, lambda ck: ck.update(torch_rng=torch.zeros(7, dtype=torch.uint8)))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_bogus_generator_state(tmp: Path) -> Result:
    run = run_copy(tmp)
    resave(run, lambda ck: ck.update(torch_gen=torch.ones(10)))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_wrong_env_state_shape(tmp: Path) -> Result:
    run = run_copy(tmp)
    resave(run, lambda ck: ck["env"].update(q=torch.zeros(5, 1)))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_buffer_rewards_wrong_shape(tmp: Path) -> Result:
    run = run_copy(tmp)
    resave(run, lambda ck: ck["buffer"].update(r=torch.zeros(1)))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_buffer_size_lies(tmp: Path) -> Result:
    run = run_copy(tmp)
    resave(run, lambda ck: ck["buffer"].update(size=10**6, ptr=-3))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged, isolate=True)  # unfixed: fused Adam corrupted memory and aborted
def resume_optimiser_state_wrong_shape(tmp: Path) -> Result:
    run = run_copy(tmp)

    def reshape(ck):
        next(iter(ck["agent"]["actor_opt"]["state"].values()))["exp_avg"] = torch.zeros(2)

    resave(run, reshape)
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_negative_step(tmp: Path) -> Result:
    run = run_copy(tmp)
    resave(run, lambda ck: ck.update(step=-5))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_loop_state_is_a_string(tmp: Path) -> Result:
    run = run_copy(tmp)
    resave(run, lambda ck: ck.update(loop="mid"))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(4, check=unchanged)
def resume_checkpoint_is_a_directory(tmp: Path) -> Result:
    run = run_copy(tmp)
    snapshot(run)
    (run / "checkpoint.pt").rename(tmp / "saved.pt")
    (run / "checkpoint.pt").mkdir()
    result = resume(run, "--steps", "600")
    (run / "checkpoint.pt").rmdir()
    (tmp / "saved.pt").rename(run / "checkpoint.pt")
    return result


@case(7, check=one_line_mentions("not a"))
def evaluate_json_file_as_checkpoint(tmp: Path) -> Result:
    (tmp / "ck.pt").write_text(json.dumps({"schema": "structprior.checkpoint"}))
    r = cli("evaluate", [tmp / "ck.pt"])
    if "weights_only" in r.err or "unsafe" in r.err.lower() or "trusted source" in r.err:
        return Result(1, r.out, "message suggests loading it unsafely: " + r.err)
    return r


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


@case(7, check=lambda tmp, r: "code ran" if (tmp / "pwned").exists() else None)
def evaluate_code_running_pickle(tmp: Path) -> Result:
    torch.save({"schema": "structprior.checkpoint", "x": _Evil()}, tmp / "checkpoint.pt")
    r = cli("evaluate", [tmp])
    if "weights_only" in r.err or "trusted source" in r.err:
        return Result(1, r.out, "message quotes torch's advice to load it unsafely: " + r.err)
    return r


@case(7)
def evaluate_checkpoint_of_other_schema(tmp: Path) -> Result:
    torch.save({"schema": "something.else", "version": 3}, tmp / "x.pt")
    return cli("evaluate", [tmp / "x.pt"])


# --- class 4: logs, leftovers, locks, reuse -------------------------------------------------------
def _tear(path: Path, tail: str) -> None:
    with path.open("a") as fh:
        fh.write(tail)


@case(4, expect="handled", check=both(logs_valid, resumed_to(600)))
def resume_torn_episodes_tail(tmp: Path) -> Result:
    run = run_copy(tmp)
    _tear(run / "episodes.jsonl", '{"step": 40')
    return resume(run, "--steps", "600")


@case(4, expect="handled", check=both(logs_valid, resumed_to(600)))
def resume_torn_metrics_tail(tmp: Path) -> Result:
    run = run_copy(tmp)
    _tear(run / "metrics.jsonl", '{"step": 6')
    return resume(run, "--steps", "600")


@case(4, expect="handled", check=both(logs_valid, resumed_to(600)))
def resume_garbage_log_lines(tmp: Path) -> Result:
    run = run_copy(tmp)
    _tear(run / "metrics.jsonl", "[1, 2]\n\x00\x00\x00\n")
    _tear(run / "episodes.jsonl", '"just a string"\n{"no_step": 1}\n')
    return resume(run, "--steps", "600")


@case(4, expect="handled", check=lambda tmp, r: "temp file kept" if list((tmp / "run").glob(".*.tmp")) else None)
def resume_cleans_orphan_temp_files(tmp: Path) -> Result:
    run = run_copy(tmp)
    (run / ".checkpoint.pt.k2j4h5l1.tmp").write_bytes(b"half a checkpoint")
    (run / ".config.json.a1b2c3d4.tmp").write_text("{")
    return resume(run, "--steps", "600")


@case(4, expect="handled", check=resumed_to(600))
def resume_rewrites_damaged_reference(tmp: Path) -> Result:
    run = run_copy(tmp)
    (run / "reference.json").write_text("{not json")
    return resume(run, "--steps", "600")


@case(4, isolate=True, limit_s=60)
def resume_metrics_log_is_a_fifo(tmp: Path) -> Result:
    """A named pipe where a log should be: reading it would block forever."""
    run = run_copy(tmp)
    (run / "metrics.jsonl").unlink()
    os.mkfifo(run / "metrics.jsonl")
    return resume(run, "--steps", "600")


@case(4, isolate=True, limit_s=60)
def evaluate_checkpoint_is_a_fifo(tmp: Path) -> Result:
    os.mkfifo(tmp / "checkpoint.pt")
    return cli("evaluate", [tmp / "checkpoint.pt"])


def _hold_lock(run: Path):
    """Hold the run directory's lock from this process (a second open file, as another writer would)."""
    fh = (run / LOCK).open("a+")
    fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    fh.seek(0)
    fh.truncate()
    fh.write("424242\n")
    fh.flush()
    return fh


@case(4, check=both(unchanged, one_line_mentions("424242")))
def resume_while_locked_in_process(tmp: Path) -> Result:
    run = run_copy(tmp)
    snapshot(run)
    with contextlib.closing(_hold_lock(run)):
        return resume(run, "--steps", "600")


@case(4, check=one_line_mentions("424242"))
def out_while_locked_in_process(tmp: Path) -> Result:
    (tmp / "new").mkdir()
    with contextlib.closing(_hold_lock(tmp / "new")):
        return train("--steps", "100", "--out", tmp / "new")


@case(4, limit_s=90)
def resume_while_another_train_runs(tmp: Path) -> Result:
    """A real second writer: a `train` subprocess trains the run while we try to resume it."""
    run = run_copy(tmp)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen(
        [sys.executable, "-m", "tools.train", "--resume", str(run), "--steps", "10000000", "--threads", "1"],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        t0 = time.time()  # the writer holds the lock once its PID is in the lock file
        while p.poll() is None and time.time() - t0 < 60:
            if (run / LOCK).exists() and (run / LOCK).read_text().strip() == str(p.pid):
                break
            time.sleep(0.05)
        if p.poll() is not None:
            return Result(1, err=f"the first writer died: {p.stderr.read()[-500:]}")
        r = resume(run, "--steps", "600")
        if r.code == 2 and str(p.pid) not in r.err:
            return Result(1, r.out, f"refused without naming PID {p.pid}: {r.err}")
        return r
    finally:
        os.kill(p.pid, signal.SIGKILL)
        p.wait()


@case(4, expect="handled", check=resumed_to(600))
def resume_after_holder_died(tmp: Path) -> Result:
    """A lock file left by a killed run (its PID long gone) does not block the next one."""
    run = run_copy(tmp)
    (run / LOCK).write_text("999999\n")
    return resume(run, "--steps", "600")


def _has_checkpoint(step: int):
    def check(tmp: Path, result: Result) -> str | None:
        run = tmp / "half"
        got = ck_step(run) if (run / "checkpoint.pt").exists() else None
        if got != step:
            return f"checkpoint at {got}, expected {step}"
        return logs_valid(tmp, result) if (tmp / "run").exists() else None

    return check


def _half_run(tmp: Path) -> Path:
    """What a run killed (or refused) before its first checkpoint leaves: config, prior, torn logs."""
    run = run_copy(tmp, "half")
    (run / "checkpoint.pt").unlink()
    _tear(run / "episodes.jsonl", '{"step": 4')
    (run / ".checkpoint.pt.zzzzzzzz.tmp").write_bytes(b"\x00" * 10)
    return run


@case(4, expect="handled", check=_has_checkpoint(200))
def out_reuses_dir_without_checkpoint(tmp: Path) -> Result:
    return train("--steps", "200", "--eval-every", "200", "--out", _half_run(tmp))


@case(4, expect="handled", check=_has_checkpoint(400))
def resume_dir_without_checkpoint_starts_over(tmp: Path) -> Result:
    return resume(_half_run(tmp))


@case(4, check=lambda tmp, r: None if (tmp / "mine" / "notes.txt").read_text() == "x" else "notes lost")
def out_dir_with_foreign_files(tmp: Path) -> Result:
    (tmp / "mine").mkdir()
    (tmp / "mine" / "notes.txt").write_text("x")
    (tmp / "mine" / "config.json").write_text("{}")
    return train("--steps", "100", "--out", tmp / "mine")


@case(4, check=both(unchanged, one_line_mentions("--resume")))
def out_dir_with_checkpoint(tmp: Path) -> Result:
    run = run_copy(tmp)
    snapshot(run)
    return train("--steps", "100", "--out", run)


# --- class 5: config ------------------------------------------------------------------------------
def _set(*items: str) -> Result:
    """A new run with ``--set`` overrides; the run directory must not be created when refused."""
    r = train("--steps", "200", "--out", "run", *[a for item in items for a in ("--set", item)])
    if r.code == 2 and Path("run").exists():
        return Result(1, r.out, f"refused, but the run directory was created: {r.err}")
    return r


@case(5, check=one_line_mentions("actor_lr"))
def set_actor_lr_not_a_number(tmp: Path) -> Result:
    return _set("actor_lr=abc")


@case(5, check=one_line_mentions("eval_every"))
def set_eval_every_zero(tmp: Path) -> Result:
    return _set("eval_every=0")


@case(5, check=one_line_mentions("train_every"))
def set_train_every_zero(tmp: Path) -> Result:
    return _set("train_every=0")


@case(5, check=one_line_mentions("buffer_size"))
def set_buffer_size_zero(tmp: Path) -> Result:
    return _set("buffer_size=0")


@case(5, check=one_line_mentions("batch_size"))
def set_batch_size_zero(tmp: Path) -> Result:
    return _set("batch_size=0")


@case(5, check=one_line_mentions("gamma"))
def set_gamma_nan(tmp: Path) -> Result:
    return _set("gamma=NaN")


@case(5, check=one_line_mentions("gamma"))
def set_gamma_above_one(tmp: Path) -> Result:
    return _set("gamma=1.5")


@case(5, check=one_line_mentions("tau"))
def set_tau_infinite(tmp: Path) -> Result:
    return _set("td3.tau=Infinity")


@case(5, check=one_line_mentions("policy_delay"))
def set_policy_delay_zero(tmp: Path) -> Result:
    return _set("policy_delay=0")


@case(5, check=one_line_mentions("seed"))
def set_seed_not_an_int(tmp: Path) -> Result:
    return _set('seed="abc"')


@case(5, check=one_line_mentions("seed"))
def set_seed_negative(tmp: Path) -> Result:
    return _set("seed=-1")


@case(5, check=one_line_mentions("device"))
def set_device_tpu(tmp: Path) -> Result:
    return _set("device=tpu")


@case(5, check=one_line_mentions("total_steps"))
def set_total_steps_negative(tmp: Path) -> Result:
    return _set("total_steps=-1")


@case(5, check=one_line_mentions("compile"))
def set_compile_not_a_bool(tmp: Path) -> Result:
    return _set("compile=yes")


@case(5, check=one_line_mentions("num_envs"))
def set_num_envs_true(tmp: Path) -> Result:
    return _set("num_envs=true")


@case(5, check=one_line_mentions("eval_episodes"))
def set_eval_episodes_fraction(tmp: Path) -> Result:
    return _set("eval_episodes=1.5")


@case(5, check=one_line_mentions("heads"))
def set_heads_not_dividing_d_model(tmp: Path) -> Result:
    return _set("net.heads=3")


@case(5, check=one_line_mentions("mlp_hidden"), isolate=True, limit_s=60, limit_mb=3072)
def set_network_absurdly_wide(tmp: Path) -> Result:
    return _set("mlp_hidden=100000000")


@case(5, check=one_line_mentions("buffer_size"), isolate=True, limit_s=60, limit_mb=3072)
def set_buffer_larger_than_memory(tmp: Path) -> Result:
    return _set("buffer_size=2000000000")


@case(5, check=one_line_mentions("w_goal"))
def set_task_weight_not_a_number(tmp: Path) -> Result:
    return _set("task.w_goal=abc")


@case(5, check=one_line_mentions("episode_steps"))
def set_task_episode_steps_fraction(tmp: Path) -> Result:
    return _set("task.episode_steps=1.5")


@case(5, check=one_line_mentions("terminate_on_success"))
def set_task_flag_not_a_bool(tmp: Path) -> Result:
    return _set('task.terminate_on_success="no"')


@case(5, check=one_line_mentions("prior"))
def set_prior_preset_unknown(tmp: Path) -> Result:
    return _set("prior=fancy")


@case(5, check=one_line_mentions("actor"))
def set_actor_unknown(tmp: Path) -> Result:
    return _set("actor=resnet")


@case(5, check=unchanged)
def config_json_hand_edited_batch_zero(tmp: Path) -> Result:
    run = run_copy(tmp)
    cfg = json.loads((run / "config.json").read_text())
    cfg["td3"]["batch_size"] = 0
    (run / "config.json").write_text(json.dumps(cfg))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(5, check=unchanged)
def config_json_hand_edited_device_tpu(tmp: Path) -> Result:
    run = run_copy(tmp)
    cfg = json.loads((run / "config.json").read_text())
    cfg["device"] = "tpu"
    (run / "config.json").write_text(json.dumps(cfg))
    snapshot(run)
    return resume(run)


@case(5, check=unchanged)
def config_json_hand_edited_task_type(tmp: Path) -> Result:
    run = run_copy(tmp)
    cfg = json.loads((run / "config.json").read_text())
    cfg["task"]["w_track"] = [1, 2]
    (run / "config.json").write_text(json.dumps(cfg))
    snapshot(run)
    return resume(run)


@case(5, check=unchanged)
def config_json_is_a_list(tmp: Path) -> Result:
    run = run_copy(tmp)
    (run / "config.json").write_text("[1, 2, 3]")
    snapshot(run)
    return resume(run)


@case(5, check=unchanged)
def config_json_hand_edited_net_size(tmp: Path) -> Result:
    """A config that no longer matches the checkpoint's networks."""
    run = run_copy(tmp)
    cfg = json.loads((run / "config.json").read_text())
    cfg["net"]["mlp_hidden"] = 48
    (run / "config.json").write_text(json.dumps(cfg))
    snapshot(run)
    return resume(run, "--steps", "600")


@case(5, check=both(unchanged, one_line_mentions("400")))
def resume_steps_below_current(tmp: Path) -> Result:
    run = run_copy(tmp)
    snapshot(run)
    return resume(run, "--steps", "100")


def _ran_exactly(step: int):
    def check(tmp: Path, result: Result) -> str | None:
        got = ck_step(tmp / "run")
        return None if got == step else f"ran {got} steps, asked for {step}"

    return check


@case(5, expect="handled", check=_ran_exactly(300))
def steps_300_runs_300_pybullet(tmp: Path) -> Result:
    """PyBullet episodes last 200 steps: the run must still stop at the 300 asked for."""
    return cli("train", ["--preset", "quick", "--sim", "pybullet", "--actor", "mlp", "--device", "cpu",
                         "--threads", "1",
                         "--steps", "300", "--warmup", "300", "--eval-every", "300", "--eval-episodes", "1",
                         "--set", "mlp_hidden=32", "--set", "critic_hidden=32", "--out", tmp / "run"])  # fmt: skip


@case(7, check=both(unchanged, one_line_mentions("--batch-size")))
def resume_with_a_flag_it_ignores(tmp: Path) -> Result:
    run = run_copy(tmp)
    snapshot(run)
    return resume(run, "--steps", "600", "--batch-size", "64")


@case(7)
def resume_config_json_is_a_directory(tmp: Path) -> Result:
    run = run_copy(tmp)
    (run / "config.json").unlink()
    (run / "config.json").mkdir()
    return resume(run)


@case(7)
def evaluate_missing_run(tmp: Path) -> Result:
    return cli("evaluate", [tmp / "nope"])


@case(7)
def api_load_checkpoint_of_garbage(tmp: Path) -> Result:
    from agents.checkpoint import load_checkpoint

    (tmp / "checkpoint.pt").write_bytes(b"PK\x03\x04" + os.urandom(64))
    return api(lambda: load_checkpoint(tmp))
