"""A run's files read back: its logs, ``metrics.jsonl`` and ``episodes.jsonl`` (one JSON object
per line with an integer ``step``; the one reader and the one writer of both), and its small JSON
files (the one reader of config, reference and evaluation files of runs and studies)."""

from __future__ import annotations

import json
from pathlib import Path

from structprior.errors import StructPriorError
from structprior.files import atomic_write_text


def read_jsonl(path: Path, numeric: bool = False) -> tuple[list[dict], int]:
    """The rows of a run log (with ``numeric``, every value besides ``step`` a real number or null,
    as in metrics.jsonl) and how many lines were not rows: a kill mid-append leaves a torn last
    line, and a log is not worth refusing a resume over."""
    if not path.exists():
        return [], 0
    if not path.is_file():  # a pipe would block the read forever
        raise StructPriorError(f"{path} is not a regular file; move it away, then run again")
    rows, bad = [], 0
    for line in path.read_bytes().decode("utf-8", "replace").splitlines():
        try:
            row = json.loads(line)
        except (ValueError, RecursionError):
            row = None
        if isinstance(row, dict) and type(row.get("step")) is int and (not numeric or all(map(_number, row.values()))):
            rows.append(row)
        else:
            bad += line.strip() != ""
    return rows, bad


def _number(v) -> bool:
    return v is None or (isinstance(v, int | float) and not isinstance(v, bool))


def read_json(path: Path, limit: int = 10 * 2**20):
    """A small JSON file of a run or study (config, reference, evaluation), or None when it is missing,
    not a regular file (a pipe would block the read), over ``limit`` bytes or not JSON: such files are
    untrusted, and each caller either makes them again or refuses in its own words."""
    try:
        if not path.is_file() or path.stat().st_size > limit:
            return None
        return json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):
        return None


def append_jsonl(path: Path, row: dict) -> None:
    try:
        with path.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
    except OSError as exc:  # a torn line this may leave is dropped on resume (truncate_jsonl)
        raise StructPriorError(
            f"cannot append to {path}: {exc.strerror or exc}; fix that, then: train --resume {path.parent}"
        ) from None


def truncate_jsonl(path: Path, step: int) -> int:
    """Keep the rows up to ``step`` (the checkpoint we resume from: later ones will be written
    again) and drop lines that are not rows; return how many lines were not rows."""
    rows, bad = read_jsonl(path)
    keep = [r for r in rows if r["step"] <= step]
    if bad or len(keep) < len(rows):
        atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in keep))
    return bad
