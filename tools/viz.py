"""Rerun recordings (``.rrd`` files, written with the SDK's save sink; open with ``rerun FILE.rrd``).

Every recording carries a default blueprint, so it opens laid out as one would by hand:

- :func:`tools.viz_prior.log_prior_recording` (``structprior build --rerun``): the prior, its
  matrices and the chain on the robot.
- :class:`TrainingRecorder` (``train --rerun``): every training scalar and every α_h in its own
  plot on the ``step`` timeline; the held-out success, RMSE and max deviation beside the DLS
  controller's line on the same targets; each layer/head's B_h; each evaluation's rollout
  replayable on the ``control_step`` timeline, with the GT actor's attention per layer and head.
- :func:`tools.viz_inspect.inspect_recording` (``structprior inspect``): one saved policy's episodes on
  ``control_step``, each in its own subtree, the biases as fixed tensors.

Conventions (method §4): every matrix — P, B_h, attention — is shown with row i (the query
joint) down and column j across. 3-D overlays carry the robot's root frame, so they sit in the
robot's 3-D view. Episode e of a recording occupies ``control_step`` ∈ [e·(T+1), e·(T+1)+T]; its
overlays live under ``…/episode_e`` and are cleared when it ends, so scrubbing the timeline plays
any of them. Only visual meshes are logged (collision meshes z-fight with them and double the size).
"""

from __future__ import annotations

import io
import os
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

MATRICES = {"D": "path distance", "C": "range coupling", "S": "symmetry", "P": "P = C − D + S"}
CONTROL = "control_step"  # the timeline on which rollouts play
STEP = "step"  # the training-step timeline
MAX_LABELLED = 24  # joints labelled on a heatmap's axes (beyond: every k-th), and its size cap
HEATMAP_DPI = 150  # reads when a tile is maximised; a PNG of a 7-joint matrix is ~60 KB
ROW_I_COL_J = rrb.TensorSliceSelection(
    width=rr.encodings.TensorDimensionSelection(1), height=rr.encodings.TensorDimensionSelection(0)
)
OVERLAYS = ("target", "reference", "ee_path", "p_ref")
COLORS = {"ee": [255, 80, 40], "target": [40, 200, 60], "reference": [120, 120, 255], "chain": [230, 120, 30]}


# --- files and robot model ---------------------------------------------------------------------------
def open_recording(path: str | Path, name: str, blueprint: rrb.Blueprint | None = None) -> rr.RecordingStream:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(f"structprior_{name}")
    rec.save(str(path), default_blueprint=blueprint)
    return rec


def log_urdf(rec: rr.RecordingStream, urdf: Path, package_dirs: tuple[Path, ...] = ()) -> rru.UrdfTree:
    """Log the robot's visual model once (static) and return its tree for joint transforms.

    What is logged is the copy :func:`structprior.meshes.mesh_safe_urdf` makes: no ``<collision>``
    elements (collision meshes z-fight with the visual ones and double the recording's size), and
    only mesh files inside the URDF's folder or its package folders, as absolute paths; one warning
    line names any other (``../../etc/passwd``, ``/dev/zero``, a link out of the tree), never read.
    """
    with mesh_safe_urdf(urdf, package_dirs, visual_only=True) as copy:
        tree = rru.UrdfTree.from_file_path(copy)
        tree.log_urdf_to_recording(rec)
    return tree


def log_pose(rec: rr.RecordingStream, tree: rru.UrdfTree, names, q) -> None:
    """Joint transforms for configuration ``q`` at the recording's current time (never static:
    the URDF loader's own static transforms would clash with static ones)."""
    for name, qi in zip(names, q):
        rec.log("transforms", tree.get_joint_by_name(name).compute_transform(float(qi), clamp=False))


def root_frame(tree: rru.UrdfTree) -> str:
    """The frame world-coordinate overlays hang in: the envs place the URDF root at the origin."""
    return tree.root_link().name


def robot_view(name: str, reach: float, contents=("+ /**",)) -> rrb.Spatial3DView:
    """A 3-D view framed on an arm of the given reach (m), seen from the front right, slightly above."""
    r = max(float(reach), 0.2)
    return rrb.Spatial3DView(
        origin="/",
        contents=list(contents),
        name=name,
        eye_controls=rrb.EyeControls3D(position=[0.9 * r, -0.78 * r, 0.72 * r], look_target=[0.1 * r, 0, 0.38 * r]),
    )


# --- matrices ----------------------------------------------------------------------------------------
def short_names(names) -> list[str]:
    """Joint names without their shared prefix (``lbr_iiwa_joint_3`` → ``joint_3``)."""
    names = list(names)
    prefix = os.path.commonprefix(names) if len(names) > 1 else ""
    cut = prefix.rfind("_") + 1 if "_" in prefix else 0
    return [n[cut:] or n for n in names]


