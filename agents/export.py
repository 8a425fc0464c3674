"""An actor as a file that runs without the trainer (``structprior export``): ONNX for onnxruntime
(read back by :mod:`structprior.policy`), or a ``torch.export`` program (``.pt2``) for torch users.

What is exported is :class:`DeployedActor`: observation (B, D) → joint velocities (B, N), the
prior, node weights and a_max baked in as constants. A robot-agnostic actor (``ugt``) is exported
for one robot: its universal encoding (the Jacobian at the current pose, by pytorch-kinematics,
in the graph) and decoding go into the file with it, so the file reads that robot's own
observation. The metadata (``structprior.policy`` format) travels inside the file.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import json
import logging
import warnings
from pathlib import Path

import torch
from torch import nn

from structprior.errors import StructPriorError
from structprior.files import atomic_write
from structprior.layout import ObsLayout
from structprior.policy import FORMAT, INPUT, META_KEY, OUTPUT, VERSION, model_digest

OPSET = 18


class DeployedActor(nn.Module):
    """``forward(obs (B, D)) → action (B, N)``, deterministic; a ugt actor with its robot's table."""

    def __init__(self, actor: nn.Module, table=None):
        super().__init__()
        self.actor, self.table = actor.eval(), table  # an attribute, not `graph`: FX owns that name

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.table is None:
            return self.actor(obs)
        return self.table.decode(self.actor(self.table.encode(obs)))


def policy_metadata(*, actor: str, robot_spec: dict, task: dict, layout: ObsLayout, joint_names: list[str],
                    a_max: float, unit: str, source_sha256: str, step: int, trained_on: list[str]) -> dict:  # fmt: skip
    """The ``structprior`` metadata entry of a policy file (its fields: :mod:`structprior.policy`)."""
    n = len(joint_names)
    return {
        "format": FORMAT, "version": VERSION, "actor": actor, "robot": robot_spec["name"],
        "robot_spec": robot_spec, "trained_on": trained_on, "task": task, "layout": layout.to_dict(),
        "joint_names": list(joint_names), "action_low": [-a_max] * n, "action_high": [a_max] * n,
        "action_unit": unit, "source": {"sha256": source_sha256, "step": step},
        "exported": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"), "torch": torch.__version__,
    }  # fmt: skip


@contextlib.contextmanager
def _quiet():
    """torch.onnx prints progress lines and warnings of its own; the command prints one summary."""
    logs = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript")]
    levels = [lg.level for lg in logs]
    for lg in logs:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, lv in zip(logs, levels):
            lg.setLevel(lv)


def _example(dim: int) -> tuple[torch.Tensor]:
    return (torch.zeros(2, dim),)


def export_onnx(module: DeployedActor, dim: int, meta: dict, path: Path) -> int:
    """Write ``module`` as one self-contained ONNX file (weights inside) with ``meta``; its size."""
    import onnx  # the exporter's dependency, not the runtime's

    batch = torch.export.Dim("batch", min=1, max=1_000_000)
    try:
        with _quiet(), torch.no_grad():
            program = torch.onnx.export(module, _example(dim), dynamo=True, opset_version=OPSET,
                                        input_names=[INPUT], output_names=[OUTPUT],
                                        dynamic_shapes=({0: batch},), verbose=False)  # fmt: skip
    except Exception as exc:  # the exporter's failures are long traces; name the actor instead
        raise StructPriorError(f"torch.onnx could not export this actor ({type(exc).__name__}); "
                               "export a .pt2 file instead") from None  # fmt: skip
    proto = program.model_proto
    del proto.metadata_props[:]
    plain = proto.SerializeToString()
    entry = proto.metadata_props.add()
    entry.key, entry.value = META_KEY, json.dumps(meta | {"model_sha256": model_digest(plain)})
    data = proto.SerializeToString()
    if model_digest(data) != model_digest(plain):  # the digest must not depend on the metadata
        raise RuntimeError("ONNX serialisation reordered the model; the digest would not verify")
    onnx.checker.check_model(onnx.load_from_string(data))
    atomic_write(path, lambda fh: fh.write(data))
    return len(data)


def export_torch(module: DeployedActor, dim: int, meta: dict, path: Path) -> int:
    """Write ``module`` as a ``torch.export`` program (``torch.export.load(path).module()(obs)``),
    the metadata as its extra file ``structprior.json``; its size."""
    batch = torch.export.Dim("batch", min=1, max=1_000_000)
    with _quiet(), torch.no_grad():
        program = torch.export.export(module, _example(dim), dynamic_shapes=({0: batch},), strict=False)
    extra = {"structprior.json": json.dumps(meta)}
    atomic_write(path, lambda fh: torch.export.save(program, fh, extra_files=extra))
    return path.stat().st_size


EXPORTERS = {".onnx": export_onnx, ".pt2": export_torch}
