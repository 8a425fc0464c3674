"""A corpus of hostile and broken inputs (issue 10), one :class:`Case` per attack.

Each case module (``urdf_cases``, ``run_cases``, ``env_cases``) registers its cases with
:func:`case`. ``tests/test_hostile.py`` runs every case in CI; ``benchmarks/bench_hostile.py``
runs each in its own process under a time and memory limit and tallies the outcomes in the
issue's form (clean error, handled, traceback, data loss, leak, hang, accepted).

A case is a function ``attack(tmp: Path) -> Result`` that builds its input under ``tmp`` (also
the working directory) and runs one command or API call through :func:`cli` or :func:`api`.
``expect="refused"``: the attack must end in exit code 2 with one line on stderr.
``expect="handled"``: a documented success (exit 0, e.g. an unsafe mesh skipped with a warning).
``check(tmp, result)``, if given, returns a problem string when data was lost or leaked.
"""

from __future__ import annotations

import contextlib
import importlib
import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

CLASSES = {
    1: "leak",
    2: "hang",
    3: "outputs",
    4: "runs",
    5: "config",
    6: "priors",
    7: "messages",
    8: "environments",
    9: "study",  # issue 30: grids, study files, Ray settings, the study lock
    10: "generator",  # issue 30: robots.procedural's output folder
    11: "learners",  # issue 30: SHAC windows and divergence, --init-from, arm lists
    12: "policy files",  # issue 28: exported policies (structprior.policy, evaluate POLICY.onnx, export --out)
    13: "trajectories",  # issue 27: user trajectory files and family names
}
MODULES = ("urdf_cases", "run_cases", "env_cases", "study_cases", "generator_cases", "learner_cases", "policy_cases")
SECRET = "STRUCTPRIOR-TEST-SECRET-7f3a9c"  # written into files an attack tries to leak


@dataclass
class Result:
    code: int  # CLI exit code; for API calls 0 = returned, 2 = raised a ValueError (one-line message)
    out: str = ""
    err: str = ""


@dataclass(frozen=True)
class Case:
    name: str
    klass: int
    attack: Callable[[Path], Result]
    expect: str = "refused"  # "refused" | "handled"
    check: Callable[[Path, Result], str | None] | None = None
    limit_s: float = 60.0  # wall-clock bound (enforced when run in its own process)
    limit_mb: int = 4096  # address-space bound (enforced when run in its own process)
    isolate: bool = False  # True: CI runs it in its own process (hangs, unbounded memory)


_REGISTRY: dict[str, Case] = {}


def case(klass: int, expect: str = "refused", check=None, **limits):
    """Decorator: register ``attack`` as a case named after the function."""

    def register(attack: Callable[[Path], Result]) -> Callable[[Path], Result]:
        name = attack.__name__
        if name in _REGISTRY:
            raise ValueError(f"duplicate hostile case {name}")
        _REGISTRY[name] = Case(name, klass, attack, expect, check, **limits)
        return attack

    return register


def all_cases() -> list[Case]:
    for mod in MODULES:
        with contextlib.suppress(ModuleNotFoundError):
            importlib.import_module(f"hostile.{mod}")
    return list(_REGISTRY.values())


def cli(entry: str, argv: list[str]) -> Result:
    """Run a CLI entry (``"structprior"``, ``"train"``, ``"evaluate"``, ``"study"``) in-process; exceptions propagate."""
    module = {"structprior": "tools.structprior_cli", "train": "tools.train", "evaluate": "tools.evaluate",
              "study": "tools.study", "procedural": "robots.procedural"}[entry]  # fmt: skip
    main = importlib.import_module(module).main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return Result(code, out.getvalue(), err.getvalue())


def api(call: Callable[[], object]) -> Result:
    """Run a Python API call: returned → code 0, raised ValueError (incl. StructPriorError) → code 2."""
    try:
        call()
    except ValueError as exc:
        return Result(2, err=str(exc))
    return Result(0)


def verdict(c: Case, r: Result) -> str | None:
    """None when ``r`` is what ``c`` expects, else the problem (used by the test and the benchmark)."""
    if c.expect == "refused":
        if r.code != 2:
            return f"accepted: exit code {r.code}, expected 2"
        lines = r.err.strip().splitlines()
        if len(lines) != 1:
            return f"stderr has {len(lines)} lines, expected one: {r.err[:300]!r}"
        if "Traceback" in r.err:
            return "traceback on stderr"
    elif r.code != 0:
        return f"expected a handled success, got exit code {r.code}: {r.err[:300]!r}"
    if "Traceback" in r.err:
        return "traceback on stderr"
    if c.check is not None:
        return c.check(Path.cwd(), r)
    return None


def run_one(name: str, tmp: Path) -> str | None:
    """Run case ``name`` with ``tmp`` as its folder and working directory; return its problem or None."""
    import os

    c = next(c for c in all_cases() if c.name == name)
    old = os.getcwd()
    os.chdir(tmp)
    try:
        return verdict(c, c.attack(tmp))
    finally:
        os.chdir(old)


def no_secret_under(folder: Path) -> str | None:
    """A check: no file under ``folder`` holds :data:`SECRET` (``.rrd`` files are decoded too)."""
    for p in folder.rglob("*"):
        if not p.is_file() or p.name.startswith("secret"):
            continue
        data = p.read_bytes()
        if SECRET.encode() in data:
            return f"secret leaked into {p.name}"
        if p.suffix == ".rrd":  # compressed: decode with the SDK, search each batch's raw Arrow buffers
            import pyarrow as pa

            from tools.viz_read import read_recording

            for entity, batches in read_recording(p).items():
                for rb in batches:
                    sink = pa.BufferOutputStream()
                    with pa.ipc.new_stream(sink, rb.schema) as w:
                        w.write_batch(rb)
                    if SECRET.encode() in sink.getvalue().to_pybytes():
                        return f"secret leaked into {p.name} at {entity}"
    return None
