"""Checkpoints: atomic writes, and loading that treats the file as untrusted input.

A checkpoint is loaded with ``torch.load(weights_only=True)``: tensors and plain containers only,
so a pickle that would run code is refused. Schema, robot and actor are checked before use.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import torch

from structprior.errors import StructPriorError
from structprior.files import atomic_write

SCHEMA = "structprior.checkpoint"
VERSION = 2  # 2: observation layout, task and robot spec recorded; one collection loop
CHECKPOINT_NAME = "checkpoint.pt"


def save_checkpoint(path: Path, payload: dict) -> None:
    """Write ``payload`` atomically (temp file in the same folder, fsync, rename over ``path``)."""
    atomic_write(path, lambda fh: torch.save({"schema": SCHEMA, "version": VERSION, **payload}, fh))


def resolve_checkpoint(path_or_dir: str | Path) -> Path:
    p = Path(path_or_dir)
    if p.is_dir():
        p = p / CHECKPOINT_NAME
    if not p.is_file():
        raise StructPriorError(f"no checkpoint at {p}; give a run directory made by `train` or its {CHECKPOINT_NAME}")
    return p


def load_checkpoint(path_or_dir: str | Path, robot: str | None = None, actor: str | None = None) -> dict:
    p = resolve_checkpoint(path_or_dir)
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise StructPriorError(
            f"{p} is not a plain-data checkpoint and was refused (it may run code when unpickled): {first}"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError) as exc:
        raise StructPriorError(f"{p} is not a readable checkpoint ({str(exc).splitlines()[0]})") from None
    if not isinstance(ck, dict) or ck.get("schema") != SCHEMA:
        raise StructPriorError(f"{p} is not a structprior checkpoint")
    if ck.get("version") != VERSION:
        raise StructPriorError(
            f"{p} has checkpoint schema version {ck.get('version')!r}; this structprior reads version {VERSION}"
        )
    cfg = ck["config"]
    if robot is not None and cfg["robot"] != robot:
        raise StructPriorError(f"{p} is a checkpoint of robot '{cfg['robot']}', not '{robot}'")
    if actor is not None and cfg["actor"] != actor:
        raise StructPriorError(f"{p} is a checkpoint of actor '{cfg['actor']}', not '{actor}'")
    return ck
