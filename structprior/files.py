"""Output files: atomic writes, and checks that refuse a target writing would destroy.

Every output path is untrusted input too. :func:`check_output_path` refuses what must never be
written over (a directory, a device or pipe, one of the command's own inputs, a path under a file);
:func:`atomic_write` writes a temp file in the same folder and renames it over the target, so a
reader sees the old file or the new one, never half of one, and the old file survives any failure.
Every OS error on the way becomes one :class:`StructPriorError` line.
"""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import BinaryIO

from structprior.errors import StructPriorError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a named pipe"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_output_path(path: str | Path, *, inputs: Iterable[str | Path] = (), flag: str = "--out") -> Path:
    """Return ``path`` if a regular file may be (over)written there, else raise one clear line.

    Refused: an existing target that is not a regular file (a directory, ``/dev/…``, a pipe), a
    target that is one of ``inputs`` (writing would destroy the input), a parent that is a file.
    """
    p = Path(path)
    if str(path) == "":
        raise StructPriorError(f"{flag} is empty; give a file path")
    try:
        st = p.stat() if p.exists() else None
    except OSError as exc:
        raise StructPriorError(f"{flag} {p}: cannot use it ({exc.strerror})") from None
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise StructPriorError(f"{flag} {p} is {_kind(st.st_mode)}; give a path to a regular file")
    for src in inputs:
        if src is not None and (_same(p, Path(src)) or p.absolute() == Path(src).absolute()):
            raise StructPriorError(f"{flag} {p} is also an input of this command; writing it would destroy it")
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise StructPriorError(f"{flag} {p} lies under {parent}, which is a file, not a folder")
            break
    return p


def check_distinct_outputs(**outputs: str | Path | None) -> None:
    """Refuse two outputs of one command that name the same file (one would be lost)."""
    seen: dict[Path, str] = {}
    for flag, path in outputs.items():
        if path is None:
            continue
        key = Path(path).absolute()
        if key in seen:
            raise StructPriorError(f"--{seen[key]} and --{flag} both name {path}; one would overwrite the other")
        seen[key] = flag


def make_folder(path: Path, what: str, fix: str) -> None:
    """Create the folder ``path`` (and its parents), or raise one line: ``what`` names it, ``fix`` says
    what to do. A file on the way, a dangling symlink or a non-folder there is named as such."""
    for parent in reversed(path.absolute().parents):  # a file on the way: name it, not ENOTDIR
        if parent.exists() and not parent.is_dir():
            raise StructPriorError(f"{what} lies under {parent}, which is a file, not a folder")
    try:
        st = os.stat(path)
    except FileNotFoundError:
        st = None
        if os.path.islink(path):
            raise StructPriorError(f"{what} is a symlink to nothing; {fix}") from None
    except OSError as exc:
        raise StructPriorError(f"{what}: cannot use it ({exc.strerror}); {fix}") from None
    if st is not None and not stat.S_ISDIR(st.st_mode):
        kind = "a regular file" if stat.S_ISREG(st.st_mode) else _kind(st.st_mode)
        raise StructPriorError(f"{what} is {kind}; it must be a folder: {fix}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StructPriorError(f"cannot create {what}: {exc.strerror}; {fix}") from None


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """Call ``write(fh)`` on a temp file in the same folder, fsync it, then rename over ``path``.

    An OS error (read-only folder, disk full, path under a file) is one :class:`StructPriorError`
    line; the temp file is removed and an existing ``path`` is left as it was.
    """
    p = check_output_path(path, flag="output")
    tmp = None
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file ordinary permissions
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
        tmp = None
    except OSError as exc:
        raise StructPriorError(f"cannot write {p}: {exc.strerror or exc}; pick another path or free space") from None
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda fh: fh.write(text.encode()))


def read_regular_bytes(path: str | Path, what: str, hint: str, limit: int) -> bytes:
    """Read an input file; missing, a directory, a pipe or device, unreadable or over ``limit``: one clear line.

    The file is opened non-blocking and checked with fstat, so a named pipe or device is refused
    without ever blocking on it or reading from it. ``hint`` is the fix a missing file's message names.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise StructPriorError(f"{what} not found: {p} ({hint})") from None
    except IsADirectoryError:
        raise StructPriorError(f"{p} is a directory, not a {what}; give the path of a file ({hint})") from None
    except OSError as exc:
        raise StructPriorError(f"cannot read {p}: {exc.strerror}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        if stat.S_ISDIR(st.st_mode):
            raise StructPriorError(f"{p} is a directory, not a {what}; give the path of a file ({hint})")
        raise StructPriorError(f"{p} is {_kind(st.st_mode)}, not a {what}; give a path to a regular file")
    with os.fdopen(fd, "rb") as fh:
        if st.st_size > limit:
            raise StructPriorError(f"{p} is larger than {limit // 2**20} MiB; refusing to read it as a {what}")
        try:
            return fh.read(limit + 1)
        except OSError as exc:
            raise StructPriorError(f"cannot read {p}: {exc.strerror}") from None
