"""Shared test helpers: small synthetic URDFs written to tmp paths; the ``slow`` mark of the long suite."""

from __future__ import annotations

from pathlib import Path

import pytest

SLOW_LIST = Path(__file__).parent / "slow_tests.txt"


def slow_ids() -> list[str]:
    """The node ids of tests/slow_tests.txt (text after '#' is a comment)."""
    rows = (ln.split("#")[0].strip() for ln in SLOW_LIST.read_text().splitlines())
    return [r for r in rows if r]


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by mark
def pytest_collection_modifyitems(config, items):
    slow = set(slow_ids())
    for item in items:
        if item.nodeid in slow:
            item.add_marker(pytest.mark.slow)
    if config.option.keyword or any("::" in a for a in config.args):
        return  # a selection of tests: the list's other entries are simply not collected
    files = {item.nodeid.split("::")[0] for item in items}
    stale = sorted(n for n in slow - {item.nodeid for item in items} if n.split("::")[0] in files)
    if stale:  # a renamed or removed test must leave the list too, or it would run in the fast suite unseen
        raise pytest.UsageError(f"tests/slow_tests.txt names {stale[0]}, which is no collected test; fix the list")


def urdf_text(joints: list[tuple[str, str, str, str, str]], links: list[str] | None = None, name: str = "t") -> str:
    """joints: (name, type, parent, child, origin xyz); every revolute/prismatic gets ±1 limits."""
    names = links or sorted({j[2] for j in joints} | {j[3] for j in joints})
    body = [f'<link name="{n}"/>' for n in names]
    for jn, jt, parent, child, xyz in joints:
        limit = '<limit lower="-1" upper="1" effort="10" velocity="1"/>' if jt in ("revolute", "prismatic") else ""
        body.append(
            f'<joint name="{jn}" type="{jt}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="0 0 0"/><axis xyz="0 0 1"/>{limit}</joint>'
        )
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n' + "\n".join(body) + "\n</robot>\n"


@pytest.fixture
def write_urdf(tmp_path: Path):
    def _write(text: str, name: str = "robot.urdf") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return _write


def one_line_error(capsys, main, argv) -> str:
    """Run a CLI ``main(argv)`` that must fail with exit code 2 and one stderr line, no traceback."""
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


def on_quick(argv: list) -> list:
    """``train`` argv on the ``quick`` preset (TD3, paper task; a SHAC run with ``--algo shac``)
    unless it names a preset or resumes: the end-to-end tests of runs were written against it and
    pin its behaviour; the default preset (``track``) has its own tests (tests/test_default_preset.py)."""
    argv = [str(a) for a in argv]
    return argv if "--resume" in argv or "--preset" in argv else ["--preset", "quick", *argv]


def quick_train(argv: list) -> int:
    from tools.train import main

    return main(on_quick(argv))
