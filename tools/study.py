"""`study STUDY_DIR`: a multi-seed grid of training runs on Ray, then aggregate statistics and figures.

    study runs/study --actors mlp gnn transformer gt --seeds 0 1 42 123 2025 --robots iiwa \\
        --tasks tracking --steps 8000 [--config study.toml] [--set KEY=VALUE ...] [--workers 2]

The grid is actors × seeds × robots × task variants × algorithms (``td3``, ``shac``: SHAC trials
always train in the twin and do not get the grid's TD3-only --warmup/--batch-size), with one preset,
schedule and ``--set`` overrides for all, from flags or a small JSON/TOML file (flags win). Every
trial's config is made as ``train`` makes a new run's (``tools.trainer.make_config``; all checked
before any trial runs) and written as the config.json of an ordinary ``train`` run directory,
``STUDY_DIR/trials/ROBOT_TASK_ALGO_ACTOR_seedS`` (inspect, evaluate or ``train
--resume`` it alone), its output in ``STUDY_DIR/logs/NAME.log``; after training, ``tools.study_eval``
adds ``study_eval.json`` (per-episode metrics, stability study, paths). ``STUDY_DIR/study.json``
records the grid: running the same command again (or ``study STUDY_DIR`` alone) skips finished
trials and resumes interrupted ones exactly (``train --resume``); a different grid in the same
directory is refused. A failed trial is reported and the others go on (exit code 1 at the end);
Ctrl-C (or SIGTERM) asks every running trial to checkpoint and stop, keeps every finished trial,
and exits 130. Then ``tools.aggregate`` writes ``STUDY_DIR/aggregate/`` (rliable statistics, tables,
figures and the data behind them).

Trials run as Ray tasks, one per ``--cpus-per-trial`` CPUs (default 1; ``--gpus-per-trial`` for a
GPU share): a local Ray started in this process (``--workers`` CPUs, default all; dashboard off,
its logs in Ray's own temp folder, not forwarded here), or an existing cluster (``--address``,
whose nodes must see STUDY_DIR and this package at the same paths). Each task runs ``train`` in a
child process (one torch thread per CPU of the trial) that dies with its worker.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import signal
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from agents.runlog import read_json
from structprior.errors import StructPriorError, printable
from structprior.files import atomic_write_text
from tools.common import check_reps, log_test_use, run_cli, test_arms_in
from tools.study_plan import (
    COST,
    GRID_SCHEDULE,
    STOP_FILE,
    StudyGrid,
    Trial,
    _sets,
    check_study_dir,
    load_grid_file,
    plan,
    read_study_file,
    settle_grid,
    trial_dir,
    trial_done,
    write_study_file,
)
from tools.study_trial import _child_main, _descendants, _proc_cpu_rss, ray_session

STUDY_LOCK = ".study.lock"
MAX_CPUS_PER_TRIAL, MAX_GPUS_PER_TRIAL = 1024, 16  # bounds that refuse typos (1e12, inf) before Ray starts


# --- the driver -------------------------------------------------------------------------------------
@dataclass
class StudyResult:
    study_dir: Path
    trials: list[Trial]
    status: dict[str, str]  # name → done | skipped | failed | stopped | queued
    errors: dict[str, str]
    interrupted: bool
    timing: dict
    aggregate: dict | None = None

    @property
    def failed(self) -> list[str]:
        return [n for n, s in self.status.items() if s == "failed"]

    @property
    def finished(self) -> list[str]:
        return [n for n, s in self.status.items() if s in ("done", "skipped")]


def _say(msg: str, bar=None) -> None:
    from tqdm import tqdm

    tqdm.write(msg, file=sys.stderr) if bar is not None else print(msg, file=sys.stderr)


def run_study(
    study_dir: str | Path,
    grid: StudyGrid | None = None,
    *,
    workers: int | None = None,
    address: str | None = None,
    cpus_per_trial: float = 1.0,
    gpus_per_trial: float = 0.0,
    aggregate: bool = True,
    reps: int = 2000,
    progress: bool | None = None,
) -> StudyResult:
    """Run (or continue) the study in ``study_dir``; ``grid`` None: the one its study.json records."""
    study_dir = Path(study_dir)
    check_study_dir(study_dir, create=False)
    grid = settle_grid(study_dir, grid.checked() if grid is not None else None)
    if not 0 < cpus_per_trial <= MAX_CPUS_PER_TRIAL or not 0 <= gpus_per_trial <= MAX_GPUS_PER_TRIAL:
        raise StructPriorError(f"--cpus-per-trial must be in (0, {MAX_CPUS_PER_TRIAL}] and --gpus-per-trial in "
                               f"[0, {MAX_GPUS_PER_TRIAL}], got {cpus_per_trial:g} and {gpus_per_trial:g}")  # fmt: skip
    if gpus_per_trial and not grid.device.startswith("cuda"):
        raise StructPriorError("--gpus-per-trial gives trials a GPU share; train them there with --device cuda")
    if workers is not None and workers < 1:
        raise StructPriorError(f"--workers must be ≥ 1, got {workers}")
    trials = plan(study_dir, grid)
    for t in trials:
        trial_dir(study_dir, t.name)  # no trial folder that leads out of the study
    check_study_dir(study_dir)
    from agents.checkpoint import run_lock

    with run_lock(study_dir, STUDY_LOCK, "study"):  # one study per folder: a second would undo .stop
        return _session(study_dir, grid, trials, workers, address, cpus_per_trial, gpus_per_trial, aggregate, reps,
                        progress)  # fmt: skip


def _session(study_dir, grid, trials, workers, address, cpus_per_trial, gpus_per_trial, aggregate, reps,
             progress) -> StudyResult:  # fmt: skip
    """One session of the study, under its lock: the study file, the trials on Ray, the aggregate."""
    write_study_file(study_dir, grid, trials)
    with contextlib.suppress(OSError):
        (study_dir / STOP_FILE).unlink()
    status = {t.name: "done" if trial_done(t) else "queued" for t in trials}
    errors: dict[str, str] = {}
    todo = sorted(
        (t for t in trials if status[t.name] == "queued"), key=lambda t: -COST.get(t.actor, 1) * t.total_steps
    )
    timing = {"trials": {}}
    interrupted = False
    t_start = time.perf_counter()
    if todo:
        interrupted = _run_on_ray(study_dir, todo, status, errors, timing, workers, address, cpus_per_trial,
                                  gpus_per_trial, progress)  # fmt: skip
    timing["study_wall_s"] = time.perf_counter() - t_start
    with contextlib.suppress(OSError):
        (study_dir / STOP_FILE).unlink()
    result = StudyResult(study_dir, trials, status, errors, interrupted, timing)
    if aggregate and not interrupted and result.finished:
        from tools.aggregate import aggregate_study

        result.aggregate = aggregate_study(study_dir, reps=reps)
    _write_timing(study_dir, timing)
    return result


def _write_timing(study_dir: Path, timing: dict) -> None:
    """timing.json: wall-clock and CPU of this session (kept apart from the aggregates, which are
    deterministic); sessions accumulate under ``sessions``."""
    path = study_dir / "timing.json"
    old = read_json(path)
    sessions = old.get("sessions", []) if isinstance(old, dict) else []
    atomic_write_text(path, json.dumps({"sessions": [*sessions, timing]}, indent=1))


def _run_on_ray(study_dir, todo, status, errors, timing, workers, address, cpus_per_trial, gpus_per_trial,
                progress) -> bool:  # fmt: skip
    from tqdm import tqdm

    from tools.study_trial import run_trial  # by module name, so Ray's workers import it

    session = uuid.uuid4().hex[:12]
    workers = workers or max(1, int((os.cpu_count() or 1) // cpus_per_trial))
    threads = max(1, int(cpus_per_trial))
    ctx = {"study_dir": str(study_dir.absolute()), "session": session, "threads": threads}
    interrupted = False
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    # Ctrl-C must reach the loop below even when this process inherited SIGINT ignored (a command
    # started in the background by a non-interactive shell: Python then keeps it ignored)
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with ray_session(address, workers, cpus_per_trial, gpus_per_trial) as (ray, init_s):
            timing |= {"ray_init_s": init_s, "session": session, "workers": workers, "address": address}
            ray_pids = [] if address else _descendants(os.getpid())
            cpu0, rss0, threads0 = _proc_cpu_rss(ray_pids)
            timing |= {"ray_idle": {"processes": len(ray_pids), "cpu_s_at_start": cpu0, "rss_mib": rss0 / 2**20,
                                    "threads": threads0}}  # fmt: skip
            t0 = time.perf_counter()
            task = ray.remote(run_trial).options(num_cpus=cpus_per_trial, num_gpus=gpus_per_trial, max_retries=2,
                                                 retry_exceptions=False)  # fmt: skip
            refs = {task.remote(t.to_dict(), ctx): t for t in todo}
            total, done0 = len(status), sum(s == "done" for s in status.values())
            _say(f"study {study_dir}: {total} trials, {done0} finished before, {len(todo)} to run on "
                 f"{'Ray at ' + address if address else f'a local Ray ({workers} CPUs)'}; "
                 f"logs in {study_dir / 'logs'}")  # fmt: skip
            bar = tqdm(total=total, initial=done0, unit="trial", desc="study", disable=None if progress is None
                       else not progress, file=sys.stderr)  # fmt: skip
            started: set[str] = set()
            with bar:
                pending = dict(refs)
                while pending:
                    try:
                        ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                        for ref in ready:
                            t = pending.pop(ref)
                            try:
                                res = ray.get(ref)
                            except Exception as exc:  # the task died (worker killed past its retries, …)
                                res = {"name": t.name, "status": "failed", "error": printable(str(exc).splitlines()[0])}
                            _record(t, res, status, errors, timing, bar, t0)
                        running = _running(study_dir, pending.values(), session)
                        for name in sorted(running - started):
                            _say(f"[{(time.perf_counter() - t0) / 60:6.1f} min] start {name}", bar)
                        started |= running
                        counts = _counts(status, running)
                        bar.set_postfix(counts, refresh=False)
                        bar.refresh()
                    except KeyboardInterrupt:
                        if interrupted:  # a second Ctrl-C: stop waiting; trials die with their workers
                            _say("study: stopping now; running trials save a checkpoint as their workers end", bar)
                            break
                        interrupted = True
                        atomic_write_text(study_dir / STOP_FILE, session)
                        _say("study: interrupted; running trials save a checkpoint and stop, finished trials are "
                             "kept (Ctrl-C again to stop at once); re-run the same command to go on", bar)  # fmt: skip
            ray_pids = [] if address else _descendants(os.getpid())
            cpu1, rss, threads1 = _proc_cpu_rss(ray_pids)
            wall = time.perf_counter() - t0
            self_ru = resource.getrusage(resource.RUSAGE_SELF)
            timing |= {"ray_processes": len(ray_pids), "ray_cpu_s": cpu1, "ray_cpu_s_during_trials": cpu1 - cpu0,
                       "ray_rss_mib": rss / 2**20, "ray_threads": threads1, "trials_wall_s": wall,
                       "driver_cpu_s": self_ru.ru_utime + self_ru.ru_stime,
                       "trial_cpu_s": sum(v.get("cpu_s") or 0 for v in timing["trials"].values())}  # fmt: skip
    finally:
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)
    return interrupted


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _running(study_dir: Path, trials, session: str) -> set[str]:
    out = set()
    for t in trials:
        try:
            if (study_dir / "logs" / f"{t.name}.running").read_text().strip() == session:
                out.add(t.name)
        except OSError:
            pass
    return out


def _counts(status: dict, running: set) -> dict:
    c = {s: sum(v == s for v in status.values()) for s in ("done", "failed", "stopped")}
    return {"done": c["done"], "running": len(running), "failed": c["failed"], **({"stopped": c["stopped"]}
            if c["stopped"] else {})}  # fmt: skip


def _record(t: Trial, res: dict, status, errors, timing, bar, t0) -> None:
    st = res.get("status", "failed")
    status[t.name] = "done" if st == "skipped" else st
    at = f"[{(time.perf_counter() - t0) / 60:6.1f} min]"
    if st in ("done", "skipped"):
        bar.update(1)
        f = res.get("final", {})
        what = f"success {f['success']:.2f}, RMSE {1000 * f['rmse']:.1f} mm, " if "rmse" in f else ""
        _say(f"{at} done  {t.name} ({what}{res.get('wall_s', 0) / 60:.1f} min)", bar)
    elif st == "failed":
        errors[t.name] = res.get("error", "unknown error")
        _say(f"{at} FAILED {t.name}: {errors[t.name]} (log: logs/{t.name}.log)", bar)
    else:
        _say(f"{at} stopped {t.name} (resumes on the next run)", bar)
    timing["trials"][t.name] = {k: res.get(k) for k in ("status", "wall_s", "cpu_s")}


# --- command line -----------------------------------------------------------------------------------
GRID_FLAGS = ("actors", "seeds", "robots", "tasks", "algos", "preset", "sim", "num_envs", "device", "steps",
              "warmup", "batch_size", "eval_every", "eval_episodes", "checkpoint_every", "stability_episodes",
              "paths", "targets")  # fmt: skip


def parser() -> argparse.ArgumentParser:
    from tools.settings import SettingsHelp, setting_help  # the config keys' own help (imports the configs, torch)

    p = argparse.ArgumentParser(prog="study", formatter_class=SettingsHelp, description=__doc__.split("\n")[0],
                                epilog="Evidence (issue 26): tune each compared learner alike on the validation "
                                       "targets first (structprior-tune SEARCH.toml --out DIR; benchmarks/tuning/*.toml, one "
                                       "budget), then report the tuned settings once, with fresh seeds, on the test "
                                       "targets: study DIR --config STUDY.toml --targets test --results results/NAME "
                                       "(benchmarks/study_headline.py does both of the last), or at the search's own "
                                       "training time: benchmarks/tuned_report.py TUNE.json … --out results/NAME.")  # fmt: skip
    p.add_argument("study_dir", type=Path, metavar="STUDY_DIR")
    p.add_argument("--config", type=Path, help="JSON or TOML file with any of the grid settings below")
    grid = StudyGrid()  # the study's own defaults, shown in the help of the flags that set them

    def shown(name: str) -> str:
        v = getattr(grid, name)
        return " ".join(map(str, v)) if isinstance(v, tuple) else "the preset's" if v is None else str(v)

    g = p.add_argument_group("grid: one trial per combination of values (each flag's help is its config key's)")
    for flag, key in (("actors", "actor"), ("seeds", "seed"), ("robots", "robot"), ("tasks", "task.variant"),
                      ("algos", "algo")):  # fmt: skip
        g.add_argument(f"--{flag}", nargs="+", type=int if flag == "seeds" else None, help=setting_help(key, shown(flag)))
    s = p.add_argument_group("settings every trial shares (default: preset twin, the README recipe)")
    for flag, key in (("preset", "preset"), ("sim", "sim"), ("num_envs", "num_envs"), ("device", "device")):
        s.add_argument(f"--{flag.replace('_', '-')}", type=int if flag == "num_envs" else None,
                       help=setting_help(key, shown(flag)))  # fmt: skip
    for flag, key in GRID_SCHEDULE.items():  # each sets one config key: its help is the key's (tools.settings)
        s.add_argument(f"--{flag.replace('_', '-')}", type=int, help=setting_help(key))
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="train --set override (repeatable)")
    s.add_argument("--stability-episodes", type=int, help="episodes per σ of the final stability study")
    s.add_argument("--paths", type=int, help="held-out episodes whose paths are kept (default 3)")
    s.add_argument("--targets", choices=("validation", "test"),
                   help="the target set of each trial's final evaluation and of the report: validation (default; "
                        "what choices are made on) or test (a result's final report only; each use is logged in "
                        "results/test_log.jsonl)")  # fmt: skip
    r = p.add_argument_group("running")
    r.add_argument("--workers", type=int, help="local Ray CPUs (default: all)")
    r.add_argument("--address", help="an existing Ray cluster (e.g. auto or HOST:PORT)")
    r.add_argument("--cpus-per-trial", type=float, default=1.0)
    r.add_argument("--gpus-per-trial", type=float, default=0.0)
    r.add_argument("--reps", type=int, default=2000, help="bootstrap resamples of the aggregate (default 2000)")
    r.add_argument("--no-aggregate", action="store_true")
    r.add_argument("--aggregate-only", action="store_true", help="aggregate the finished trials, train nothing")
    r.add_argument("--results", type=Path,
                   help="also copy the study without checkpoints (each trial's raw files, the aggregate) here")
    r.add_argument("--no-progress", action="store_true")
    return p


def grid_from_args(args) -> StudyGrid | None:
    """The grid the flags and --config give, or None when they give none (use study.json's)."""
    given = {k: getattr(args, k) for k in GRID_FLAGS if getattr(args, k) is not None}
    if args.config is None and not given and not args.set:
        return None
    d = load_grid_file(args.config) if args.config is not None else {}
    base = StudyGrid.from_dict(d, where=f"study config {args.config}") if d else StudyGrid()
    if args.set:  # on top of the file's overrides
        given["set"] = base.set | _sets(args.set, "--set")
    merged = base.to_dict() | given
    return StudyGrid.from_dict(merged, where="the study grid")


def _main(argv: list[str] | None = None) -> int:
    if argv is None and sys.argv[1:2] == ["--child"]:
        return _child_main(sys.argv[2:])
    args = parser().parse_args(argv)
    check_reps(args.reps)
    grid = grid_from_args(args)
    if args.aggregate_only:
        check_study_dir(args.study_dir, create=False)
        settle_grid(args.study_dir, grid)
        from tools.aggregate import aggregate_study

        agg = aggregate_study(args.study_dir, reps=args.reps, results=args.results)
        print(agg["table"])
        return 0
    spent = grid if grid is not None else read_study_file(args.study_dir)  # None: a study given no grid
    arms = [a for r in spent.robots for a in test_arms_in(r)] if spent else []
    if spent and (spent.targets == "test" or arms):  # a report on the test targets or arms spends them: logged
        log_test_use(["study", *(sys.argv[1:] if argv is None else argv)], targets=spent.targets, test_arms=arms)
    res = run_study(args.study_dir, grid, workers=args.workers, address=args.address,
                    cpus_per_trial=args.cpus_per_trial, gpus_per_trial=args.gpus_per_trial,
                    aggregate=False, progress=False if args.no_progress else None)  # fmt: skip
    tm = res.timing
    n_fin, n = len(res.finished), len(res.trials)
    if "ray_init_s" in tm:
        print(f"study: {n_fin}/{n} trials finished, {len(res.failed)} failed; wall {tm['study_wall_s'] / 60:.1f} min; "
              f"Ray: start {tm['ray_init_s']:.1f} s, {tm.get('ray_processes', 0)} processes, "
              f"{tm.get('ray_cpu_s', 0):.0f} CPU-s, {tm.get('ray_rss_mib', 0):.0f} MiB", file=sys.stderr)  # fmt: skip
    if res.interrupted:
        print(
            f"study: interrupted; {n_fin}/{n} trials finished and kept. Continue with: study {args.study_dir}",
            file=sys.stderr,
        )
        return 130
    if res.failed:
        for name in res.failed:
            print(f"study: trial {name} failed: {res.errors.get(name, '')}", file=sys.stderr)
    if not args.no_aggregate and res.finished:
        from tools.aggregate import aggregate_study

        agg = aggregate_study(args.study_dir, reps=args.reps, results=args.results)
        print(agg["table"])
        print(f"aggregate: {agg['out']}")
    return 1 if res.failed else 0


main = run_cli(_main, "study")

if __name__ == "__main__":
    sys.exit(main())
