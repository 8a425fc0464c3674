"""Checkpoints and the run directory that holds them; both are untrusted input when read back.

A checkpoint is written atomically and carries a sha256 digest of its contents (every tensor's
bytes, every number and name): bit rot, a torn copy or a hand edit is refused on load instead of
training on weights of 8e28. It is loaded with ``torch.load(weights_only=True)`` (tensors and plain
containers only, so a pickle that would run code is refused), then checked: schema, version,
digest, no NaN or infinite tensor, robot and actor. The trainer then checks that every tensor fits
the run (:func:`check_like`) before it changes anything.

A run directory is written by one `train` at a time: :func:`run_lock` holds an exclusive
``flock`` on its ``.train.lock`` (the kernel drops it when the process dies, so a killed run
never blocks the next). Under the lock, :func:`remove_leftovers` deletes temp files of writes a
kill interrupted.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import pickle
import re
import stat
from collections.abc import Iterator
from pathlib import Path

import torch

from structprior.errors import StructPriorError, printable
from structprior.files import atomic_write

SCHEMA = "structprior.checkpoint"
VERSION = 3  # 3: sha256 digest of the contents; 2: observation layout, task and robot spec recorded
READABLE = (2, 3)  # version 2 has no digest: read, but only the content checks apply
CHECKPOINT_NAME = "checkpoint.pt"
LOCK_NAME = ".train.lock"
ZIP_MAGIC = b"PK\x03\x04"  # torch.save's format is a zip archive


# --- digest and content checks -------------------------------------------------------------------
def _feed(h, x, where: str) -> None:
    """Hash ``x`` canonically: its structure, types and values, whatever order torch stored it in."""
    if isinstance(x, torch.Tensor):
        t = x.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().data)
    elif isinstance(x, dict):
        h.update(f"D{len(x)}|".encode())
        for k in sorted(x, key=repr):
            _feed(h, k, where)
            _feed(h, x[k], f"{where}.{k}")
    elif isinstance(x, list | tuple):
        h.update(f"{type(x).__name__[0]}{len(x)}|".encode())
        for i, v in enumerate(x):
            _feed(h, v, f"{where}[{i}]")
    elif x is None or isinstance(x, bool | int | float | str | bytes):
        r = repr(x)
        h.update(f"{type(x).__name__}{len(r)}:{r}|".encode())
    else:
        raise StructPriorError(f"checkpoint field {where} holds a {type(x).__name__}, not plain data")


def digest(payload: dict) -> str:
    """sha256 of a checkpoint's contents, its ``digest`` entry left out."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in payload.items() if k != "digest"}, "checkpoint")
    return h.hexdigest()


def non_finite(x, where: str = "") -> str | None:
    """The path of the first floating tensor in ``x`` holding NaN or ±inf, else None."""
    if isinstance(x, torch.Tensor):
        bad = (x.is_floating_point() or x.is_complex()) and not bool(torch.isfinite(x).all())
        return (where or "the checkpoint") if bad else None
    items = x.items() if isinstance(x, dict) else enumerate(x) if isinstance(x, list | tuple) else ()
    return next((w for k, v in items if (w := non_finite(v, f"{where}.{k}" if where else str(k)))), None)


def check_like(value, ref, where: str) -> None:
    """Refuse ``value`` unless it has ``ref``'s structure: same dict keys, list lengths, scalar
    types, and tensors of the same dtype and shape (``ref`` is what this run would save itself)."""
    if isinstance(ref, torch.Tensor):
        if not isinstance(value, torch.Tensor):
            raise StructPriorError(f"{where} should be a tensor, is a {type(value).__name__}")
        if value.dtype != ref.dtype or value.shape != ref.shape:
            raise StructPriorError(
                f"{where} is a {value.dtype} tensor of shape {tuple(value.shape)}; "
                f"this run needs {ref.dtype} {tuple(ref.shape)}"
            )
    elif isinstance(ref, dict):
        if not isinstance(value, dict):
            raise StructPriorError(f"{where} should be a mapping, is a {type(value).__name__}")
        if set(value) != set(ref):
            diff = sorted(map(str, set(value) ^ set(ref)))
            raise StructPriorError(f"{where} has other entries than this run's ({', '.join(diff[:5])})")
        for k in ref:
            check_like(value[k], ref[k], f"{where}.{k}")
    elif isinstance(ref, list | tuple):
        if not isinstance(value, list | tuple) or len(value) != len(ref):
            raise StructPriorError(f"{where} should be a list of {len(ref)}")
        for i, (v, r) in enumerate(zip(value, ref)):
            check_like(v, r, f"{where}[{i}]")
    elif ref is not None and not (type(value) is type(ref) or (type(ref) is float and type(value) is int)):
        raise StructPriorError(f"{where} should be a {type(ref).__name__}, is {printable(repr(value), 60)}")


# --- save and load --------------------------------------------------------------------------------
def save_checkpoint(path: Path, payload: dict) -> None:
    """Write ``payload`` with schema, version and digest, atomically (temp file, fsync, rename)."""
    ck = {k: v for k, v in payload.items() if k != "digest"} | {"schema": SCHEMA, "version": VERSION}
    ck["digest"] = {"sha256": digest(ck)}
    atomic_write(path, lambda fh: torch.save(ck, fh))


