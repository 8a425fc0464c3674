"""Reference trajectories of the tracking task: a path p_ref(t), t = 0…T control steps, in the base frame.

Families (``FAMILIES``), each starting at the end-effector's start p_0:

| family   | shape                                                              | sampled parameters            |
|----------|--------------------------------------------------------------------|-------------------------------|
| line     | p_0 → g (the paper's; g a reachable target)                        | g (FK of a random pose)       |
| arc      | a circular arc through p_0 about a centre at distance r            | plane, r 5–15 cm, angle 90–270° |
| figure8  | a 1:2 Lissajous figure-eight through p_0, back to p_0              | plane, width 10–30 cm, height 6–20 cm |
| spline   | a natural cubic spline through p_0 and 2–4 reachable waypoints     | waypoints (FK of random poses) |
| file     | a user's ``t, x, y, z`` rows (CSV or NPY, seconds and metres)      | —                             |

Timing laws (``TIMINGS``): ``constant`` speed along the path, or ``min_jerk`` (s(τ) = 10τ³ − 15τ⁴ + 6τ⁵
of the path length, τ = t/T; at rest at both ends). A line with constant timing is the paper's
p_ref(t) = p_0 + min(t/T, 1)(g − p_0) exactly. A path is plain data, (T+1, 3) metres; past T the
reference stays at its end.

:func:`check_followable` runs the damped-least-squares reference controller kinematically along a path
and names the first point the arm cannot follow and why (outside its reach, through its base, faster
than its joint velocity bound, or a joint limit / singularity).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from structprior.errors import StructPriorError, printable

FAMILIES = ("line", "arc", "figure8", "spline")
TIMINGS = ("constant", "min_jerk")
FILE_SUFFIXES = (".csv", ".npy")
DENSE = 1024  # samples of a shape before it is re-timed by arc length
MAX_FILE_BYTES = 64 * 2**20
MAX_FILE_ROWS = 1_000_000
FOLLOW_TOLERANCE = 0.01  # m: the kinematic DLS must stay this close to every point
BASE_RADIUS = 0.12  # × reach: a point this close to the base origin goes through the base
STRETCHED = 0.05  # m/rad: the Jacobian's smallest singular value of an arm at the edge of its workspace


def families(spec: str) -> tuple[str, ...]:
    """``"arc,figure8"`` → ("arc", "figure8"), each a known family; a file path is not a family list."""
    names = tuple(s.strip() for s in spec.split(","))
    bad = [n for n in names if n not in FAMILIES]
    if bad or not names:
        raise StructPriorError(f"unknown trajectory famil{'ies' if len(bad) > 1 else 'y'} "
                               f"{printable(', '.join(bad), 80)}; known: {', '.join(FAMILIES)}, or a path to a "
                               f"{' or '.join(FILE_SUFFIXES)} file of t, x, y, z rows")  # fmt: skip
    return names


def is_file(spec: str) -> bool:
    return Path(spec).suffix.lower() in FILE_SUFFIXES


def plain_line(cfg) -> bool:
    """The task's reference is the paper's unchecked line p_0 → g at constant speed (no path is drawn)."""
    return (not is_file(cfg.trajectory) and families(cfg.trajectory) == ("line",) and cfg.timing == "constant"
            and not cfg.followable)  # fmt: skip


# --- shapes: s ∈ [0, 1] → points (m) --------------------------------------------------------------
def _plane(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Two orthonormal vectors of a random plane."""
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    v = np.cross(u, rng.normal(size=3))
    return u, v / np.linalg.norm(v)


def arc(p0, s, radius: float, angle: float, u, v) -> np.ndarray:
    """An arc of ``angle`` rad of the circle of ``radius`` through p0 in plane (u, v), centred at p0 + r u."""
    phi = angle * np.asarray(s)[:, None]
    return p0 + radius * (u - np.cos(phi) * u + np.sin(phi) * v)


def figure8(p0, s, width: float, height: float, u, v) -> np.ndarray:
    """x = (w/2) sin 2πs along u, y = (h/2) sin 4πs along v: through p0 at s = 0, ½ and 1."""
    s = np.asarray(s)[:, None]
    return p0 + 0.5 * width * np.sin(2 * np.pi * s) * u + 0.5 * height * np.sin(4 * np.pi * s) * v


