"""Rerun recordings (``.rrd`` files, written with the SDK's save sink; open with ``rerun FILE.rrd``):
what every recording shares — the robot model, poses, matrices, the GT internals and rollouts.

Every recording carries a default blueprint, so it opens laid out as one would by hand:

- :func:`tools.viz_prior.log_prior_recording` (``structprior build --rerun``): the prior, its
  matrices and the chain on the robot.
- :class:`tools.viz_train.TrainingRecorder` (``train --rerun``): training scalars, held-out metrics
  beside the DLS controller's, α_h and RMS tanh Δ_h on the ``step`` timeline; every layer's B_h, α_h P
  and tanh Δ_h at each evaluation; each evaluation's rollout replayable on ``control_step``.
- :func:`tools.viz_inspect.inspect_recording` (``structprior inspect``): one saved policy's episodes on
  ``control_step``, each in its own subtree, the attention at each step, the biases fixed.

Conventions (method §4): every matrix — P, B_h, attention — is shown with row i (the query
joint) down and column j across. 3-D overlays carry the robot's root frame, so they sit in the
robot's 3-D view. Episode e of a recording occupies ``control_step`` ∈ [e·(T+1), e·(T+1)+T]; its
overlays live under ``…/episode_e`` and are cleared when it ends, so scrubbing the timeline plays
any of them. Only visual meshes are logged (collision meshes z-fight with them and double the size).
"""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402
import rerun.urdf as rru  # noqa: E402
import torch  # noqa: E402

from structprior.meshes import mesh_safe_urdf  # noqa: E402
from tools.viz_panels import (  # noqa: E402
    ATTENTION_ROWS,
    BIAS_ROWS,
    attention_panel,
    bias_panel,
    log_panel_layout,
    log_panel_values,
    short_names,
)

MATRICES = {"D": "path distance", "C": "range coupling", "S": "symmetry", "P": "P = C − D + S"}
CONTROL = "control_step"  # the timeline on which rollouts play
STEP = "step"  # the training-step timeline
MAX_LABELLED = 24  # joints labelled on a heatmap's axes (beyond: every k-th), and its size cap
HEATMAP_DPI = 150  # reads when a tile is maximised; a PNG of a 7-joint matrix is ~60 KB
ROW_I_COL_J = rrb.TensorSliceSelection(
    width=rr.encodings.TensorDimensionSelection(1), height=rr.encodings.TensorDimensionSelection(0)
)
OVERLAYS = ("target", "reference", "ee_path", "p_ref", "ee", "preview")
SEE_THROUGH = {"chain": [200, 205, 215, 80], "rollout": [205, 210, 220, 150]}  # RGBA of translucent meshes
COLORS = {"ee": [255, 80, 40], "target": [40, 200, 60], "reference": [120, 120, 255], "chain": [230, 120, 30]}


# --- files and robot model ---------------------------------------------------------------------------
def open_recording(path: str | Path, name: str, blueprint: rrb.Blueprint | None = None) -> rr.RecordingStream:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(f"structprior_{name}")
    rec.save(str(path), default_blueprint=blueprint)
    return rec


def log_urdf(rec: rr.RecordingStream, urdf: Path, package_dirs: tuple[Path, ...] = (),
             see_through: str | None = None) -> rru.UrdfTree:
    """Log the robot's visual model once (static) and return its tree for joint transforms.

    What is logged is the copy :func:`structprior.meshes.mesh_safe_urdf` makes: no ``<collision>``
    elements (collision meshes z-fight with the visual ones and double the recording's size), and
    only mesh files inside the URDF's folder or its package folders, as absolute paths; one warning
    line names any other (``../../etc/passwd``, ``/dev/zero``, a link out of the tree), never read.
    With ``see_through`` (a key of :data:`SEE_THROUGH`), the meshes are drawn translucent grey, so what
    lies inside them shows: the chain's joint origins and links ("chain"), or an end-effector marker
    and path inside a hand's mesh, as on the Panda ("rollout").
    """
    with mesh_safe_urdf(urdf, package_dirs, visual_only=True) as copy:
        tree = rru.UrdfTree.from_file_path(copy)
        tree.log_urdf_to_recording(rec)
    if see_through:
        for link in {j.child_link for j in tree.joints()} | {tree.root_link().name}:
            for path in tree.get_visual_geometry_paths(link):
                rec.log(path, rr.Asset3D.from_fields(albedo_factor=SEE_THROUGH[see_through]), static=True)
    return tree