def resolve_checkpoint(path_or_dir: str | Path) -> Path:
    p = Path(path_or_dir)
    if p.is_dir():
        p = p / CHECKPOINT_NAME
    if p.is_dir():
        raise StructPriorError(f"{p} is a directory, not a checkpoint file")
    if not p.is_file():
        if p.exists():
            raise StructPriorError(f"{p} is not a regular file; give a run directory or its {CHECKPOINT_NAME}")
        raise StructPriorError(f"no checkpoint at {p}; give a run directory made by `train` or its {CHECKPOINT_NAME}")
    return p


def first_line(exc: BaseException) -> str:
    """The first sentence of an exception's message (torch's go on for lines), or its type."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return printable(lines[0].split(". ")[0], 200) if lines else type(exc).__name__


def _read(p: Path) -> dict:
    """``torch.load`` of an untrusted file, every failure one line (never torch's unsafe-load advice)."""
    with p.open("rb") as fh:
        head = fh.read(4)
    if not head:
        raise StructPriorError(f"{p} is empty (0 bytes), not a checkpoint; restore a copy or train the run again")
    if head != ZIP_MAGIC:
        raise StructPriorError(f"{p} is not a checkpoint (not a PyTorch file); give the {CHECKPOINT_NAME} of a run")
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"GLOBAL ([\w.]+)", str(exc))
        what = f"it asks to import {found.group(1)}" if found else "it holds objects other than plain data"
        why = "structprior checkpoints hold only tensors and numbers"
        raise StructPriorError(f"{p} was refused: {what}; {why}") from None
    except Exception as exc:  # any parser failure on untrusted bytes (zip, pickle, storage) means damage
        raise StructPriorError(f"{p} is damaged, not a readable checkpoint ({first_line(exc)})") from None


def load_checkpoint(path_or_dir: str | Path, robot: str | None = None, actor: str | None = None) -> dict:
    """Read and check a checkpoint (see the module doc); refuse it with one line if anything is off."""
    p = resolve_checkpoint(path_or_dir)
    ck = _read(p)
    if not isinstance(ck, dict) or ck.get("schema") != SCHEMA:
        raise StructPriorError(f"{p} is not a structprior checkpoint")
    if ck.get("version") not in READABLE:
        raise StructPriorError(
            f"{p} has checkpoint schema version {ck.get('version')!r}; this structprior reads version {VERSION}"
        )
    if ck["version"] >= 3:
        saved = ck.get("digest")
        if not isinstance(saved, dict) or not isinstance(saved.get("sha256"), str):
            raise StructPriorError(f"{p} has no digest (it was not written by `train`); restore a copy")
        if saved["sha256"] != digest(ck):
            raise StructPriorError(
                f"{p} is damaged: its contents do not match their sha256 digest; restore a copy or train again"
            )
    bad = non_finite(ck)
    if bad:
        raise StructPriorError(f"{p} holds NaN or infinite values ({bad}); it cannot be trained on or evaluated")
    cfg = ck.get("config")
    if not isinstance(cfg, dict) or not all(isinstance(cfg.get(k), str) for k in ("robot", "actor")):
        raise StructPriorError(f"{p} has no valid run config")
    if robot is not None and cfg["robot"] != robot:
        raise StructPriorError(f"{p} is a checkpoint of robot '{cfg['robot']}', not '{robot}'")
    if actor is not None and cfg["actor"] != actor:
        raise StructPriorError(f"{p} is a checkpoint of actor '{cfg['actor']}', not '{actor}'")
    return ck


# --- run directories ------------------------------------------------------------------------------
@contextlib.contextmanager
def run_lock(run_dir: Path, name: str = LOCK_NAME, command: str = "train") -> Iterator[None]:
    """Hold the exclusive lock ``name`` of ``run_dir`` (refuse, naming the holder's PID, if another
    ``command`` has it): a run's (train) or a study's (study)."""
    path = run_dir / name
    try:  # O_NOFOLLOW: a planted symlink must not make us truncate some other file
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        why = "it is a symlink" if exc.errno == errno.ELOOP else exc.strerror
        raise StructPriorError(f"cannot lock run directory {run_dir} ({path.name}: {why}); pick another") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise StructPriorError(f"{path} is not a regular file; remove it")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            who = f"PID {pid}" if pid.isdigit() else "another process"
            raise StructPriorError(
                f"{'run' if command == 'train' else command} directory {run_dir} is in use by another {command} "
                f"({who}); wait for it to end or stop it first"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def is_leftover(name: str) -> bool:
    """A temp file of :func:`structprior.files.atomic_write` (``.NAME.XXXXXXXX.tmp``)."""
    return name.startswith(".") and name.endswith(".tmp")


def remove_leftovers(run_dir: Path) -> list[str]:
    """Delete temp files that killed writes left (call under :func:`run_lock`: no writer is active)."""
    gone = []
    for p in run_dir.iterdir():
        if is_leftover(p.name) and (p.is_symlink() or p.is_file()):
            p.unlink()
            gone.append(p.name)
    return gone