def heatmap_png(m: np.ndarray, names, title: str, vmax: float) -> bytes:
    """A labelled heatmap (joint names on both axes, values in the cells) as PNG bytes, on ±vmax."""
    n = len(names)
    side = min(n, MAX_LABELLED)  # a long chain gets a bounded picture: every k-th joint labelled
    fig, ax = plt.subplots(figsize=(1.3 + 0.62 * side, 1.0 + 0.55 * side), dpi=HEATMAP_DPI)
    im = ax.imshow(m, cmap="coolwarm", vmin=-vmax, vmax=vmax, interpolation="nearest")
    every = -(-n // MAX_LABELLED)
    ticks, labels = list(range(0, n, every)), short_names(names)[::every]
    ax.set_xticks(ticks, labels, rotation=45, ha="right", fontsize=7)
    ax.set_yticks(ticks, labels, fontsize=7)
    ax.set_xlabel("j", fontsize=7)
    ax.set_ylabel("i", fontsize=7)
    if n <= 12:
        for i in range(n):
            for j in range(n):
                ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=6)
    ax.set_title(title, fontsize=9)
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


def log_biases(rec: rr.RecordingStream, actor: torch.nn.Module, static: bool = False) -> None:
    """Every layer's and head's B_h = α_h P + tanh(Δ_h) and its two parts apart (``…/prior/headH`` =
    α_h P, ``…/learned/headH`` = tanh Δ_h: what training changed), all on one symmetric colour range
    shared with each other (so heads and layers compare), and, over time, α_h and the learned part's
    size RMS(tanh Δ_h) — how far each head moved from its prior term."""
    with torch.no_grad():
        parts = []
        for mod in actor.biases:
            prior = (mod.alpha[:, None, None] * mod.P).cpu().numpy()
            learned = torch.tanh(mod.delta).cpu().numpy()
            parts.append((mod, prior + learned, prior, learned))
        vmax = max(float(np.abs(m).max()) for _, *ms in parts for m in ms) or 1.0
        for layer, (mod, B, prior, learned) in enumerate(parts):
            for h in range(B.shape[0]):
                log_matrix(rec, f"bias/layer{layer}/head{h}", B[h], vmax, static=static)
                log_matrix(rec, f"bias/layer{layer}/prior/head{h}", prior[h], vmax, static=static)
                log_matrix(rec, f"bias/layer{layer}/learned/head{h}", learned[h], vmax, static=static)
                if not static:
                    rec.log(f"bias/layer{layer}/alpha/head{h}", rr.Scalars(float(mod.alpha[h])))
                    rms = float(np.sqrt(np.mean(learned[h] ** 2)))
                    rec.log(f"bias/layer{layer}/learned_rms/head{h}", rr.Scalars(rms))


def bias_grid(layers: int, heads: int) -> rrb.Grid:
    return rrb.Grid(
        *[matrix_view(f"bias/layer{l}/head{h}", f"B · layer {l} · head {h}") for l in range(layers)
          for h in range(heads)],
        grid_columns=heads, name="structural biases B_h",
    )


def attention_grid(layers: int, heads: int) -> rrb.Grid:
    return rrb.Grid(
        *[matrix_view(f"attention/layer{l}/head{h}", f"attention · layer {l} · head {h}", "Viridis")
          for l in range(layers) for h in range(heads)],
        grid_columns=heads, name="attention (row i attends to column j)",
    )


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
    rec.log(f"{prefix}/target", rr.Points3D([goal], radii=0.02, colors=COLORS["target"]))
    rec.log(f"{prefix}/reference", rr.LineStrips3D([[p0, goal]], radii=0.003, colors=COLORS["reference"]))
    pose_times = times if step is None else [*times, rr.TimeColumn(STEP, sequence=np.full(steps, step))]
    for j, name in enumerate(env.chain.names):
        rec.send_columns("transforms", pose_times, tree.get_joint_by_name(name).compute_transform_columns(
            arr["q"][:, j].tolist(), clamp=False))
    rec.send_columns(f"{prefix}/ee_path", times, rr.LineStrips3D.columns(
        strips=[arr["p_ee"][: k + 1] for k in range(steps)]))
    rec.send_columns(f"{prefix}/p_ref", times, rr.Points3D.columns(positions=arr["p_ref"][:steps]))
    rec.log(f"{prefix}/ee_path", rr.LineStrips3D.from_fields(radii=0.004, colors=COLORS["ee"]), static=True)
    rec.log(f"{prefix}/p_ref", rr.Points3D.from_fields(radii=0.01, colors=COLORS["reference"]), static=True)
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
    if step is not None:  # on the step timeline: the whole path and the last p_ref, never cleared there
        rec.disable_timeline(CONTROL)
        rec.set_time(STEP, sequence=step)
        rec.log(f"{prefix}/ee_path", rr.LineStrips3D([arr["p_ee"]]))
        rec.log(f"{prefix}/p_ref", rr.Points3D(arr["p_ref"][steps - 1 : steps]))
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


