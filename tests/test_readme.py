"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# the README's examples and the deployment guide's (docs/deploy.md), each run as written
BLOCKS = [b for doc in ("README.md", "docs/deploy.md")
          for b in re.findall(r"```python\n(.*?)```", (ROOT / doc).read_text(), flags=re.S)]


@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_readme_python_block(i, tmp_path, monkeypatch):
    (tmp_path / "robots").symlink_to(ROOT / "robots")
    monkeypatch.chdir(tmp_path)
    if "policy.onnx" in BLOCKS[i]:  # what the README's `structprior export` line before it makes
        write_policy_file(tmp_path / "policy.onnx")
    exec(compile(BLOCKS[i], f"README block {i}", "exec"), {})


def write_policy_file(path: Path) -> None:
    """A GT policy file of the iiwa (weights freshly initialised: the example is about the API)."""
    import torch

    import robots
    from agents import make_actor
    from agents.config import NetConfig
    from agents.export import DeployedActor, export_onnx, policy_metadata
    from envs import make_task, observation_layout
    from tools.common import spec_chain_and_prior

    torch.manual_seed(0)
    spec, task = robots.resolve("iiwa"), make_task("tracking")
    prior = spec_chain_and_prior(spec)[1]
    layout = observation_layout(task, prior.n)
    module = DeployedActor(make_actor("gt", prior, NetConfig(), spec.velocity_bound, layout))
    meta = policy_metadata(actor="gt", robot_spec=spec.to_dict(), task=task.to_dict(), layout=layout,
                           joint_names=list(prior.joint_names), a_max=spec.velocity_bound, unit="rad/s",
                           source_sha256="0" * 64, step=0, trained_on=["iiwa"])  # fmt: skip
    export_onnx(module, layout.dim, meta, path)


def test_readme_has_examples():
    assert len(BLOCKS) >= 3


def test_observation_tables_are_generated_from_the_fields():
    """README's table and method §6's two are the task's own (envs.task.FIELDS), not restated."""
    from envs.task import make_task, observation_layout, observation_table

    assert observation_table() in (ROOT / "README.md").read_text()
    method = (ROOT / "docs" / "method.md").read_text()
    for task in ("paper", "tracking"):
        assert observation_layout(make_task(task), 7).table() in method, task
