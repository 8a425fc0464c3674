"""Glue shared by the command-line tools: robot/URDF resolution and one-line error reporting."""

from __future__ import annotations

import contextlib
import ctypes
import datetime
import json
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import robots
from structprior.chain import Chain, extract_chain
from structprior.errors import StructPriorError, printable
from structprior.prior import StructuralPrior, build_prior


def resolve_robot(name_or_path: str) -> tuple[robots.RobotSpec | None, Path]:
    """A registry name → (spec, its URDF); a path → (the spec whose URDF it is, or None; the path).

    Unlike ``robots.resolve`` this derives no task spec: building a prior needs only the chain.
    """
    if name_or_path in robots.names():
        spec = robots.get(name_or_path)
        return spec, spec.urdf
    path = Path(name_or_path)
    if not path.exists() and path.suffix.lower() != ".urdf" and "/" not in name_or_path:
        raise StructPriorError(
            f"'{name_or_path}' is neither a URDF file nor a known robot ({', '.join(robots.names())})"
        )
    return (robots.registered_for(path) if path.is_file() else None), path


def spec_chain_and_prior(spec: robots.RobotSpec, preset: str = "urdf") -> tuple[Chain, StructuralPrior]:
    """The chain (at the spec's home pose) and prior of a robot spec, with its velocity bound and scale."""
    chain = extract_chain(spec.urdf, ee=spec.ee, base=spec.base, q=spec.home)
    return chain, build_prior(chain, preset, spec.velocity_bound, spec.workspace_scale)


def chain_and_prior(
    name_or_path: str, ee: str | None = None, base: str | None = None, preset: str = "urdf"
) -> tuple[Chain, StructuralPrior, robots.RobotSpec | None]:
    """Build the chain and prior of a robot name or URDF, using the registry's defaults when known."""
    spec, path = resolve_robot(name_or_path)
    use_spec = spec is not None and ee in (None, spec.ee) and base in (None, spec.base)
    if use_spec:
        chain, prior = spec_chain_and_prior(spec, preset)
    else:
        chain = extract_chain(path, ee=ee, base=base)
        prior = build_prior(chain, preset)
    return chain, prior, spec if use_spec else None


def probe_folder(path: str | Path, flag: str) -> None:
    """Refuse an output whose existing folder takes no new file (read-only, /proc), before any work.

    A real create-and-remove, not os.access: root passes every access check yet cannot write /proc.
    A folder that does not exist yet is created by the write itself.
    """
    folder = Path(path).absolute().parent
    if not folder.is_dir():
        return
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=f".{Path(path).name}.", suffix=".probe")
    except OSError as exc:
        raise StructPriorError(
            f"{flag} {path}: cannot write in {folder} ({exc.strerror}); pick another folder"
        ) from None
    os.close(fd)
    os.unlink(name)


#: free space a recording's disk must have before we start one (a prior recording is ~1 MiB, an inspect one a few)
MIN_FREE_BYTES = 64 * 2**20


def check_free_space(path: str | Path, flag: str, need: int = MIN_FREE_BYTES) -> None:
    """Refuse, before any work, a recording on a (nearly) full disk.

    Why: when a write fails mid-recording, Rerun's file sink can block the process forever (its
    writer thread dies while the logging thread waits on it), so a full disk must be caught first.
    """
    folder = Path(path).absolute().parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        st = os.statvfs(folder)
    except OSError:
        return  # no statistics (some network file systems): the write itself will tell
    free = st.f_bavail * st.f_frsize
    if free < need:
        raise StructPriorError(
            f"{flag} {path}: only {free / 2**20:.1f} MiB free on that disk, a recording needs up to "
            f"{need // 2**20} MiB; free some space or pick another disk"
        )


@contextlib.contextmanager
def staged_output(path: str | Path, flag: str) -> Iterator[Path]:
    """A fresh temp path beside ``path`` to write into; renamed over ``path`` only when the block succeeds.

    Why: Rerun's save sink writes straight into its target, so a failed recording (disk full, a
    refused write) would otherwise leave the old file destroyed. Here the old file survives any
    failure, and the failure is one :class:`StructPriorError` line.
    """
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp.rrd")
        os.close(fd)
    except OSError as exc:
        raise StructPriorError(f"{flag} {p}: cannot write in that folder ({exc.strerror}); pick another path") from None
    tmp, done = Path(name), False
    try:
        yield tmp
        if tmp.stat().st_size == 0:
            raise StructPriorError(f"{flag} {p}: nothing was written; check free space and try again")
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600; give the file ordinary permissions
        os.replace(tmp, p)
        done = True
    except OSError as exc:
        raise StructPriorError(
            f"cannot write {flag} {p}: {exc.strerror or exc}; pick another path or free space"
        ) from None
    except RuntimeError as exc:  # rerun's file sink reports a failed write ("File-writer thread ...") this way
        if "file" not in str(exc).lower() and "write" not in str(exc).lower():
            raise
        raise StructPriorError(f"cannot write {flag} {p}: {str(exc).splitlines()[0]}; check free space") from None
    finally:
        if not done:
            tmp.unlink(missing_ok=True)