# --- training ----------------------------------------------------------------------------------------
EVAL_METRICS = ("success", "rmse", "max_deviation")
TRAIN_SCALARS = ("return", "critic_loss", "actor_loss")


def whole_run_plot(origin: str, name: str) -> rrb.TimeSeriesView:
    """A plot whose x axis spans the whole run, not a window around the time cursor."""
    everything = rr.encodings.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    return rrb.TimeSeriesView(origin=origin, name=name, axis_x=rrb.TimeAxis(view_range=everything))


def training_blueprint(reach: float, layers: int, heads: int) -> rrb.Blueprint:
    plots = [whole_run_plot(f"train/{k}", k) for k in TRAIN_SCALARS]
    plots += [whole_run_plot(f"eval/{k}", f"{k} (policy, DLS)") for k in EVAL_METRICS]
    plots += [whole_run_plot(f"bias/layer{l}/alpha", f"α_h layer {l}") for l in range(layers)]
    plots += [whole_run_plot(f"bias/layer{l}/learned_rms", f"RMS tanh Δ_h, layer {l}") for l in range(layers)]
    right = [rrb.Grid(*plots, name="training")]
    if layers:
        right.append(rrb.Horizontal(bias_grid(layers, heads), attention_grid(layers, heads)))  # both in view, no tab
    robot = robot_view("evaluation rollouts", reach, ["+ /**", "- /train/**", "- /eval/**", "- /bias/**",
                                                       "- /attention/**"])
    return rrb.Blueprint(
        rrb.Horizontal(robot, rrb.Vertical(*right, row_shares=[3, 2][: len(right)]), column_shares=[2, 3]),
        rrb.TimePanel(timeline=STEP, state="collapsed", play_state="following"),  # opens at the newest step
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


class TrainingRecorder:
    """`train --rerun`: recording.rrd in the run directory (recording_from_STEP.rrd after a resume).

    Evaluation e's rollout is ``rollouts/eval_STEP`` on ``control_step`` e·(T+1)…; the DLS
    controller's held-out metrics are logged beside the policy's at every evaluation.
    """

    def __init__(self, run_dir: Path, cfg):
        self.run_dir, self.cfg = run_dir, cfg
        self.rec = None
        self.tree = None
        self.dls: dict | None = None
        self.evaluations = 0
        self.shown: str | None = None  # the rollout subtree the step timeline shows

    def _open(self, step: int, trainer) -> None:
        name = "recording.rrd" if step == 0 else f"recording_from_{step}.rrd"
        layers, heads = gt_shape(trainer.actor)
        reach = float(np.sum(trainer.eval_env.chain.link_lengths))
        bp = training_blueprint(reach, layers, heads)
        self.rec = open_recording(self.run_dir / name, f"train_{self.cfg.actor}_{self.cfg.robot}", bp)
        spec = trainer.spec
        self.tree = log_urdf(self.rec, spec.urdf, spec.package_dirs)
        self.dls = _dls_metrics(trainer)

    def start(self, trainer) -> None:
        self._open(trainer.step, trainer)
        if hasattr(trainer.actor, "biases"):  # B_h from the first step on, not only after an evaluation
            self.rec.set_time(STEP, sequence=trainer.step)
            log_biases(self.rec, trainer.actor)

    def scalars(self, step: int, row: dict) -> None:
        self.rec.set_time(STEP, sequence=step)
        for k in TRAIN_SCALARS:
            if k in row:
                self.rec.log(f"train/{k}", rr.Scalars(float(row[k])))

    def evaluation(self, step: int, trainer, row: dict, episode) -> None:
        rec = self.rec
        rec.set_time(STEP, sequence=step)
        for k in EVAL_METRICS:
            rec.log(f"eval/{k}/policy", rr.Scalars(float(row[k])))
            if self.dls is not None:
                rec.log(f"eval/{k}/dls", rr.Scalars(self.dls[k]))
        actor = trainer.actor
        if hasattr(actor, "biases"):
            log_biases(rec, actor)
        t0 = self.evaluations * episode_length(trainer.eval_env)
        prefix = f"rollouts/eval_{step:09d}"
        log_rollout(rec, trainer.eval_env, episode, self.tree, actor, prefix, t0, step)
        rec.disable_timeline(CONTROL)
        rec.set_time(STEP, sequence=step)
        if self.shown is not None:  # on `step`, only the newest evaluation's task shows
            rec.log(self.shown, rr.Clear(recursive=True))
        self.shown = prefix
        self.evaluations += 1

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec = None


def _dls_metrics(trainer) -> dict | None:
    """The DLS controller's mean held-out metrics (the reference line); None if it cannot run."""
    from envs.dls import DLSController
    from envs.evaluation import run_episodes, summarize

    env = trainer.eval_env
    episodes = max(1, int(getattr(trainer.cfg, "eval_episodes", 1)))
    summary = summarize(r.metrics() for r in run_episodes(env, DLSController.for_env(env), episodes))
    return {k: summary[k]["mean"] for k in EVAL_METRICS}
