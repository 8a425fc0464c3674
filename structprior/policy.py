"""A trained policy outside the trainer: ``structprior.policy.load("policy.onnx").act(obs)``.

A policy file is the ONNX graph of one actor with its prior baked in (``structprior export RUN``),
plus one metadata entry, ``structprior``: a JSON object with the observation layout (fields, sizes,
units), the action bounds and unit, the robot's joint names and spec, the task settings and the
source checkpoint's sha256. This module needs numpy and onnxruntime only (the ``inference``
extra): no torch, PyBullet, Ray or URDF parser is imported, so it runs on a robot computer.

    from structprior.policy import load
    policy = load("policy.onnx")
    obs = policy.observation(q=q, qd=qd, p_ee=p, goal=g, phase=[t / T], ref_err=e_cm, a_prev=a)
    qd_cmd = policy.act(obs)                       # (N,) joint velocities, within the bounds
    qd_cmds = policy.act(np.stack([obs, obs]))     # or a batch (B, N)

A policy file is untrusted input: size, format, metadata and a sha256 digest of the whole model
except its metadata are checked before onnxruntime sees the bytes, and every failure is one
:class:`StructPriorError` line (``evaluate`` turns it into exit code 2).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

from structprior.errors import StructPriorError, printable
from structprior.files import read_regular_bytes
from structprior.layout import ObsLayout

FORMAT = "structprior.policy"
VERSION = 1
META_KEY = "structprior"  # the one ONNX metadata entry this module reads
METADATA_FIELD = 14  # ModelProto.metadata_props: left out of the digest, it carries the digest
MAX_BYTES = 256 * 2**20  # a paper-size GT is ~2 MB; a file this large is not one of ours
MAX_META_BYTES = 1 * 2**20
INPUT, OUTPUT = "obs", "action"


# --- the digest: every top-level protobuf field of the model but its metadata ----------------------
def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if i >= len(buf) or shift > 63:
            raise StructPriorError("truncated")
        b = buf[i]
        value |= (b & 0x7F) << shift
        i, shift = i + 1, shift + 7
        if not b & 0x80:
            return value, i


def _top_fields(buf: bytes):
    """(field number, raw bytes of the whole field) of a serialized protobuf message, in file order."""
    i = 0
    while i < len(buf):
        start = i
        key, i = _varint(buf, i)
        wire = key & 7
        if wire == 0:
            _, i = _varint(buf, i)
        elif wire == 2:
            size, i = _varint(buf, i)
            i += size
        elif wire in (1, 5):
            i += 8 if wire == 1 else 4
        else:
            raise StructPriorError(f"unknown protobuf wire type {wire}")
        if i > len(buf):
            raise StructPriorError("truncated")
        yield key >> 3, buf[start:i]


def model_digest(model_bytes: bytes) -> str:
    """sha256 of a serialized ONNX model with its metadata entries left out: weights, graph, opsets."""
    h = hashlib.sha256()
    for number, raw in _top_fields(model_bytes):
        if number != METADATA_FIELD:
            h.update(raw)
    return h.hexdigest()


# --- the policy -----------------------------------------------------------------------------------
class Policy:
    """An exported actor: ``act(obs)`` → joint velocities; ``layout``, ``joint_names``, bounds, metadata."""

    def __init__(self, session, meta: dict, path: str):
        self._session, self.meta, self.path = session, meta, path
        self.layout: ObsLayout = ObsLayout.from_dict(meta["layout"])
        self.joint_names: list[str] = list(meta["joint_names"])
        self.action_low = np.asarray(meta["action_low"], dtype=np.float32)
        self.action_high = np.asarray(meta["action_high"], dtype=np.float32)
        self.actor, self.robot = meta["actor"], meta["robot"]
        self.name = printable(self.actor, 40)  # the envs.evaluation.Policy protocol's table label (escaped)
        self.source_sha256 = meta["source"]["sha256"]

    @property
    def obs_dim(self) -> int:
        return self.layout.dim

    @property
    def act_dim(self) -> int:
        return len(self.joint_names)

    def act(self, obs) -> np.ndarray:
        """(D,) → (N,) or (B, D) → (B, N): the deterministic action, float32, in [action_low, action_high]."""
        try:
            x = np.asarray(obs, dtype=np.float32)
        except (TypeError, ValueError):
            raise StructPriorError(f"the observation must be numbers, got {printable(repr(obs), 80)}") from None
        if x.ndim not in (1, 2) or x.shape[-1] != self.obs_dim or x.size == 0:
            raise StructPriorError(
                f"the observation has shape {x.shape}; this policy reads ({self.obs_dim},) or (batch, {self.obs_dim}) "
                f"— fields {', '.join(f'{f.name}[{f.size}]' for f in self.layout.fields)}"
            )
        if not np.isfinite(x).all():
            bad = np.argwhere(~np.isfinite(x.reshape(-1, self.obs_dim)))[0][1]
            name = next(f.name for f in self.layout.fields if self.layout.slice(f.name).stop > bad)
            raise StructPriorError(f"the observation holds NaN or inf (entry {bad}, field {name}); refusing to act on it")
        out = self._session.run([OUTPUT], {INPUT: x.reshape(-1, self.obs_dim)})[0]
        return np.clip(out, self.action_low, self.action_high).reshape(*x.shape[:-1], self.act_dim)

    __call__ = act

    def observation(self, **fields) -> np.ndarray:
        """The flat observation (D,) from its fields by name (see ``layout.table()`` for units)."""
        missing = [n for n in self.layout.names if n not in fields]
        extra = [n for n in fields if n not in self.layout]
        if missing or extra:
            what = f"missing {', '.join(missing)}" if missing else f"unknown {', '.join(map(printable, extra))}"
            raise StructPriorError(f"observation fields: {what}; this policy reads {', '.join(self.layout.names)}")
        out = np.empty(self.obs_dim, dtype=np.float32)
        for f in self.layout.fields:
            v = np.asarray(fields[f.name], dtype=np.float32).reshape(-1)
            if v.size != f.size:
                raise StructPriorError(f"observation field {f.name} needs {f.size} values ({f.unit}), got {v.size}")
            out[self.layout.slice(f.name)] = v
        return out

    def __repr__(self) -> str:
        return (f"Policy({self.actor} on {self.robot}: obs {self.obs_dim}, action {self.act_dim} "
                f"{self.meta.get('action_unit', '')}, from {self.source_sha256[:12]}…)")


def _read_bytes(p: Path) -> bytes:
    data = read_regular_bytes(p, "policy file", f"make one with `structprior export RUN --out {p.name}`", MAX_BYTES)
    if len(data) > MAX_BYTES:  # it grew while we read it
        raise StructPriorError(f"{p} is larger than {MAX_BYTES // 2**20} MiB; refusing to read it as a policy file")
    if not data:
        raise StructPriorError(f"{p} is empty (0 bytes), not a policy file; export it again")
    return data


def _metadata(data: bytes, p: Path) -> dict:
    """The ``structprior`` metadata entry, read from the protobuf itself (before onnxruntime parses)."""
    try:
        fields = list(_top_fields(data))
    except StructPriorError:
        raise StructPriorError(f"{p} is not an ONNX model (damaged or another format); export it again") from None
    found = []
    for number, raw in fields:
        if number == METADATA_FIELD:
            entry = dict(_string_pairs(raw))
            if entry.get(1) == META_KEY:
                found.append(entry.get(2, ""))
    if not any(n == 7 for n, _ in fields):
        raise StructPriorError(f"{p} is not an ONNX model (it has no graph); export it again")
    if len(found) != 1:
        raise StructPriorError(f"{p} is an ONNX model without structprior metadata; make it with `structprior export`")
    if len(found[0]) > MAX_META_BYTES:
        raise StructPriorError(f"{p}: its structprior metadata is over {MAX_META_BYTES // 2**20} MiB; refused")
    try:
        meta = json.loads(found[0])
    except (ValueError, RecursionError):
        raise StructPriorError(f"{p}: its structprior metadata is not valid JSON; export it again") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise StructPriorError(f"{p}: its metadata is not a structprior policy's")
    if meta.get("version") != VERSION:
        raise StructPriorError(f"{p} is policy format version {printable(repr(meta.get('version')), 20)}; "
                               f"this structprior reads version {VERSION}")
    return meta


def _string_pairs(raw: bytes):
    """Fields 1 (key) and 2 (value) of one StringStringEntryProto, decoded."""
    _, i = _varint(raw, 0)
    size, i = _varint(raw, i)
    for number, field in _top_fields(raw[i : i + size]):
        _, j = _varint(field, 0)
        _, j = _varint(field, j)
        yield number, field[j:].decode("utf-8", "replace")


def _check_meta(meta: dict, data: bytes, p: Path) -> int:
    """Check the metadata's fields and the model digest; the observation size it states."""
    try:
        layout = ObsLayout.from_dict(meta["layout"])
        names, low, high = meta["joint_names"], meta["action_low"], meta["action_high"]
        ok = (isinstance(names, list) and all(isinstance(n, str) for n in names) and len(names) >= 1
              and isinstance(low, list) and isinstance(high, list) and len(low) == len(high) == len(names)
              and all(isinstance(v, int | float) and math.isfinite(v) for v in low + high)
              and all(a < b for a, b in zip(low, high)) and isinstance(meta["actor"], str)
              and isinstance(meta["robot"], str) and isinstance(meta["source"]["sha256"], str)
              and isinstance(meta["model_sha256"], str))  # fmt: skip
    except (KeyError, TypeError, StructPriorError):
        ok = False
    if not ok:
        raise StructPriorError(f"{p}: its structprior metadata lacks or garbles a field (layout, joint_names, "
                               "action bounds, actor, robot, source, model_sha256); export it again")
    if meta["model_sha256"] != model_digest(data):
        raise StructPriorError(f"{p} was changed after export: its model does not match its sha256 digest; "
                               "export it again from the checkpoint")
    return layout.dim


def _session(data: bytes, p: Path, threads: int):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = threads
    opts.log_severity_level = 3  # onnxruntime's warnings would print lines of their own
    try:
        return ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # any parser failure on untrusted bytes means a damaged file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise StructPriorError(f"{p} is not a runnable ONNX model ({printable(first, 160)})") from None


def load(path: str | os.PathLike, threads: int = 1) -> Policy:
    """Read and check a policy file (see the module doc); ``threads``: onnxruntime's CPU threads."""
    p = Path(path)
    data = _read_bytes(p)
    meta = _metadata(data, p)
    d = _check_meta(meta, data, p)
    session = _session(data, p, threads)
    n = len(meta["joint_names"])
    ins, outs = session.get_inputs(), session.get_outputs()
    shapes_ok = (len(ins) == 1 and ins[0].name == INPUT and ins[0].shape[-1] == d
                 and any(o.name == OUTPUT and o.shape[-1] == n for o in outs))  # fmt: skip
    if not shapes_ok:
        raise StructPriorError(f"{p}: its graph does not read obs (batch, {d}) and write action (batch, {n}) "
                               "as its metadata says; export it again")
    return Policy(session, meta, str(p))
