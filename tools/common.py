"""Glue shared by the command-line tools: robot/URDF resolution and one-line error reporting."""

from __future__ import annotations

import sys
from collections.abc import Callable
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