def spline(points: np.ndarray, s) -> np.ndarray:
    """A natural cubic spline through ``points`` (K, 3), parameterised by chord length, at s ∈ [0, 1]."""
    from scipy.interpolate import CubicSpline

    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    if chord[-1] <= 0 or np.any(np.diff(chord) <= 1e-9):
        raise StructPriorError("spline waypoints must be distinct, consecutive points apart")
    return CubicSpline(chord / chord[-1], points, bc_type="natural")(np.asarray(s))


# --- timing ---------------------------------------------------------------------------------------
def progress(timing: str, tau: np.ndarray) -> np.ndarray:
    """Fraction of the path length reached at normalised time τ ∈ [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    if timing == "constant":
        return tau
    if timing == "min_jerk":
        return tau**3 * (10 - 15 * tau + 6 * tau**2)
    raise StructPriorError(f"unknown timing {printable(repr(timing), 40)}; known: {', '.join(TIMINGS)}")


def retime(dense: np.ndarray, horizon: int, timing: str) -> np.ndarray:
    """(T+1, 3) points of the dense curve (M, 3) at steps 0…T under ``timing`` (by arc length)."""
    length = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    want = progress(timing, np.arange(horizon + 1) / horizon) * length[-1]
    if length[-1] <= 0:
        return np.repeat(dense[:1], horizon + 1, axis=0)
    return np.stack([np.interp(want, length, dense[:, k]) for k in range(3)], axis=1)


def line_path(p0, goal, horizon: int, timing: str = "constant") -> np.ndarray:
    """The paper's line; with constant timing exactly p_0 + (t/T)(g − p_0)."""
    frac = progress(timing, np.arange(horizon + 1) / horizon)[:, None]
    return np.asarray(p0, dtype=float) + frac * (np.asarray(goal, dtype=float) - p0)


def sample_path(family: str, rng: np.random.Generator, p0: np.ndarray, horizon: int, timing: str,
                targets) -> np.ndarray:  # fmt: skip
    """One random path of ``family`` from p0; ``targets(k)`` → k reachable points (line goals, waypoints)."""
    s = np.linspace(0.0, 1.0, DENSE)
    if family == "line":
        return line_path(p0, targets(1)[0], horizon, timing)
    if family == "arc":
        u, v = _plane(rng)
        dense = arc(p0, s, rng.uniform(0.05, 0.15), math.radians(rng.uniform(90, 270)), u, v)
    elif family == "figure8":
        u, v = _plane(rng)
        dense = figure8(p0, s, rng.uniform(0.10, 0.30), rng.uniform(0.06, 0.20), u, v)
    elif family == "spline":
        dense = spline(np.vstack([p0, targets(int(rng.integers(2, 5)))]), s)
    else:
        families(family)  # raises, naming the known ones
    return retime(dense, horizon, timing)


