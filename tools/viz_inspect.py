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
    episode_length,
    gt_shape,
    gt_views,
    log_biases,
    log_gt_layout,
    log_rollout,
    log_urdf,
    open_recording,
    robot_view,
    task_points,
)


def inspect_blueprint(names, reach: float, layers: int, heads: int, focus: np.ndarray | None = None,
                      episodes: int = 1) -> rrb.Blueprint:
    """Left: the rollouts in 3-D over the episodes table (a row per episode, all in view); right, for a GT
    actor: the attention of the current ``control_step`` per layer, over the fixed biases per layer."""
    robot = robot_view("rollouts", reach, ["+ /**", "- /bias/**", "- /bias_panel/**", "- /attention/**",
                                           "- /attention_panel/**", "- /metrics"], focus)
    table = rrb.TextDocumentView(origin="metrics", name="episodes")
    left = rrb.Vertical(robot, table, row_shares=[6, min(1 + 0.5 * episodes, 4)])
    if not layers:
        return _blueprint(left)
    right = rrb.Vertical(*gt_views(names, layers, heads, attention_first=True), row_shares=[2, 3])
    return _blueprint(rrb.Horizontal(left, right, column_shares=[2, 3]))


def _blueprint(root) -> rrb.Blueprint:
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=CONTROL, state="collapsed", play_state="playing", loop_mode="all"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


def inspect_recording(
    policy, actor, spec: robots.RobotSpec, out: str | Path, episodes: int = 1, task=None, figure: Path | None = None,
    figure_type: str | None = None) -> list[dict]:
    """`structprior inspect`: episode e under ``episodes/episode_e``, played on ``control_step``; with
    ``figure``, the biases figure of :mod:`tools.viz_figure` from the same episodes."""
    from envs import TrackingEnv
    from envs.evaluation import HELD_OUT_SEED, run_episode

    env = TrackingEnv(spec, task)
    try:
        runs = [run_episode(env, policy, HELD_OUT_SEED + e) for e in range(episodes)]
        focus = task_points(runs)
        layers, heads = gt_shape(actor)
        bp = inspect_blueprint(env.chain.names, float(np.sum(env.chain.link_lengths)), layers, heads, focus, episodes)
        rec = open_recording(out, f"inspect_{spec.name}", bp)
        tree = log_urdf(rec, spec.urdf, spec.package_dirs, see_through="rollout")
        if layers:
            log_gt_layout(rec, env.chain.names, layers, heads)
            log_biases(rec, actor, static=True)  # a saved policy's biases are fixed: visible at any time
        rows = [log_rollout(rec, env, ep, tree, actor, f"episodes/episode_{e}", e * episode_length(env))
                for e, ep in enumerate(runs)]
        if figure is not None:
            from tools.viz_figure import write_biases_figure

            write_biases_figure(actor, env.chain.names, runs, figure, figure_type, spec.name)
    finally:
        env.close()
    rec.log("metrics", rr.TextDocument(_episode_table(rows), media_type="text/markdown"), static=True)
    rec.flush()
    return rows


def _episode_table(rows: list[dict]) -> str:
    lines = ["| episode | tracked | success | RMSE mm | max dev mm |", "|---|---|---|---|---|"]
    lines += [f"| {i} | {m.get('tracked', float('nan')):.0f} | {m['success']:.0f} | {m['rmse'] * 1000:.1f} "
              f"| {m['max_deviation'] * 1000:.1f} |" for i, m in enumerate(rows)]
    return "\n".join(lines)
