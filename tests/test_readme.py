"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)


@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_readme_python_block(i, tmp_path, monkeypatch):
    (tmp_path / "robots").symlink_to(ROOT / "robots")
    monkeypatch.chdir(tmp_path)
    exec(compile(BLOCKS[i], f"README block {i}", "exec"), {})


def test_readme_has_examples():
    assert len(BLOCKS) >= 3


def test_observation_tables_are_generated_from_the_fields():
    """README's table and method §6's two are the task's own (envs.task.FIELDS), not restated."""
    from envs.task import make_task, observation_layout, observation_table

    assert observation_table() in (ROOT / "README.md").read_text()
    method = (ROOT / "docs" / "method.md").read_text()
    for task in ("paper", "tracking"):
        assert observation_layout(make_task(task), 7).table() in method, task
