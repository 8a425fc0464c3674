"""One study trial as a Ray task: ``train`` (then ``tools.study_eval``) in a child process that dies
with its worker (PR_SET_PDEATHSIG → SIGTERM, which ``train`` answers with a checkpoint), one torch
thread per CPU of the trial; and the study's own local Ray (``ray_session``), watched by
``tools.reaper`` so that a killed study leaves no Ray process behind.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import math
import os
import resource
import signal
import sys
import time
from pathlib import Path

from structprior.errors import StructPriorError, printable
from structprior.files import atomic_write_text, make_folder
from tools import reaper
from tools.study_plan import ROOT, STOP_FILE, Trial, read_eval, trial_done

PARENT_PID_ENV = "STRUCTPRIOR_STUDY_PARENT"


def _child_cmd(module: str, args: list[str]) -> list[str]:
    return [sys.executable, "-m", "tools.study", "--child", module, *args]


def _child_main(argv: list[str]) -> int:
    """``python -m tools.study --child MODULE ARGS``: run MODULE as __main__, dying with the parent
    (PR_SET_PDEATHSIG → SIGTERM, which ``train`` answers with a checkpoint and a clean stop)."""
    # the parent's PID as the parent saw it: read here, after the interpreter started, it would
    # already be init's when the parent died during start-up, and that child would then run on alone
    parent = int(os.environ.get(PARENT_PID_ENV) or os.getppid())
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG (Linux)
    if os.getppid() != parent:  # the parent died before the line above
        return 143
    import runpy

    module, rest = argv[0], argv[1:]
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)
    return 0


def _wait_for_lock(run_dir: Path, timeout: float = 600.0) -> None:
    """A retried trial may start while the killed one's train still saves: wait for its lock."""
    import fcntl

    from agents.checkpoint import LOCK_NAME

    path, t0 = run_dir / LOCK_NAME, time.monotonic()
    while os.path.isfile(path) and time.monotonic() - t0 < timeout:
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            time.sleep(0.5)
        finally:
            os.close(fd)


def _last_error(log: Path) -> str:
    try:
        lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "no log"
    errs = [ln for ln in lines if ": error:" in ln or "Error" in ln]
    return printable((errs or lines or ["no output"])[-1], 300)


