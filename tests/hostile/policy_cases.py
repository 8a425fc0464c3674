"""Hostile policy files (issue 28) and trajectory files and names (issue 27): each ends in one line and
exit code 2 before onnxruntime or the env sees the bytes, and nothing is overwritten."""

from __future__ import annotations

import atexit
import functools
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from hostile import Result, case, cli
from hostile.run_cases import run_copy

CLASS_POLICY, CLASS_TRAJECTORY = 12, 13


def fifo(path: Path) -> Path:
    """A named pipe: opening it must not block waiting for a writer."""
    os.mkfifo(path)
    return path


def dev_zero(path: Path) -> Path:
    path.symlink_to("/dev/zero")
    return path


def sparse_1_gib(path: Path) -> Path:
    with path.open("wb") as fh:
        fh.truncate(2**30)
    return path


@functools.cache
def exported() -> Path:
    """One policy file of the run template (mlp, iiwa), exported once."""
    root = Path(tempfile.mkdtemp(prefix="structprior-hostile-policy-"))
    atexit.register(shutil.rmtree, root, True)
    r = cli("structprior", ["export", run_copy(root), "--out", root / "policy.onnx"])
    if r.code != 0:
        raise RuntimeError(f"export failed: {r.err[-2000:]}")
    return root / "policy.onnx"


def evaluate(path) -> Result:
    return cli("evaluate", [path, "--episodes", "1"])


def _meta_edit(tmp: Path, edit) -> Path:
    import onnx

    model = onnx.load(str(exported()))
    entry = next(p for p in model.metadata_props if p.key == "structprior")
    entry.value = edit(entry.value)
    out = tmp / "edited.onnx"
    out.write_bytes(model.SerializeToString())
    return out


@case(CLASS_POLICY)
def policy_weight_flipped(tmp: Path) -> Result:
    import onnx

    model = onnx.load(str(exported()))
    w = max(model.graph.initializer, key=lambda t: len(t.raw_data))
    w.raw_data = bytes([w.raw_data[0] ^ 1]) + w.raw_data[1:]
    (tmp / "p.onnx").write_bytes(model.SerializeToString())
    return evaluate(tmp / "p.onnx")


@case(CLASS_POLICY)
def policy_node_renamed(tmp: Path) -> Result:
    """A graph edit that keeps the file valid ONNX (an op swapped): the digest catches it."""
    import onnx

    model = onnx.load(str(exported()))
    node = next(n for n in model.graph.node if n.op_type == "Tanh")
    node.op_type = "Sigmoid"
    (tmp / "p.onnx").write_bytes(model.SerializeToString())
    return evaluate(tmp / "p.onnx")


@case(CLASS_POLICY)
def policy_truncated(tmp: Path) -> Result:
    data = exported().read_bytes()
    (tmp / "p.onnx").write_bytes(data[: len(data) - 1000])
    return evaluate(tmp / "p.onnx")


@case(CLASS_POLICY, isolate=True)
def policy_fifo(tmp: Path) -> Result:
    return evaluate(fifo(tmp / "p.onnx"))


@case(CLASS_POLICY, isolate=True)
def policy_link_to_dev_zero(tmp: Path) -> Result:
    return evaluate(dev_zero(tmp / "p.onnx"))


@case(CLASS_POLICY)
def policy_sparse_1_gib(tmp: Path) -> Result:
    return evaluate(sparse_1_gib(tmp / "p.onnx"))


@case(CLASS_POLICY)
def policy_metadata_nested_100k(tmp: Path) -> Result:
    return evaluate(_meta_edit(tmp, lambda v: "[" * 100_000 + "]" * 100_000))


@case(CLASS_POLICY)
def policy_metadata_2_mib(tmp: Path) -> Result:
    return evaluate(_meta_edit(tmp, lambda v: json.dumps(json.loads(v) | {"pad": "x" * 2**21})))


@case(CLASS_POLICY)
def policy_bounds_nan(tmp: Path) -> Result:
    return evaluate(_meta_edit(tmp, lambda v: v.replace('"action_high": [', '"action_high": [NaN, ', 1)))


def _no_raw_escape(tmp: Path, result: Result) -> str | None:
    return "a control character from the file reached the terminal" if "\x1b" in result.out + result.err else None


@case(CLASS_POLICY, expect="handled", check=_no_raw_escape)
def policy_escape_in_robot_and_actor_names(tmp: Path) -> Result:
    """Names with an ESC and a newline (the digest leaves metadata out): evaluated, printed escaped."""
    def edit(v):
        d = json.loads(v)
        d["robot_spec"]["name"], d["actor"] = "iiwa\x1b[2J\nforged line", "mlp\x1b[31m"
        return json.dumps(d)

    return evaluate(_meta_edit(tmp, edit))


def _checkpoint_intact(tmp: Path, result: Result) -> str | None:
    ck = tmp / "run" / "checkpoint.pt"
    before = (tmp / "ck.sha").read_text()
    return None if hashlib.sha256(ck.read_bytes()).hexdigest() == before else "export overwrote the checkpoint"


@case(CLASS_POLICY, check=_checkpoint_intact)
def export_onto_its_checkpoint(tmp: Path) -> Result:
    run = run_copy(tmp)
    (tmp / "ck.sha").write_text(hashlib.sha256((run / "checkpoint.pt").read_bytes()).hexdigest())
    os.rename(run / "checkpoint.pt", run / "checkpoint.onnx")  # an .onnx name, so the suffix check passes
    (run / "checkpoint.pt").symlink_to(run / "checkpoint.onnx")
    r = cli("structprior", ["export", run, "--out", run / "checkpoint.onnx"])
    (run / "checkpoint.pt").unlink()
    os.rename(run / "checkpoint.onnx", run / "checkpoint.pt")
    return r


def dls(trajectory) -> Result:
    return cli("evaluate", ["dls", "--trajectory", trajectory, "--episodes", "1"])


@case(CLASS_TRAJECTORY, isolate=True)
def trajectory_fifo(tmp: Path) -> Result:
    return dls(fifo(tmp / "p.csv"))


@case(CLASS_TRAJECTORY, isolate=True)
def trajectory_link_to_dev_zero(tmp: Path) -> Result:
    return dls(dev_zero(tmp / "p.csv"))


@case(CLASS_TRAJECTORY)
def trajectory_sparse_1_gib(tmp: Path) -> Result:
    return dls(sparse_1_gib(tmp / "p.csv"))


@case(CLASS_TRAJECTORY)
def trajectory_npy_with_pickle(tmp: Path) -> Result:
    """An object array: loading it would unpickle (run code); refused."""
    np.save(tmp / "p.npy", np.array([{"t": 0}, {"t": 1}], dtype=object), allow_pickle=True)
    return dls(tmp / "p.npy")


@case(CLASS_TRAJECTORY)
def trajectory_a_year_long(tmp: Path) -> Result:
    (tmp / "p.csv").write_text("0,0.5,0,0.5\n31536000,0.5,0.1,0.5\n")
    return dls(tmp / "p.csv")


@case(CLASS_TRAJECTORY)
def trajectory_family_with_escapes(tmp: Path) -> Result:
    r = dls("arc,\x1b[31mred\n")
    return r if "\x1b" not in r.err else Result(0, r.out, r.err)


@case(CLASS_TRAJECTORY)
def trajectory_through_the_base(tmp: Path) -> Result:
    t = np.linspace(0, 20, 200)[:, None]
    (tmp / "p.csv").write_text("\n".join(",".join(map(str, r)) for r in np.hstack([t, [[0.0, 0.0, 0.2]] * 200])))
    return dls(tmp / "p.csv")
