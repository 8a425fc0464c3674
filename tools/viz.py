"""Rerun recordings (``.rrd`` files, written with the SDK's save sink; open with ``rerun FILE.rrd``).

- :func:`log_prior_recording`: D, C, S, P and w as tensors and labelled heatmaps, the chain's
  joint origins and links in 3D, and the robot model via Rerun's built-in URDF loader.
- :class:`TrainingRecorder`: one recording per training session on the ``step`` timeline:
  training scalars, every layer/head's learned B_h and α_h at each evaluation, and one
  evaluation rollout per evaluation on the ``control_step`` timeline.
- :func:`log_rollout`: robot animated from joint angles (URDF logged once, one joint transform
  per joint and control step, as Rerun's URDF tooling expects), end-effector path, reference
  line, target and — for the GT actor — per-step attention maps.
- :func:`read_recording`: the entities of a recording read back with rerun-sdk's own reader.
"""

from __future__ import annotations

import io
import os
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import rerun as rr  # noqa: E402
import rerun.urdf as rru  # noqa: E402
import torch  # noqa: E402

import robots  # noqa: E402
from structprior.prior import StructuralPrior  # noqa: E402
from tools.common import resolve_robot  # noqa: E402

MATRICES = {"D": "path distance", "C": "range coupling", "S": "symmetry", "P": "P = C − D + S"}


def open_recording(path: str | Path, name: str) -> rr.RecordingStream:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(f"structprior_{name}")
    rec.save(str(path))
    return rec


def heatmap_png(m: np.ndarray, names: tuple[str, ...], title: str) -> np.ndarray:
    """A labelled heatmap (joint names on both axes, values in the cells) as an RGB array."""
    n = len(names)
    short = [nm.replace("lbr_iiwa_", "") for nm in names]
    fig, ax = plt.subplots(figsize=(1.0 + 0.75 * n, 0.8 + 0.65 * n), dpi=90)
    im = ax.imshow(m, cmap="coolwarm", vmin=-1, vmax=1)
    ax.set_xticks(range(n), short, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(n), short, fontsize=7)
    for i in range(n):
        for j in range(n):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=6)
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    buf.seek(0)
    return plt.imread(buf)[:, :, :3]


def log_matrix(rec: rr.RecordingStream, path: str, m: np.ndarray, static: bool = False) -> None:
    rec.log(path, rr.Tensor(np.asarray(m, dtype=np.float64), dim_names=["joint_i", "joint_j"]), static=static)


def log_urdf(rec: rr.RecordingStream, urdf: Path, package_dirs: tuple[Path, ...] = ()) -> rru.UrdfTree:
    """Log the robot model once (static), resolving ``package://`` URIs via ROS_PACKAGE_PATH."""
    if package_dirs:
        os.environ["ROS_PACKAGE_PATH"] = os.pathsep.join(str(p) for p in package_dirs)
    rec.log_file_from_path(urdf, static=True)
    return rru.UrdfTree.from_file_path(urdf)


def log_prior_recording(prior: StructuralPrior, path: str | Path) -> None:
    """`structprior build ... --rerun PRIOR.rrd`."""
    rec = open_recording(path, "prior")
    names = prior.joint_names
    rec.log(
        "prior/joints",
        rr.TextDocument(
            "| # | joint | type | r ° | l mm | w |\n|---|---|---|---|---|---|\n"
            + "\n".join(
                f"| {i + 1} | {n} | {prior.joint_types[i]} | {prior.r[i]:.1f} | {prior.l[i] * 1000:.1f} "
                f"| {prior.w[i]:.2f} |"
                for i, n in enumerate(names)
            ),
            media_type="text/markdown",
        ),
        static=True,
    )
    for key, title in MATRICES.items():
        m = getattr(prior, key)
        log_matrix(rec, f"prior/{key}", m, static=True)
        rec.log(f"prior/heatmap/{key}", rr.Image(heatmap_png(m, names, f"{key}: {title}")), static=True)
    rec.log("prior/w", rr.BarChart(prior.w), static=True)
    origins = prior.origins
    rec.log(
        "chain/joint_origins",
        rr.Points3D(origins[:-1], labels=list(names), radii=0.015, colors=[230, 120, 30]),
        static=True,
    )
    rec.log("chain/ee", rr.Points3D(origins[-1:], labels=[prior.source.get("ee", "ee")], radii=0.015), static=True)
    rec.log("chain/links", rr.LineStrips3D([origins], radii=0.004), static=True)
    urdf = Path(prior.source.get("urdf", ""))
    if urdf.is_file():
        spec, _ = resolve_robot(str(urdf))  # the registry's spec when the URDF is a registered robot's
        log_urdf(rec, urdf, spec.package_dirs if spec else robots.find_package_dirs(urdf))
    rec.flush()
    del rec


def log_biases(rec: rr.RecordingStream, actor: torch.nn.Module) -> None:
    """Every layer's and head's B_h = α_h P + tanh(Δ_h), and α_h, at the current time."""
    with torch.no_grad():
        for layer, mod in enumerate(actor.biases):
            B = mod().cpu().numpy()
            for h in range(B.shape[0]):
                log_matrix(rec, f"bias/layer{layer}/head{h}", B[h])
                rec.log(f"bias/layer{layer}/alpha/head{h}", rr.Scalars(float(mod.alpha[h])))


