"""The structural prior of method §2 and the node-feature constants of method §3.

:class:`StructuralPrior` is plain data: matrices, the per-joint quantities they came from and
their provenance. It is saved as versioned JSON and can be reused without this project's actors
(e.g. ``prior.P`` as an attention bias in any policy).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from structprior.chain import ACTUATED_TYPES, Chain
from structprior.errors import StructPriorError
from structprior.files import atomic_write_text
from structprior.files import read_regular_bytes

SCHEMA_VERSION = 1
SYMMETRY_VALUE = 0.1
#: two range categories need a gap of at least this many degrees between them (method §2, S)
CATEGORY_GAP_DEG = 10.0
#: the paper's iiwa constants (Section 3 of the paper, method §1/§3)
PAPER_LINK_LENGTHS_M = (0.1329, 0.0878, 0.1514, 0.0906, 0.1223, 0.1411, 0.0804)
PAPER_RANGES_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)
PAPER_VELOCITY_BOUND = 1.5
PAPER_WORKSPACE_SCALE = 1.2
CUMULATIVE_ANGLE_SCALE = 3.0
PRESETS = ("urdf", "paper")
MAX_PRIOR_BYTES = 1024 * 2**20  # a 2000-joint prior is ~0.5 GB of JSON


def adjacency(n: int) -> np.ndarray:
    """A: chain graph with self-loops, row-normalised (method §2)."""
    a = np.eye(n) + np.eye(n, k=1) + np.eye(n, k=-1)
    return a / a.sum(axis=1, keepdims=True)


def path_distance(l: np.ndarray) -> np.ndarray:
    """D_ij = Σ_{k=min(i,j)}^{max(i,j)−1} l_k / max_{u,v}(same) (method §2); l has N entries."""
    n = len(l)
    if n < 2:
        raise StructPriorError(
            "the chain has one actuated joint; the path distance D between joints needs at least two: "
            "pick an --ee link farther from the base"
        )
    cum = np.concatenate([[0.0], np.cumsum(l[: n - 1])])  # cum[i] = Σ_{k<i} l_k (0-based)
    raw = np.abs(cum[:, None] - cum[None, :])
    top = raw.max()
    if not top > 0:
        raise StructPriorError(
            "chain of zero length: all joint origins coincide, so D is undefined; "
            "pick other --base/--ee links or check the URDF's joint origins"
        )
    return raw / top


def range_coupling(r: np.ndarray) -> np.ndarray:
    """C_ij = r_i r_j / r_max² for i ≠ j, C_ii = 0 (method §2)."""
    r_max = np.max(r)
    c = np.outer(r, r) / (r_max * r_max)  # a product, as the numerator's: C of two r_max joints is exactly 1
    np.fill_diagonal(c, 0.0)
    return c


def range_categories(r: np.ndarray) -> np.ndarray | None:
    """Split joints into 'large' (1) and 'small' (0) range categories, or None when there is none.

    Rule (ours; the paper names the iiwa's 170°/175° vs 120°): sort the distinct ranges and cut
    at the widest gap between neighbours; the cut counts only when that gap is at least
    ``CATEGORY_GAP_DEG``. All-equal ranges (UR arms) give no categories, hence S = 0.
    """
    rounded = np.round(r, 6)  # compared rounded too: 108.0025° is not above its own rounded value
    values = np.unique(rounded)
    if len(values) < 2:
        return None
    gaps = np.diff(values)
    k = int(np.argmax(gaps))
    if gaps[k] < CATEGORY_GAP_DEG:
        return None
    return (rounded > values[k]).astype(int)


def symmetry(r: np.ndarray) -> np.ndarray:
    """S_ij = 0.1 when i ≠ j share a range category, else 0 (method §2)."""
    cat = range_categories(r)
    n = len(r)
    if cat is None:
        return np.zeros((n, n))
    s = SYMMETRY_VALUE * (cat[:, None] == cat[None, :]).astype(float)
    np.fill_diagonal(s, 0.0)
    return s


def node_weights(r: np.ndarray) -> np.ndarray:
    """w_i = 0.6 + 0.6 (r_i − r_min)/(r_max − r_min), or 1 when all ranges are equal (method §2)."""
    span = r.max() - r.min()
    if span <= 1e-9:
        return np.ones_like(r)
    return 0.6 + 0.6 * (r - r.min()) / span


_ARRAYS = ("lower", "upper", "l", "r", "origins", "A", "D", "C", "S", "P", "w")


@dataclass(frozen=True, eq=False)
class StructuralPrior:
    """Everything method §2–§3 derives from a chain. Matrices are N×N float64, read-only."""

    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    l: np.ndarray  # link lengths, metres (N)
    r: np.ndarray  # half ranges, degrees (N)
    origins: np.ndarray  # (N+1, 3) metres
    A: np.ndarray
    D: np.ndarray
    C: np.ndarray
    S: np.ndarray
    P: np.ndarray
    w: np.ndarray
    velocity_bound: float  # rad/s, node feature q̇ scale and a_max
    workspace_scale: float  # metres, node feature ρ scale
    cumulative_angle_scale: float = CUMULATIVE_ANGLE_SCALE
    source: dict = field(default_factory=dict)  # urdf path, sha256, base, ee, preset, q_ref

    def __post_init__(self) -> None:
        check_prior(self)  # every prior, built or loaded, passes the same check (method §2)
        for name in _ARRAYS:
            getattr(self, name).setflags(write=False)

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, StructuralPrior):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            same = np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b
            if not same:
                return False
        return True

    def to_dict(self) -> dict:
        out = {"schema": "structprior.prior", "schema_version": SCHEMA_VERSION}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else (list(v) if isinstance(v, tuple) else v)
        return out

    @classmethod
    def from_dict(cls, d: dict, where: str = "prior") -> StructuralPrior:
        """A prior from its JSON dict; any field of the wrong type or value is one line naming it."""
        if not isinstance(d, dict) or d.get("schema") != "structprior.prior":
            raise StructPriorError(f"{where} is not a structprior prior file (no 'schema': 'structprior.prior')")
        if d.get("schema_version") != SCHEMA_VERSION:
            raise StructPriorError(
                f"{where} has schema version {d.get('schema_version')!r}, this structprior reads "
                f"version {SCHEMA_VERSION}; rebuild it with `structprior build`"
            )
        names = [f.name for f in fields(cls)]
        missing = [k for k in names if k not in d]
        if missing:
            raise StructPriorError(f"{where} lacks fields: {', '.join(missing)}; rebuild it with `structprior build`")
        try:
            kw = {k: _coerce(k, d[k]) for k in names}
            return cls(**kw)
        except StructPriorError as exc:
            raise StructPriorError(f"{where}: {exc}; rebuild it with `structprior build`") from None

    def to_json(self) -> str:
        """The prior file's text: one field per line, a matrix one row per line.

        Why not ``json.dumps(indent=1)``: that puts every number on its own line through Python's
        slow encoder, 13 s and 280 MB for a 2000-joint arm; compact rows use the C encoder.
        """
        parts = []
        for key, value in self.to_dict().items():
            if isinstance(value, list) and value and isinstance(value[0], list):
                text = "[\n" + ",\n".join(f"  {json.dumps(row)}" for row in value) + "\n ]"
            else:
                text = json.dumps(value)
            parts.append(f" {json.dumps(key)}: {text}")
        return "{\n" + ",\n".join(parts) + "\n}\n"

    def save(self, path: str | Path) -> None:
        """Write the JSON of :meth:`to_json` atomically (temp file in the same folder, then rename)."""
        atomic_write_text(path, self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> StructuralPrior:
        p = Path(path)
        data = read_regular_bytes(p, "prior file", "make one with `structprior build`", MAX_PRIOR_BYTES)
        try:
            d = json.loads(data.decode("utf-8"))
        except RecursionError:
            raise StructPriorError(
                f"{p} is nested too deeply for a prior file; make one with `structprior build`"
            ) from None
        except UnicodeDecodeError as exc:
            raise StructPriorError(f"{p} is not UTF-8 text ({exc.reason}); make one with `structprior build`") from None
        except json.JSONDecodeError as exc:
            raise StructPriorError(f"{p} is not valid JSON ({exc}); make one with `structprior build`") from None
        except ValueError:  # Python refuses integers of more than 4300 digits
            raise StructPriorError(
                f"{p} holds an integer with more than 4300 digits, which no prior field needs; "
                "make the file with `structprior build`"
            ) from None
        return cls.from_dict(d, where=str(p))


_TEXT_SOURCE = ("urdf", "urdf_sha256", "base", "ee", "preset")
_SCALARS = ("velocity_bound", "workspace_scale", "cumulative_angle_scale")


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _finite(v) -> bool:
    """A number that is a finite float (an int too large for a float is not)."""
    try:
        return _number(v) and math.isfinite(v)
    except OverflowError:
        return False


def _numbers_only(v) -> bool:
    """Nested lists of numbers: no strings ("0.2" would parse), booleans or nulls (they would become 1.0
    and NaN) in a JSON array field."""
    return all(_numbers_only(x) for x in v) if isinstance(v, list) else _number(v)


def _coerce(key: str, v):
    """One JSON field → the type StructuralPrior holds, or a one-line error naming the field."""
    if key in ("joint_names", "joint_types"):
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise StructPriorError(f"field '{key}' must be a list of strings, got {type(v).__name__}")
        return tuple(v)
    if key in _SCALARS:
        if not _number(v):
            raise StructPriorError(f"field '{key}' must be a number, got {type(v).__name__}")
        try:
            return float(v)
        except OverflowError:
            raise StructPriorError(f"field '{key}' is too large for a float") from None
    if key == "source":
        return v  # checked by check_prior, like a built prior's
    if not _numbers_only(v):
        raise StructPriorError(f"field '{key}' must be an array of numbers (no strings, booleans or nulls)")
    try:
        return np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise StructPriorError(f"field '{key}' is not a numeric array of the expected shape") from None


def check_prior(p: StructuralPrior) -> None:
    """The one validation of a prior, run on every construction: what `build` writes, `show`/`load` read.

    Names unique strings; types actuated; arrays of the right shapes, finite; lower ≤ upper, l ≥ 0,
    r > 0, w > 0 (method §1–§2); the node-feature scales finite and > 0 (method §3); source a dict of
    text fields and a numeric q_ref.
    """
    n = len(p.joint_names)
    if n == 0 or not all(isinstance(x, str) for x in p.joint_names):
        raise StructPriorError("field 'joint_names' must be a non-empty list of joint names")
    seen: set[str] = set()
    for name in p.joint_names:
        if name in seen:
            raise StructPriorError(f"field 'joint_names' lists joint '{name}' twice; joint names must be unique")
        seen.add(name)
    bad = [t for t in p.joint_types if t not in ACTUATED_TYPES]
    if len(p.joint_types) != n or bad:
        raise StructPriorError(
            f"field 'joint_types' must hold one of {', '.join(ACTUATED_TYPES)} per joint ({n}); "
            f"got {list(p.joint_types)[:8]}"
        )
    _check_shapes(p, n)
    for key, ok, rule in (
        ("lower", p.lower <= p.upper, "lower <= upper"),
        ("l", p.l >= 0, "l >= 0"),
        ("r", p.r > 0, "r > 0"),
        ("w", p.w > 0, "w > 0"),
    ):
        if not np.all(ok):
            raise StructPriorError(f"field '{key}' breaks {rule} at joint '{p.joint_names[int(np.argmin(ok))]}'")
    for key in _SCALARS:
        v = getattr(p, key)
        if not (_finite(v) and v > 0):
            raise StructPriorError(f"field '{key}' must be a finite number > 0, got {v!r}")
    _check_source(p.source)


def _check_shapes(p: StructuralPrior, n: int) -> None:
    want = {k: (n,) for k in ("lower", "upper", "l", "r", "w")}
    want.update({k: (n, n) for k in ("A", "D", "C", "S", "P")})
    want["origins"] = (n + 1, 3)
    for k, shape in want.items():
        v = getattr(p, k)
        if not isinstance(v, np.ndarray) or v.dtype.kind not in "fi":
            raise StructPriorError(f"field '{k}' must be a numeric array")
        if v.shape != shape:
            raise StructPriorError(f"field '{k}' has shape {v.shape}, expected {shape} for N = {n}")
        if not np.all(np.isfinite(v)):
            raise StructPriorError(f"field '{k}' holds NaN or inf")


def _check_source(src) -> None:
    if not isinstance(src, dict):
        raise StructPriorError(
            f"field 'source' must be an object (urdf, base, ee, preset, ...), got {type(src).__name__}"
        )
    for key in _TEXT_SOURCE:
        if key in src and not isinstance(src[key], str):
            raise StructPriorError(f"field 'source' entry '{key}' must be a string, got {type(src[key]).__name__}")
    q = src.get("q_ref", [])
    if not isinstance(q, list | tuple) or not all(_finite(v) for v in q):
        raise StructPriorError("field 'source' entry 'q_ref' must be a list of finite numbers")


def chain_reach(chain: Chain) -> float:
    """Workspace scale for a robot without one: base → o_1 → … → ee path length (metres)."""
    pts = np.vstack([np.zeros(3), chain.origins])
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def build_prior(
    chain: Chain,
    preset: str = "urdf",
    velocity_bound: float | None = None,
    workspace_scale: float | None = None,
) -> StructuralPrior:
    """Build the method §2 prior of ``chain``.

    ``preset='urdf'`` takes l and r from the chain; ``preset='paper'`` (7-joint chains only)
    takes the paper's printed l and r verbatim and the paper's feature constants 1.5 rad/s and
    1.2 m, so the paper's matrices are reproduced exactly. ``velocity_bound`` defaults to the
    paper's 1.5 rad/s; ``workspace_scale`` to :func:`chain_reach`.
    """
    if preset not in PRESETS:
        raise StructPriorError(f"unknown preset '{preset}'; known: {', '.join(PRESETS)}")
    l, r = chain.link_lengths, chain.ranges_deg
    if preset == "paper":
        if chain.n != 7:
            raise StructPriorError(f"the 'paper' preset is the 7-joint iiwa's; this chain has {chain.n} joints")
        l, r = np.array(PAPER_LINK_LENGTHS_M), np.array(PAPER_RANGES_DEG)
        velocity_bound = PAPER_VELOCITY_BOUND if velocity_bound is None else velocity_bound
        workspace_scale = PAPER_WORKSPACE_SCALE if workspace_scale is None else workspace_scale
    D, C, S = path_distance(l), range_coupling(r), symmetry(r)
    vb = PAPER_VELOCITY_BOUND if velocity_bound is None else velocity_bound
    ws = chain_reach(chain) if workspace_scale is None else workspace_scale
    if not (_finite(vb) and vb > 0 and _finite(ws) and ws > 0):
        raise StructPriorError(f"velocity bound ({vb}) and workspace scale ({ws}) must be positive")
    vb, ws = float(vb), float(ws)
    try:
        return _assemble(chain, preset, l, r, D, C, S, vb, ws)
    except StructPriorError as exc:  # the check every loaded prior passes: never write what load refuses
        raise StructPriorError(f"the prior of {chain.urdf_path or 'this chain'} would be unusable: {exc}") from None


def _assemble(chain: Chain, preset: str, l, r, D, C, S, vb: float, ws: float) -> StructuralPrior:
    return StructuralPrior(
        joint_names=chain.names,
        joint_types=tuple(j.type for j in chain.joints),
        lower=chain.lower,
        upper=chain.upper,
        l=np.asarray(l, dtype=float),
        r=np.asarray(r, dtype=float),
        origins=np.array(chain.origins),
        A=adjacency(chain.n),
        D=D,
        C=C,
        S=S,
        P=C - D + S,
        w=node_weights(r),
        velocity_bound=vb,
        workspace_scale=ws,
        source={
            "urdf": chain.urdf_path,
            "urdf_sha256": chain.urdf_sha256,
            "base": chain.base,
            "ee": chain.ee,
            "preset": preset,
            "q_ref": list(chain.q_ref),
        },
    )
