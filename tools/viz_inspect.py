"""`structprior inspect`: one saved policy's episodes on ``control_step``, each in its own subtree,
the biases as fixed tensors, and a table of every episode's metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

import robots
from tools.viz import (
    CONTROL,
    attention_grid,
    bias_grid,
    episode_length,
    gt_shape,
    log_biases,
    log_rollout,
    log_urdf,
    open_recording,
    robot_view,
)


def inspect_blueprint(reach: float, layers: int, heads: int) -> rrb.Blueprint:
    robot = robot_view("rollouts", reach, ["+ /**", "- /bias/**", "- /attention/**", "- /metrics"])
    parts = [rrb.TextDocumentView(origin="metrics", name="episodes")]
    if layers:
        parts = [attention_grid(layers, heads), bias_grid(layers, heads), *parts]
    right = rrb.Vertical(*parts, row_shares=[3, 3, 1][-len(parts):])
    return rrb.Blueprint(
        rrb.Horizontal(robot, right, column_shares=[3, 2] if layers else [4, 1]),
        rrb.TimePanel(timeline=CONTROL, state="collapsed", play_state="playing", loop_mode="all"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


def inspect_recording(
    policy, actor, spec: robots.RobotSpec, out: str | Path, episodes: int = 1, task=None
) -> list[dict]:
    """`structprior inspect`: episode e under ``episodes/episode_e``, played on ``control_step``."""
    from envs import TrackingEnv
    from envs.evaluation import HELD_OUT_SEED, run_episode

    env = TrackingEnv(spec, task)
    layers, heads = gt_shape(actor)
    rec = open_recording(out, f"inspect_{spec.name}", inspect_blueprint(float(np.sum(env.chain.link_lengths)),
                                                                        layers, heads))
    tree = log_urdf(rec, spec.urdf, spec.package_dirs)
    if layers:
        log_biases(rec, actor, static=True)  # a saved policy's biases are fixed: visible at any time
    rows = []
    try:
        for e in range(episodes):
            ep = run_episode(env, policy, HELD_OUT_SEED + e)
            rows.append(log_rollout(rec, env, ep, tree, actor, f"episodes/episode_{e}", e * episode_length(env)))
    finally:
        env.close()
    rec.log("metrics", rr.TextDocument(_episode_table(rows), media_type="text/markdown"), static=True)
    rec.flush()
    return rows


def _episode_table(rows: list[dict]) -> str:
    lines = ["| episode | success | RMSE mm | max dev mm |", "|---|---|---|---|"]
    lines += [f"| {i} | {m['success']:.0f} | {m['rmse'] * 1000:.1f} | {m['max_deviation'] * 1000:.1f} |"
              for i, m in enumerate(rows)]
    return "\n".join(lines)
