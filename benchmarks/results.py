"""Write a benchmark's table into RESULTS.md, in place, with the command, machine and date.

Each benchmark owns one block of RESULTS.md::

    <!-- results:bench_env -->
    Command: `python benchmarks/bench_env.py`

    Machine: Linux x86_64, 2 CPUs (Intel(R) Xeon(R) Processor), 23.4 GiB RAM, Python 3.11.7, torch 2.13.0+cpu, no GPU

    Date: 2026-12-13

    ```text
    ...the table the benchmark printed...
    ```
    <!-- /results:bench_env -->

``record(name, table)`` replaces everything between the two markers (text around them, such as
the section heading and notes, is kept) or, when the markers are absent, appends a new section
with a heading at the end of the file. The file is written atomically: a temporary file in the
same folder, then ``os.replace`` (``structprior.files.atomic_write_text``). Torch is imported, if
installed, to name its version and the GPU.

From a benchmark run as ``python benchmarks/bench_x.py`` (``benchmarks/`` is then on
``sys.path``)::

    from results import record
    record("bench_x", table_text)

``python benchmarks/results.py`` prints :func:`machine`.
"""

from __future__ import annotations

import contextlib
import datetime
import io
import os
import platform
import re
import shlex
import sys
from pathlib import Path

from structprior.files import atomic_write_text

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "RESULTS.md"
_NAME = re.compile(r"[A-Za-z0-9_.-]+")


def _cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, else platform's guess, else ''."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, sep, value = line.partition(":")
                if sep and key.strip().lower() in ("model name", "hardware", "cpu model", "processor model"):
                    if value.strip():
                        return value.strip()
    except OSError:
        pass
    return platform.processor() or ""


def _memory() -> str:
    """Total memory from /proc/meminfo, e.g. '23.4 GiB RAM', else ''."""
    try:
        with open("/proc/meminfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    kib = int(line.split()[1])
                    return f"{kib / 2**20:.1f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    return ""


def _torch() -> str:
    """'torch 2.13.0+cpu, no GPU' / 'torch 2.5.1, GPU: NVIDIA H100 80GB HBM3' / 'no torch'."""
    torch = sys.modules.get("torch")
    if torch is None:
        try:
            import torch  # optional
        except Exception:  # any failure to import means "no usable torch"
            return "no torch"
    text = f"torch {getattr(torch, '__version__', '?')}"
    try:
        if torch.cuda.is_available():
            names = sorted({torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())})
            count = torch.cuda.device_count()
            return f"{text}, GPU: {' + '.join(names)}" + (f" ×{count}" if count > 1 and len(names) == 1 else "")
    except Exception:  # a broken CUDA setup still has a CPU
        pass
    return f"{text}, no GPU"


def machine() -> str:
    """One line naming the machine a figure was measured on: OS, CPUs, memory, Python, torch, GPU."""
    cpus = os.cpu_count() or 0
    model = _cpu_model()
    parts = [
        f"{platform.system()} {platform.machine()}".strip(),
        f"{cpus} CPU{'s' if cpus != 1 else ''}" + (f" ({model})" if model else ""),
        _memory(),
        f"Python {platform.python_version()}",
        _torch(),
    ]
    return ", ".join(p for p in parts if p)


def _default_command() -> str:
    """``python`` + the invoking argv, paths inside the repository made relative to it."""
    args = list(sys.argv)
    if args and args[0]:
        try:
            args[0] = str(Path(args[0]).resolve().relative_to(REPO))
        except ValueError:
            pass
    return shlex.join(["python", *args]) if args and args[0] else "python"


def _code(text: str) -> str:
    """Inline Markdown code that survives backticks inside ``text``."""
    ticks = max((len(m) for m in re.findall(r"`+", text)), default=0)
    fence = "`" * (ticks + 1)
    pad = " " if ticks else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- results:{name} -->", f"<!-- /results:{name} -->"


def block(name: str, table: str, command: str | None = None, date: str | None = None) -> str:
    """The marked block ``record`` writes, markers included (no trailing newline)."""
    if not _NAME.fullmatch(name):
        raise ValueError(f"benchmark name {name!r} must be letters, digits, '_', '.' or '-'")
    start, end = _markers(name)
    body = table.strip("\n").rstrip()
    ticks = max((len(m) for m in re.findall(r"`{3,}", body)), default=0)
    fence = "`" * max(3, ticks + 1)
    command = _default_command() if command is None else command
    date = date or datetime.date.today().isoformat()
    return "\n".join(
        [
            start,
            f"Command: {_code(command)}",
            "",
            f"Machine: {machine()}",
            "",
            f"Date: {date}",
            "",
            f"{fence}text",
            body,
            fence,
            end,
        ]
    )


def record(name: str, table: str, command: str | None = None, path: str | Path = RESULTS) -> None:
    """Put ``table`` into the ``name`` block of ``path`` (RESULTS.md), with command, machine and date.

    ``command`` defaults to ``python`` + this process's argv. An existing block is replaced in
    place; a missing one is appended as a new ``## name`` section. A start marker without its end
    marker, or a block that appears twice, is an error and leaves the file untouched.
    """
    path = Path(path)
    new = block(name, table, command)
    start, end = _markers(name)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        text = "# Results\n"
    n_start, n_end = text.count(start), text.count(end)
    if n_start == 0 and n_end == 0:
        text = text.rstrip("\n") + f"\n\n## {name}\n\n{new}\n"
    elif n_start == 1 and n_end == 1 and text.index(start) < text.index(end):
        i, j = text.index(start), text.index(end) + len(end)
        text = text[:i] + new + text[j:]
    else:
        raise ValueError(
            f"{path}: expected one '{start}' followed by one '{end}', found {n_start} and {n_end}; fix the file by hand"
        )
    atomic_write_text(path, text)


if __name__ == "__main__":
    print(machine())


@contextlib.contextmanager
def recorded(name: str, enabled: bool, path: str | Path = RESULTS):
    """Tee what the benchmark prints inside the block; with ``enabled`` (``--record``), write it to
    ``path`` (RESULTS.md) as block ``name`` when the block ends without error, with the command line
    less ``--record`` (and its ``NAME``)."""
    buf = io.StringIO()

    class Tee(io.TextIOBase):
        def write(self, s):
            buf.write(s)
            return sys.__stdout__.write(s)

        def flush(self):
            sys.__stdout__.flush()

    with contextlib.redirect_stdout(Tee()):
        yield
    if enabled:
        argv = list(sys.argv)
        if "--record" in argv:  # the flag, and its value where it takes one (``--record NAME``)
            i = argv.index("--record")
            del argv[i : i + (2 if argv[i + 1 : i + 2] == [name] else 1)]
        record(name, buf.getvalue().rstrip("\n"), shlex.join([".venv/bin/python", *argv]), path)
        print(f"recorded block '{name}' in {path}")