def log_pose(rec: rr.RecordingStream, tree: rru.UrdfTree, names, q) -> None:
    """Joint transforms for configuration ``q`` at the recording's current time (never static:
    the URDF loader's own static transforms would clash with static ones)."""
    for name, qi in zip(names, q):
        rec.log("transforms", tree.get_joint_by_name(name).compute_transform(float(qi), clamp=False))


def root_frame(tree: rru.UrdfTree) -> str:
    """The frame world-coordinate overlays hang in: the envs place the URDF root at the origin."""
    return tree.root_link().name


def robot_view(name: str, reach: float, contents=("+ /**",), focus: np.ndarray | None = None) -> rrb.Spatial3DView:
    """A 3-D view of an arm of the given reach (m). With ``focus`` (points the task visits: targets, paths),
    the camera frames the arm and those points, seen from the side the points lie on — so the path sits in
    front of the links that reach for it, not behind them; without, from the front right, slightly above."""
    r = max(float(reach), 0.2)
    eye, look = [0.9 * r, -0.78 * r, 0.72 * r], [0.1 * r, 0, 0.38 * r]
    if focus is not None and len(focus):
        eye, look = framing_camera(np.asarray(focus, dtype=float).reshape(-1, 3), r)
    return rrb.Spatial3DView(origin="/", contents=list(contents), name=name,
                             eye_controls=rrb.EyeControls3D(position=list(eye), look_target=list(look)))


def task_points(episodes) -> np.ndarray:
    """Every end-effector position and goal of recorded episodes: what a camera should frame."""
    return np.vstack([np.vstack([e.arrays()["p_ee"], e.arrays()["goal"][None]]) for e in episodes])