def set_threads(threads: int | None) -> None:
    """Torch CPU threads for a command (train, evaluate): one on a machine with ≤ 2 cores, where
    PyBullet, Rerun's writer and a second OpenMP thread otherwise fight for the cores (GT quick
    steps ran 1.57× faster with one), else ``threads`` or torch's default."""
    import torch

    if threads is None and (os.cpu_count() or 1) <= 2:
        threads = 1
    if threads is not None:
        if not 1 <= threads <= 1024:
            raise StructPriorError(f"--threads must be between 1 and 1024, got {threads}")
        torch.set_num_threads(threads)


def run_cli(main: Callable[[list[str] | None], int], prog: str) -> Callable[[list[str] | None], int]:
    """Wrap a CLI entry so bad input prints one line and exits with code 2, never a traceback."""

    def wrapped(argv: list[str] | None = None) -> int:
        try:
            return main(argv)
        except (StructPriorError, robots.UnknownRobotError) as exc:
            print(f"{prog}: error: {printable(str(exc))}", file=sys.stderr)
            return 2
        except OSError as exc:  # any file problem not caught nearer its cause: still one line
            where = f"{exc.filename}: " if exc.filename else ""
            print(f"{prog}: error: {printable(where + (exc.strerror or str(exc)))}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"{prog}: interrupted", file=sys.stderr)
            return 130

    return wrapped


MAX_REPS = 100_000  # bootstrap resamples: 2000 give CIs to ~1 %; 10⁹ would need ~7 GiB per statistic


def check_reps(reps: int) -> int:
    """``--reps`` of study and aggregate: a number of bootstrap resamples in [100, MAX_REPS]."""
    if not 100 <= reps <= MAX_REPS:
        raise StructPriorError(f"--reps must be between 100 and {MAX_REPS}, got {reps}")
    return reps


def resolve_robots(arg: str, flag: str = "--robot", **overrides) -> list[robots.RobotSpec]:
    """The arms of a comma-separated ``--robot`` list (registered names, example-robot-data names or
    URDF paths, each with ``overrides``): the one resolver of train, evaluate and study. Refuses
    empty or repeated entries and two entries that are one arm (the same URDF file, base and
    end-effector under two names would train as two arms)."""
    from tools.config import robot_names  # lazy: tools.config imports the agents

    names = robot_names(str(arg))
    if "" in names or len(set(names)) < len(names):
        raise StructPriorError(f"{flag} '{printable(str(arg), 200)}' lists an empty or repeated robot; "
                               "give distinct names, comma-separated")  # fmt: skip
    specs = [robots.resolve(name, **overrides) for name in names]
    seen: dict[tuple, str] = {}
    for name, s in zip(names, specs):
        key = (os.path.realpath(s.urdf), s.base, s.ee)
        if key in seen:
            raise StructPriorError(f"{flag}: '{printable(seen[key], 80)}' and '{printable(name, 80)}' are the same arm "
                                   f"({printable(str(s.urdf), 120)}); give each arm once")  # fmt: skip
        seen[key] = name
    if len({s.name for s in specs}) < len(specs):
        raise StructPriorError(f"{flag} '{printable(str(arg), 200)}' names two robots of the same name; "
                               "give distinct arms")  # fmt: skip
    return specs


def keep_freed_memory(limit: int = 1 << 30) -> bool:
    """Ask glibc's malloc to keep freed memory for reuse (up to ``limit`` bytes) instead of handing
    each large block back to the kernel. A training step allocates and frees the same few-MB tensors
    every update; returned to the kernel, each comes back as fresh pages that fault and are zeroed
    again (huge pages where transparent huge pages are on). On GT's actor update at batch 128 one
    alternation read 49 → 53-54 % of the matmul peak, a second A/B no clear change
    (benchmarks/bench_update.py --default-malloc, RESULTS.md bench_update). The same as
    MALLOC_MMAP_THRESHOLD_/MALLOC_TRIM_THRESHOLD_ in the environment; a no-op (False) off glibc."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's malloc.h
        return bool(libc.mallopt(m_mmap_threshold, limit)) and bool(libc.mallopt(m_trim_threshold, limit))
    except (OSError, AttributeError):
        return False


TEST_LOG = Path(__file__).resolve().parents[1] / "results" / "test_log.jsonl"


def test_arms_in(robot: str | None) -> list[str]:
    """The registry's test arms (robots.TEST_ARMS) that a --robot value names."""
    return [r for r in robots_named(robot) if r in robots.TEST_ARMS] if robot else []


def robots_named(robot: str) -> list[str]:
    from tools.config import robot_names  # (tools.config imports torch)

    return robot_names(robot)


def log_test_use(command: list[str], **what) -> None:
    """Append one use of the test targets or test arms to results/test_log.jsonl: how often the test
    sets were looked at is part of the evidence (issue 26)."""
    row = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), "command": command, **what}
    try:
        TEST_LOG.parent.mkdir(parents=True, exist_ok=True)
        with TEST_LOG.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
    except OSError as exc:
        raise StructPriorError(f"cannot log this test-set use in {TEST_LOG} ({exc.strerror}); fix that first") from None


def with_trajectory(task, trajectory: str | None, followable: bool = False):
    """``task`` (a TaskConfig; None: the tracking task) following ``trajectory`` (--trajectory: families or a
    CSV/NPY file, envs.trajectory) and, with ``followable`` (--followable), drawing only references the arm
    can follow; ``task`` itself when neither is given. Checked: one line if bad."""
    from dataclasses import replace

    from envs import make_task

    if trajectory is None and not followable:
        return task
    task = task if task is not None else make_task("tracking")
    return replace(task, trajectory=trajectory or task.trajectory, followable=followable or task.followable)