def log_rollout(rec, env, episode, tree: rru.UrdfTree, actor: torch.nn.Module | None = None) -> dict:
    """A recorded episode (:class:`EpisodeRecorder`) on the ``control_step`` timeline; returns its metrics."""
    arr = episode.arrays()
    seen = arr["obs"][:-1]  # the observations the policy acted on
    joints = [tree.get_joint_by_name(n) for n in env.chain.names]
    p0, goal = arr["p_ee"][0], arr["goal"]
    rec.log("rollout/target", rr.Points3D([goal], radii=0.02, colors=[40, 200, 60]))
    rec.log("rollout/reference", rr.LineStrips3D([[p0, goal]], radii=0.003, colors=[120, 120, 255]))
    maps = None
    if actor is not None and hasattr(actor, "biases") and len(seen):
        with torch.no_grad():  # one batched pass over the whole episode, not one call per step
            obs = torch.as_tensor(seen, device=next(actor.parameters()).device)
            _, layer_maps = actor.encode(obs, return_attention=True)
        maps = [m.cpu().numpy() for m in layer_maps]  # each (T, H, N, N)
    for k, q in enumerate(arr["q"]):
        rec.set_time("control_step", sequence=k)
        for j, qi in zip(joints, q):
            rec.log("transforms", j.compute_transform(float(qi), clamp=False))
        rec.log("rollout/ee_path", rr.LineStrips3D([arr["p_ee"][: k + 1]], radii=0.004, colors=[255, 80, 40]))
        rec.log("rollout/p_ref", rr.Points3D([arr["p_ref"][k]], radii=0.01, colors=[120, 120, 255]))
        if maps is not None and k < len(seen):
            for layer, m in enumerate(maps):
                rec.log(f"rollout/attention/layer{layer}", rr.Tensor(m[k], dim_names=["head", "i", "j"]))
    rec.reset_time()
    return episode.metrics()


class TrainingRecorder:
    """`train --rerun`: recording.rrd in the run directory (recording_from_STEP.rrd after a resume)."""

    def __init__(self, run_dir: Path, cfg):
        self.run_dir, self.cfg = run_dir, cfg
        self.rec = None
        self.tree = None

    def _open(self, step: int, trainer) -> None:
        name = "recording.rrd" if step == 0 else f"recording_from_{step}.rrd"
        self.rec = open_recording(self.run_dir / name, f"train_{self.cfg.actor}_{self.cfg.robot}")
        spec = trainer.spec
        self.tree = log_urdf(self.rec, spec.urdf, spec.package_dirs)

    def start(self, trainer) -> None:
        self._open(trainer.step, trainer)

    def scalars(self, step: int, row: dict) -> None:
        self.rec.set_time("step", sequence=step)
        for k in ("return", "critic_loss", "actor_loss"):
            if k in row:
                self.rec.log(f"train/{k}", rr.Scalars(float(row[k])))

    def evaluation(self, step: int, trainer, row: dict, episode) -> None:
        rec = self.rec
        rec.set_time("step", sequence=step)
        for k in ("success", "rmse", "max_deviation"):
            rec.log(f"eval/{k}", rr.Scalars(float(row[k])))
        actor = trainer.agent.actor
        if hasattr(actor, "biases"):
            log_biases(rec, actor)
        log_rollout(rec, trainer.eval_env, episode, self.tree, actor)
        rec.set_time("step", sequence=step)

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec = None


def inspect_recording(
    policy, actor, spec: robots.RobotSpec, out: str | Path, episodes: int = 1, task=None
) -> list[dict]:
    """`structprior inspect`: rollouts (one per ``episode`` time) and, for GT actors, the biases."""
    from envs import TrackingEnv
    from envs.evaluation import HELD_OUT_SEED, run_episode

    rec = open_recording(out, f"inspect_{spec.name}")
    tree = log_urdf(rec, spec.urdf, spec.package_dirs)
    if actor is not None and hasattr(actor, "biases"):
        log_biases(rec, actor)
    env = TrackingEnv(spec, task)
    rows = []
    for e in range(episodes):
        rec.set_time("episode", sequence=e)
        rows.append(log_rollout(rec, env, run_episode(env, policy, HELD_OUT_SEED + e), tree, actor))
    env.close()
    rec.flush()
    return rows


def read_recording(path: str | Path) -> dict[str, list]:
    """entity path → list of its chunks' record batches, via rerun-sdk's RrdReader."""
    from rerun.chunk import RrdReader

    out = defaultdict(list)
    for chunk in RrdReader(str(path)).stream():
        out[chunk.entity_path].append(chunk.to_record_batch())
    return dict(out)


def tensor_values(batches: list) -> list[np.ndarray]:
    """Every tensor logged to one entity, in row order, as arrays of their logged shapes."""
    out = []
    for rb in batches:
        col = [c for c in rb.schema.names if c.endswith("Tensor:data")]
        for row in rb.column(col[0]).to_pylist() if col else []:
            for t in row or []:
                out.append(np.asarray(t["buffer"], dtype=float).reshape(t["shape"]))
    return out