def framing_camera(points: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """(eye, look target) for a camera that sees the base, the arm's height and every point."""
    box = np.vstack([points, [0.0, 0.0, 0.0], [0.0, 0.0, 0.8 * reach]])  # base and the arm's upright height
    lo, hi = box.min(0), box.max(0)
    look = (lo + hi) / 2
    side = np.append(points.mean(0)[:2], 0.0)
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-3 else np.array([1.0, 0.0, 0.0])
    turn = np.deg2rad(-40.0)  # off the base → path line, so arm and path do not line up one behind the other
    c, s_ = np.cos(turn), np.sin(turn)
    side = np.array([c * side[0] - s_ * side[1], s_ * side[0] + c * side[1], 0.0])
    dist = 1.3 * max(float(np.linalg.norm(hi - lo)), 0.3)
    eye = look + dist * (0.85 * side + np.array([0.0, 0.0, 0.5]))
    return eye, look


# --- matrices ----------------------------------------------------------------------------------------
def heatmap_png(m: np.ndarray, names, title: str, vmax: float) -> bytes:
    """A labelled heatmap (joint names on both axes, values in the cells) as PNG bytes, on ±vmax."""
    n = len(names)
    side = min(n, MAX_LABELLED)  # a long chain gets a bounded picture: every k-th joint labelled
    # small inches, ordinary font sizes: the viewer shrinks the picture into its tile, so text is large
    # only relative to a small figure
    fig, ax = plt.subplots(figsize=(1.2 + 0.38 * side, 1.0 + 0.34 * side), dpi=HEATMAP_DPI)
    im = ax.imshow(m, cmap="coolwarm", vmin=-vmax, vmax=vmax, interpolation="nearest")
    every = -(-n // MAX_LABELLED)
    ticks, labels = list(range(0, n, every)), short_names(names)[::every]
    ax.set_xticks(ticks, labels, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(ticks, labels, fontsize=8)
    ax.set_xlabel("j", fontsize=8)
    ax.set_ylabel("i", fontsize=8)
    if n <= 12:
        for i in range(n):
            for j in range(n):
                ax.text(j, i, f"{m[i, j]:.1f}", ha="center", va="center", fontsize=7)
    ax.set_title(title, fontsize=8)
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def log_matrix(rec: rr.RecordingStream, path: str, m: np.ndarray, vmax: float | None = None, static=False) -> None:
    """An (i, j) tensor; ``vmax`` fixes a shared, symmetric colour range so matrices compare."""
    m = np.asarray(m, dtype=np.float64)
    rng = None if vmax is None else [-vmax, vmax]
    rec.log(path, rr.Tensor(m, dim_names=["i", "j"], value_range=rng), static=static)


def matrix_view(origin: str, name: str, colormap: str = "CyanToYellow") -> rrb.TensorView:
    """A matrix tile; the default colour map is diverging (signed P, B_h: 0 in the middle of the shared
    range), attention's is sequential (weights ≥ 0)."""
    return rrb.TensorView(origin=origin, name=name, slice_selection=ROW_I_COL_J, view_fit="FillKeepAspectRatio",
                          scalar_mapping=rrb.TensorScalarMapping(colormap=colormap))


# --- GT internals ------------------------------------------------------------------------------------
def gt_shape(actor) -> tuple[int, int]:
    """(layers, heads) of a GT actor's structural biases; (0, 0) for actors without them."""
    if actor is None or not hasattr(actor, "biases"):
        return 0, 0
    return len(actor.biases), int(actor.biases[0].alpha.numel())


def bias_parts(actor: torch.nn.Module) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per layer, (B_h, α_h P, tanh Δ_h), each (H, N, N): the bias, its prior term and its learned term."""
    with torch.no_grad():
        out = []
        for mod in actor.biases:
            prior = (mod.alpha[:, None, None] * mod.P).cpu().numpy()
            learned = torch.tanh(mod.delta).cpu().numpy()
            out.append((prior + learned, prior, learned))
    return out


def log_gt_layout(rec: rr.RecordingStream, names, layers: int, heads: int) -> None:
    """The static part of the bias and attention panels (places, titles, joint names)."""
    for layer in range(layers):
        log_panel_layout(rec, f"bias_panel/layer{layer}", names, list(BIAS_ROWS), heads)
        log_panel_layout(rec, f"attention_panel/layer{layer}", names, list(ATTENTION_ROWS), heads)


def log_biases(rec: rr.RecordingStream, actor: torch.nn.Module, static: bool = False) -> None:
    """Every layer's and head's B_h = α_h P + tanh(Δ_h) and its two parts apart (``…/prior/headH`` =
    α_h P, ``…/learned/headH`` = tanh Δ_h: what training changed), all on one symmetric colour range
    shared with each other (so heads and layers compare): as tensors (``bias/…``) and as one labelled
    panel per layer (``bias_panel/layerL``: parts down, heads across). Over time, α_h and the learned
    part's size RMS(tanh Δ_h) — how far each head moved from its prior term."""
    parts = bias_parts(actor)
    vmax = max(float(np.abs(m).max()) for ms in parts for m in ms) or 1.0
    for layer, ((B, prior, learned), mod) in enumerate(zip(parts, actor.biases)):
        for h in range(B.shape[0]):
            log_matrix(rec, f"bias/layer{layer}/head{h}", B[h], vmax, static=static)
            log_matrix(rec, f"bias/layer{layer}/prior/head{h}", prior[h], vmax, static=static)
            log_matrix(rec, f"bias/layer{layer}/learned/head{h}", learned[h], vmax, static=static)
            if not static:
                rec.log(f"bias/layer{layer}/alpha/head{h}", rr.Scalars(float(mod.alpha[h].detach())))
                rms = float(np.sqrt(np.mean(learned[h] ** 2)))
                rec.log(f"bias/layer{layer}/learned_rms/head{h}", rr.Scalars(rms))
        log_panel_values(rec, f"bias_panel/layer{layer}", [list(B), list(prior), list(learned)], -vmax, vmax,
                         "CyanToYellow", static=static)


def gt_views(names, layers: int, heads: int, attention_first: bool = False) -> list[rrb.Container]:
    """The labelled panels, one per layer (heads across), biases and attention side by side in rows."""
    biases = rrb.Horizontal(*[bias_panel(l, names, heads) for l in range(layers)], name="biases")
    attention = rrb.Horizontal(*[attention_panel(l, names, heads) for l in range(layers)], name="attention")
    return [attention, biases] if attention_first else [biases, attention]


# --- rollouts ----------------------------------------------------------------------------------------
def log_rollout(rec, env, episode, tree: rru.UrdfTree, actor=None, prefix: str = "rollout", t0: int = 0,
                step: int | None = None) -> dict:
    """A recorded episode (:class:`EpisodeRecorder`) at ``control_step`` t0, t0+1, …; returns its metrics.

    Overlays go under ``prefix`` in the robot's root frame; target and reference are logged at the
    first step so they show from the start; the subtree is cleared one step after the episode.
    Per-step poses and paths go out as columns (one ``send_columns`` per entity, not a row per step).
    With ``step`` (a training step), the poses are also placed at that step of the ``step`` timeline,
    so on it the arm shows the newest evaluation's final pose.
    """
    arr = episode.arrays()
    seen = arr["obs"][:-1]  # the observations the policy acted on
    steps = len(arr["q"])
    times = [rr.TimeColumn(CONTROL, sequence=np.arange(t0, t0 + steps))]
    frame = rr.CoordinateFrame(root_frame(tree))
    p0, goal = arr["p_ee"][0], arr["goal"]
    for name in OVERLAYS:  # static frames: the entities sit in the robot's frame at every time
        rec.log(f"{prefix}/{name}", frame, static=True)
    rec.set_time(CONTROL, sequence=t0)
    # markers a little wider than a wrist and labelled: labels draw over the meshes, so each marker
    # can be found even where the hand's mesh encloses the end-effector frame (Panda)
    rec.log(f"{prefix}/target", rr.Points3D([goal], radii=0.025, colors=COLORS["target"], labels=["target"]))
    path = [p0, goal] if episode.path is None else episode.path  # the line, or any trajectory's whole path
    rec.log(f"{prefix}/reference", rr.LineStrips3D([path], radii=0.005, colors=COLORS["reference"]))
    if "preview" in env.layout:  # the K reference points ahead that the policy saw, at each step
        ahead = arr["p_ee"][:steps, None, :] + env.layout.get(arr["obs"][:steps], "preview").reshape(steps, -1, 3) / 100
        rec.send_columns(f"{prefix}/preview", times, rr.Points3D.columns(positions=ahead.reshape(-1, 3)).partition(
            [ahead.shape[1]] * steps))
        rec.log(f"{prefix}/preview", rr.Points3D.from_fields(radii=0.008, colors=COLORS["reference"]), static=True)
    pose_times = times if step is None else [*times, rr.TimeColumn(STEP, sequence=np.full(steps, step))]
    for j, name in enumerate(env.chain.names):
        rec.send_columns("transforms", pose_times, tree.get_joint_by_name(name).compute_transform_columns(
            arr["q"][:, j].tolist(), clamp=False))
    rec.send_columns(f"{prefix}/ee_path", times, rr.LineStrips3D.columns(
        strips=[arr["p_ee"][: k + 1] for k in range(steps)]))
    rec.send_columns(f"{prefix}/p_ref", times, rr.Points3D.columns(positions=arr["p_ref"][:steps]))
    rec.send_columns(f"{prefix}/ee", times, rr.Points3D.columns(positions=arr["p_ee"][:steps]))
    rec.log(f"{prefix}/ee_path", rr.LineStrips3D.from_fields(radii=0.006, colors=COLORS["ee"]), static=True)
    rec.log(f"{prefix}/p_ref", rr.Points3D.from_fields(radii=0.015, colors=COLORS["reference"], labels=["p_ref"]),
            static=True)
    rec.log(f"{prefix}/ee", rr.Points3D.from_fields(radii=0.015, colors=COLORS["ee"], labels=["ee"]), static=True)
    maps = _attention(actor, seen) or []
    # one range per layer over the whole episode, from 0 to its largest weight: on [0, 1] rows near 1/N
    # all read alike, and a range per step would make steps incomparable
    tops = [max(float(m.max()), 1e-6) for m in maps]
    for k, step_maps in enumerate(zip(*maps)):  # Tensors cannot go as columns
        rec.set_time(CONTROL, sequence=t0 + k)
        for layer, m in enumerate(step_maps):
            for h in range(m.shape[0]):
                rec.log(f"attention/layer{layer}/head{h}",
                        rr.Tensor(m[h], dim_names=["i", "j"], value_range=[0, tops[layer]]))
            log_panel_values(rec, f"attention_panel/layer{layer}", [list(m)], 0.0, tops[layer], "Viridis")
    if step is not None:  # on the step timeline: the whole path and the last p_ref, never cleared there
        rec.disable_timeline(CONTROL)
        rec.set_time(STEP, sequence=step)
        rec.log(f"{prefix}/ee_path", rr.LineStrips3D([arr["p_ee"]]))
        rec.log(f"{prefix}/p_ref", rr.Points3D(arr["p_ref"][steps - 1 : steps]))
        rec.log(f"{prefix}/ee", rr.Points3D(arr["p_ee"][steps - 1 : steps]))
        rec.disable_timeline(STEP)  # the end-of-episode Clear is for control_step only: on `step` it would win
    rec.set_time(CONTROL, sequence=t0 + steps)
    rec.log(prefix, rr.Clear(recursive=True))
    return episode.metrics()


def _attention(actor, seen: np.ndarray) -> list[np.ndarray] | None:
    if actor is None or not hasattr(actor, "biases") or not len(seen):
        return None
    with torch.no_grad():  # one batched pass over the whole episode, not one call per step
        obs = torch.as_tensor(seen, device=next(actor.parameters()).device)
        _, layer_maps = actor.encode(obs, return_attention=True)
    return [m.cpu().numpy() for m in layer_maps]  # each (T, H, N, N)


def episode_length(env) -> int:
    """Control steps per episode plus one (the initial state): the stride between episodes on CONTROL."""
    return int(env.cfg.episode_steps) + 1
