"""One layer per folder: ``structprior`` imports none of ``envs``, ``agents``, ``tools``; ``envs``
and ``agents`` import neither each other nor ``tools``; ``robots`` holds data and the registry."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "structprior": {"envs", "agents", "tools", "robots"},
    "robots": {"envs", "agents", "tools"},
    "envs": {"agents", "tools"},
    "agents": {"envs", "tools", "robots"},
}


def imported(path: Path) -> set[str]:
    """Top-level packages a module imports (anywhere in it: lazy imports count)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_a_layer_imports_no_layer_above_or_beside_it(package):
    crossing = {f"{p.relative_to(ROOT)} imports {m}" for p in (ROOT / package).rglob("*.py")
                for m in imported(p) & FORBIDDEN[package]}  # fmt: skip
    assert not crossing, sorted(crossing)


def test_the_checker_sees_a_lazy_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from tools.config import preset\n    import envs.task\n")
    assert imported(f) == {"tools", "envs"}


def test_no_command_shadows_a_dependency_s_command():
    """Ray installs a `tune` command: a project command of the same name is overwritten by whichever package
    installs last, so the README's command would run the wrong program."""
    import tomllib
    from importlib.metadata import distributions

    ours = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"])
    theirs = {ep.name: d.metadata["Name"] for d in distributions() if d.metadata["Name"] != "structprior"
              for ep in d.entry_points if ep.group == "console_scripts"}
    clashes = {name: theirs[name] for name in ours & set(theirs)}
    assert not clashes, f"commands also installed by a dependency: {clashes}"