def _run_child(cmd: list[str], log_fh, env: dict, stop: Path, session: str) -> int:
    import subprocess

    env = env | {PARENT_PID_ENV: str(os.getpid())}
    proc = subprocess.Popen(cmd, cwd=str(ROOT), env=env, stdout=log_fh, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
    asked = None
    try:
        while proc.poll() is None:
            time.sleep(0.3)
            if asked is None and _stop_asked(stop, session):
                proc.send_signal(signal.SIGINT)  # train: checkpoint at the next checkpointable step
                asked = time.monotonic()
            elif asked is not None and time.monotonic() - asked > 300:
                proc.send_signal(signal.SIGINT)  # a second signal: stop at once, the last checkpoint stays
                asked = math.inf
    except BaseException:
        proc.send_signal(signal.SIGTERM)
        proc.wait()
        raise
    return -1 if asked is not None and proc.returncode != 0 else proc.returncode


def _stop_asked(stop: Path, session: str) -> bool:
    try:
        return stop.read_text().strip() == session
    except OSError:
        return False


def _start_run(run_dir: Path, config: dict) -> None:
    """A new trial's run directory with its config.json (as ``train --out`` would make them); an
    existing run is left as it is."""
    make_folder(run_dir, f"trial run directory {run_dir}", "move it away or pick another study folder")
    if not os.path.lexists(run_dir / "config.json"):
        atomic_write_text(run_dir / "config.json", json.dumps(config, indent=1))


def run_trial(trial: dict, ctx: dict) -> dict:
    """Train (or resume) one trial, then its final evaluation; returns its status. Ray task body."""
    t = Trial(**trial)
    run_dir, study_dir = Path(t.run_dir), Path(ctx["study_dir"])
    log_path = study_dir / "logs" / f"{t.name}.log"
    stop, session = study_dir / STOP_FILE, ctx["session"]
    out = {"name": t.name, "status": "done", "wall_s": 0.0, "cpu_s": 0.0, "pid": os.getpid()}
    if trial_done(t):
        return out | {"status": "skipped"}
    if _stop_asked(stop, session):
        return out | {"status": "stopped"}
    running = study_dir / "logs" / f"{t.name}.running"
    atomic_write_text(running, session)
    t0, ru0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    threads = str(ctx["threads"])
    env = dict(os.environ, OMP_NUM_THREADS=threads, MKL_NUM_THREADS=threads, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    try:
        with log_path.open("a") as log:
            log.write(f"== study session {session}: trial {t.name} on pid {os.getpid()}\n")
            log.flush()
            _wait_for_lock(run_dir)
            try:
                _start_run(run_dir, t.config)
            except StructPriorError as exc:  # the folder cannot be a run's (a file there, …): this trial fails
                log.write(f"study: error: {exc}\n== exit 2\n")
                return out | {"status": "failed", "error": str(exc)}
            # train trains a run directory holding a config.json and no checkpoint from step 0
            cmd = _child_cmd("tools.train", ["--resume", t.run_dir, "--threads", threads])
            log.write("$ " + " ".join(cmd[3:]) + "\n")
            log.flush()
            rc = _run_child(cmd, log, env, stop, session)
            if rc == 0:
                cmd = _child_cmd("tools.study_eval", [t.run_dir, "--trial", t.name, "--episodes",
                                                      str(t.stability_episodes), "--paths", str(t.paths),
                                                      "--targets", t.targets, "--threads", threads])  # fmt: skip
                log.write("$ " + " ".join(cmd[3:]) + "\n")
                log.flush()
                rc = _run_child(cmd, log, env, stop, session)
            log.write(f"== exit {rc}\n")
        if rc == -1 or rc == 130 or (rc != 0 and _stop_asked(stop, session)):
            out["status"] = "stopped"
        elif rc != 0:
            out |= {"status": "failed", "error": f"exit {rc}: {_last_error(log_path)}"}
        else:
            ev = read_eval(run_dir)
            s = ev["final"]["summary"] if ev else {}
            out["final"] = {k: s[k]["mean"] for k in ("success", "rmse") if k in s}
    finally:
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        out["wall_s"] = time.perf_counter() - t0
        out["cpu_s"] = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
        with contextlib.suppress(OSError):
            running.unlink()
    return out


# --- Ray --------------------------------------------------------------------------------------------
def _quiet_ray_env() -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage reports (no network here anyway)
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")



@contextlib.contextmanager
def ray_session(address: str | None, workers: int, cpus_per_trial: float, gpus_per_trial: float):
    """Ray for the study: connected (``address``), reused (already initialised in this process) or
    started locally with ``workers × cpus_per_trial`` CPUs. Yields (ray, its start-up seconds)."""
    _quiet_ray_env()
    import ray

    t0 = time.perf_counter()
    owned = not ray.is_initialized()
    # a local Ray's agents outlive a SIGKILL of this process by a minute: a watcher ends them at once
    watcher = reaper.watch() if owned and not address else None
    if owned:
        kw = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR}
        try:
            if address:
                ray.init(address=address, **kw)
            else:
                # "local": a Ray of our own even where a cluster already runs on this machine, which a
                # plain init would join (and then refuse num_cpus)
                ray.init(address="local", num_cpus=max(1, math.ceil(workers * cpus_per_trial)),
                         num_gpus=None if gpus_per_trial else 0, object_store_memory=80 * 2**20, **kw)  # fmt: skip
        except Exception as exc:  # ConnectionError, RuntimeError, ValueError …: one line
            if watcher is not None:
                reaper.release(watcher)
            first = printable(str(exc).splitlines()[0] if str(exc) else type(exc).__name__, 300)
            if address:  # Ray's own words (e.g. "Token authentication") rarely say the address is wrong
                raise StructPriorError(f"cannot connect to a Ray cluster at {printable(address, 80)} ({first}); "
                                       "check the address (`ray status` on the head node), or leave --address out"
                                       ) from None  # fmt: skip
            raise StructPriorError(f"cannot start Ray locally: {first}") from None
    try:
        yield ray, time.perf_counter() - t0
    finally:
        if owned:
            ray.shutdown()
        if watcher is not None:
            reaper.release(watcher)


def _proc_cpu_rss(pids: list[int]) -> tuple[float, int, int]:
    """CPU seconds (user + system, each process's own, over its life), resident bytes and threads."""
    tick, page = os.sysconf("SC_CLK_TCK"), os.sysconf("SC_PAGE_SIZE")
    cpu, rss, threads = 0.0, 0, 0
    for pid in pids:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            cpu += (int(stat[11]) + int(stat[12])) / tick
            threads += int(stat[17])
            rss += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * page
        except (OSError, IndexError, ValueError):
            continue
    return cpu, rss, threads


def _descendants(pid: int) -> list[int]:
    """Live descendants of ``pid`` (a local Ray's daemons and workers), from /proc."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], list(children.get(pid, []))
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


