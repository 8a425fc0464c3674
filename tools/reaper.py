"""Ray's leftovers when a study is killed with SIGKILL: a watcher that ends them at once.

A local Ray's GCS and raylet die with the study, but its DashboardAgent and RuntimeEnvAgent then
try to report the raylet's death to the (dead) GCS with a 60 s timeout before they exit
(``ray._private.process_watcher.report_raylet_error_logs``), and a worker still starting lingers as
long. ``study`` starts this watcher before Ray and keeps the write end of its stdin: when the study
dies, however it dies, the kernel closes that pipe and the watcher kills

- the Ray processes of the study's process group (Ray's daemons and agents stay in their driver's
  group; the watcher has a session of its own, trials' ``train`` processes too), and
- the workers of the study's raylet (each has its own group; their environment names the raylet:
  ``RAY_RAYLET_PID``), the raylet's PID learnt while the study ran.

Trials' ``train`` processes are not among them: they stop on their own, with a checkpoint (SIGTERM
from PR_SET_PDEATHSIG, ``tools.study_trial._child_main``).

    python -m tools.reaper PGID   (stdin: a pipe held by the study)
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from pathlib import Path


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def is_ray(cmdline: bytes) -> bool:
    """A Ray daemon, agent or worker (Ray renames its Python processes ``ray::NAME``)."""
    return cmdline.startswith(b"ray::") or b"/site-packages/ray/" in cmdline


def _pids() -> list[int]:
    return [int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit() and int(d.name) != os.getpid()]


def ray_of_group(pgid: int) -> list[int]:
    """The Ray processes in process group ``pgid``."""
    return [p for p in _pids() if (st := _stat(p)) and st[2] == str(pgid) and is_ray(_cmdline(p))]


def raylets_of_group(pgid: int) -> set[int]:
    return {p for p in ray_of_group(pgid) if b"/raylet/raylet" in _cmdline(p)}


def workers_of(raylets: set[int]) -> list[int]:
    """Ray workers started by one of ``raylets`` (their environment says ``RAY_RAYLET_PID=…``)."""
    marks = {f"RAY_RAYLET_PID={p}".encode() for p in raylets}
    out = []
    for p in _pids():
        try:
            env = set(Path(f"/proc/{p}/environ").read_bytes().split(b"\0"))
        except OSError:  # gone, or another user's
            continue
        if env & marks and is_ray(_cmdline(p)):
            out.append(p)
    return out


def reap(pgid: int, raylets: set[int]) -> int:
    """SIGKILL the Ray processes of group ``pgid`` and the workers of ``raylets``; returns how many."""
    killed = 0
    for pid in set(ray_of_group(pgid)) | set(workers_of(raylets)):
        try:
            os.kill(pid, signal.SIGKILL)
            killed += 1
        except OSError:  # gone meanwhile
            pass
    return killed


def watch() -> subprocess.Popen:
    """Start the watcher of this process's group (call before Ray starts); ``release`` ends it."""
    # its own session: a Ctrl-C to the study's process group must not end the watcher first
    return subprocess.Popen([sys.executable, "-m", "tools.reaper", str(os.getpgid(0))], stdin=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)  # fmt: skip


def release(proc: subprocess.Popen) -> None:
    """After ``ray.shutdown``: let the watcher kill whatever shutdown left, and wait for it."""
    proc.stdin.close()
    proc.wait()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not args[0].isdigit():
        print("usage: python -m tools.reaper PGID (started by study, with a pipe on stdin)", file=sys.stderr)
        return 2
    pgid, raylets = int(args[0]), set()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:  # until EOF; meanwhile learn the raylet's PID (once, a scan per second until then)
        ready, _, _ = select.select([sys.stdin.buffer], [], [], None if raylets else 1.0)
        if ready and not os.read(sys.stdin.fileno(), 4096):
            break
        if not raylets:
            raylets = raylets_of_group(pgid)
    reap(pgid, raylets)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