# --- a user's file --------------------------------------------------------------------------------
def read_path_file(path: str | Path, control_dt: float) -> np.ndarray:
    """A user's ``t, x, y, z`` rows (s, m, base frame) → the reference at every control step (T+1, 3),
    linearly interpolated; t starts at 0 and increases. Untrusted: every failure is one line."""
    p = Path(path)
    where = printable(str(p), 200)
    try:
        size = p.stat().st_size
        if not p.is_file():
            raise StructPriorError(f"trajectory file {where} is not a regular file")
    except FileNotFoundError:
        raise StructPriorError(f"no trajectory file at {where}; give a CSV or NPY of t, x, y, z rows") from None
    if size > MAX_FILE_BYTES:
        raise StructPriorError(f"trajectory file {where} is {size / 2**20:.0f} MiB; at most {MAX_FILE_BYTES // 2**20}")
    try:
        if p.suffix.lower() == ".npy":
            rows = np.load(p, allow_pickle=False)
        else:
            with p.open("r", encoding="utf-8", errors="replace") as fh:
                first = next((ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#")), "")
            header = any(c.isalpha() for c in first.replace("e", "").replace("E", ""))  # "t,x,y,z", not 1e-3
            with warnings.catch_warnings():  # numpy warns about header lines when max_rows is given
                warnings.simplefilter("ignore")
                rows = np.loadtxt(p, delimiter=",", comments="#", ndmin=2, max_rows=MAX_FILE_ROWS + 1,
                                  skiprows=_line_of(p, first) if header else 0)  # fmt: skip
        rows = np.asarray(rows, dtype=float)
    except (ValueError, OSError, EOFError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise StructPriorError(f"trajectory file {where} is not t, x, y, z numbers ({printable(first, 120)})") from None
    if rows.ndim != 2 or rows.shape[1] != 4 or not 2 <= len(rows) <= MAX_FILE_ROWS:
        raise StructPriorError(f"trajectory file {where} must have 2 to {MAX_FILE_ROWS} rows of 4 columns "
                               f"(t, x, y, z), has shape {rows.shape}")  # fmt: skip
    if not np.isfinite(rows).all():
        raise StructPriorError(f"trajectory file {where} holds NaN or inf (row {int(np.argwhere(~np.isfinite(rows))[0][0]) + 1})")
    t = rows[:, 0]
    if t[0] != 0 or np.any(np.diff(t) <= 0):
        bad = 1 if t[0] != 0 else int(np.argmax(np.diff(t) <= 0)) + 2
        raise StructPriorError(f"trajectory file {where}: t must start at 0 and increase (row {bad})")
    steps = int(math.ceil(t[-1] / control_dt - 1e-9))
    if not 1 <= steps <= 10**6:
        raise StructPriorError(f"trajectory file {where} lasts {t[-1]:g} s: 1 to 10⁶ control steps of {control_dt:g} s")
    grid = np.minimum(np.arange(steps + 1) * control_dt, t[-1])
    return np.stack([np.interp(grid, t, rows[:, k]) for k in (1, 2, 3)], axis=1)


def _line_of(p: Path, line: str) -> int:
    """How many lines precede and include ``line`` (a header to skip)."""
    with p.open("r", encoding="utf-8", errors="replace") as fh:
        for i, ln in enumerate(fh, 1):
            if ln == line:
                return i
    return 0


# --- can the arm follow it? -----------------------------------------------------------------------
def check_followable(path: np.ndarray, kin, q0: np.ndarray, lower, upper, a_max: float, dt: float,
                     reach: float, base=(0.0, 0.0, 0.0), gain: float = 8.0, damping: float = 0.05) -> None:  # fmt: skip
    """Run the DLS controller kinematically along ``path`` from q0; raise one line at the first point it
    misses by more than FOLLOW_TOLERANCE, saying why. ``kin``: fk(q), jacobian(q) (PinocchioArm)."""
    base = np.asarray(base, dtype=float)
    r = np.linalg.norm(path - base, axis=1)  # geometry first: points no pose of the arm can reach
    for bad, why in ((r > reach, lambda k: f"it lies {r[k]:.2f} m from the base, beyond the arm's reach of "
                                           f"{reach:.2f} m (outside its workspace)"),
                     (r < BASE_RADIUS * reach, lambda k: f"it passes through the base ({r[k]:.2f} m from its origin)")):
        if bad.any():
            k = int(np.argmax(bad))
            raise StructPriorError(f"the arm cannot follow the trajectory at {_point(k, path[k], dt)}: {why(k)}")
    q = np.asarray(q0, dtype=float).copy()
    p = kin.fk(q)
    for k in range(1, len(path)):
        target, ff = path[k], (path[k] - path[k - 1]) / dt
        J = kin.jacobian(q)
        # feedback on the current reference point (kinematically exact: with no error, q + q̇ dt lands on
        # the next point); the PyBullet controller aims one step ahead instead, against its motors' lag
        qd = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(3), ff + gain * (path[k - 1] - p))
        need = np.abs(J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(3), ff))
        q = np.clip(q + dt * np.clip(qd, -a_max, a_max), lower, upper)
        p = kin.fk(q)
        miss = float(np.linalg.norm(p - target))
        if miss > FOLLOW_TOLERANCE:
            at = _point(k, target, dt)
            at_limit = np.flatnonzero((q <= lower + 1e-6) | (q >= upper - 1e-6))
            if need.max() > a_max:
                why = (f"it is too fast: joint {int(need.argmax()) + 1} would need {need.max():.2f} rad/s, "
                       f"the bound is {a_max:g}; slow it down")
            elif np.linalg.svd(kin.jacobian(q), compute_uv=False)[-1] < STRETCHED:
                why = "it lies at the edge of the arm's workspace (the arm is stretched out, a singularity)"
            elif len(at_limit):
                why = f"joint {int(at_limit[0]) + 1} is at its limit there"
            else:
                why = "the arm cannot get there in time (near a singularity)"
            raise StructPriorError(f"the arm cannot follow the trajectory at {at}: {why} (missed by {miss * 100:.1f} cm)")


def _point(k: int, p: np.ndarray, dt: float) -> str:
    return f"point {k} (t = {k * dt:.2f} s, ({', '.join(f'{x:.3f}' for x in p)}) m)"


def solve_ik(kin, q0: np.ndarray, target: np.ndarray, lower, upper, iters: int = 200, damping: float = 0.05):
    """Damped least-squares IK for a position, from q0 within the limits; the pose and its error (m)."""
    q = np.asarray(q0, dtype=float).copy()
    for _ in range(iters):
        e = target - kin.fk(q)
        if np.linalg.norm(e) < 1e-5:
            break
        J = kin.jacobian(q)
        q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(3), e), lower, upper)
    return q, float(np.linalg.norm(target - kin.fk(q)))


class PathSource:
    """Each episode's reference for an env: None for the paper's line (the env's own p_0 → goal), a
    sampled followable path of the task's families, or the user's file (the same every episode).

    ``arm``: kin (fk, jacobian), lower, upper, a_max, reach, base (the first joint's origin), home."""

    MAX_TRIES = 100  # draws before giving up; a small arm may follow only ~1 in 7 of its random lines

    def __init__(self, cfg, kin, lower, upper, a_max: float, reach: float, base, home):
        self.cfg, self.kin, self.lower, self.upper = cfg, kin, lower, upper
        self.a_max, self.reach, self.base, self.home = a_max, reach, np.asarray(base, dtype=float), home
        self.file = read_path_file(cfg.trajectory, cfg.control_dt) if is_file(cfg.trajectory) else None
        self.families = None if self.file is not None else families(cfg.trajectory)
        self.plain_line = plain_line(cfg)
        self.start = np.asarray(home, dtype=float)
        if self.file is not None:  # the episode starts on the path: the arm at an IK pose of its first point
            self.start, err = solve_ik(kin, home, self.file[0], lower, upper)
            if err > 0.005:
                raise StructPriorError(f"the trajectory's first point ({', '.join(f'{x:.3f}' for x in self.file[0])}) m "
                                       f"is out of the arm's reach (IK misses it by {err * 100:.1f} cm)")  # fmt: skip
            self.check(self.file, self.start)

    def horizon(self) -> dict:
        """Task overrides a file implies: its duration is the reference horizon and the episode."""
        steps = len(self.file) - 1 if self.file is not None else None
        return {} if steps is None else {"reference_horizon": steps, "episode_steps": steps}

    def check(self, path: np.ndarray, q0) -> None:
        check_followable(path, self.kin, q0, self.lower, self.upper, self.a_max, self.cfg.control_dt, self.reach,
                         self.base)  # fmt: skip

    def line(self, p0: np.ndarray, q0: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        """The episode's path to a given goal: None for the plain line, else the line, checked."""
        if self.plain_line:
            return None
        path = line_path(p0, goal, self.cfg.reference_horizon, self.cfg.timing)
        self.check(path, q0)
        return path

    def sample(self, rng: np.random.Generator, p0: np.ndarray, q0: np.ndarray, targets) -> np.ndarray | None:
        """The episode's path from p0 (the arm at q0), or None for the plain line."""
        if self.plain_line:
            return None
        if self.file is not None:
            return self.file
        last = None
        for _ in range(self.MAX_TRIES):
            family = self.families[int(rng.integers(len(self.families)))]
            path = sample_path(family, rng, p0, self.cfg.reference_horizon, self.cfg.timing, targets)
            try:
                self.check(path, q0)
                return path
            except StructPriorError as exc:
                last = exc
        raise StructPriorError(f"no followable {'/'.join(self.families)} trajectory in {self.MAX_TRIES} draws; the "
                               f"last: {last}")  # fmt: skip
