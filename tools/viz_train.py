"""`train --rerun`: the training recording (``recording.rrd`` in the run directory).

Layout at 1600×900 (the README's screenshot): the arm and the newest evaluation's task on the left
(scrub ``step``: the arm's final pose, the target, the reference and the path of that evaluation;
scrub ``control_step``: every evaluation's rollout plays); on the right the plots — training
scalars, the held-out metrics beside the DLS controller's (grey), α_h and RMS tanh Δ_h per head —
all on one linked ``step`` axis, legends hidden (hover names a series; head h has the same colour in
every plot and in the panel titles); under them one labelled panel per layer: B_h, α_h P and tanh Δ_h
for every head on one colour scale. The evaluations' attention maps are logged
(``attention_panel/…`` on ``control_step``) but not laid out: `structprior inspect` is their view.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from tools.viz import (
    CONTROL,
    STEP,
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
from tools.viz_panels import head_color

EVAL_METRICS = ("success", "tracked", "rmse", "max_deviation")
TRAIN_SCALARS = ("return", "critic_loss", "actor_loss")
TITLES = {"return": "return", "critic_loss": "critic loss", "actor_loss": "actor loss", "success": "success",
          "tracked": "tracked (≤ 2 cm)", "rmse": "RMSE m", "max_deviation": "max dev m"}
POLICY, DLS = [255, 140, 40], [150, 150, 150]


def run_plot(origin: str, name: str, last_step: int | None = None) -> rrb.TimeSeriesView:
    """A plot over the whole run, 0 to ``last_step``: the same x range in every plot, so they line up (linking
    them to the global axis instead shows the collapsed time panel's window), no legend over the curves."""
    end = rrb.TimeRangeBoundary.infinite() if last_step is None else rrb.TimeRangeBoundary.absolute(seq=last_step)
    run = rr.encodings.TimeRange(start=rrb.TimeRangeBoundary.absolute(seq=0), end=end)
    return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=rrb.PlotLegend(visible=False),
                              axis_x=rrb.TimeAxis(view_range=run))


def training_blueprint(names, reach: float, layers: int, heads: int, focus: np.ndarray | None = None,
                       last_step: int | None = None) -> rrb.Blueprint:
    plot = functools.partial(run_plot, last_step=last_step)
    plots = [plot(f"train/{k}", TITLES[k]) for k in TRAIN_SCALARS]
    plots += [plot(f"eval/{k}", TITLES[k]) for k in EVAL_METRICS]
    plots += [plot(f"bias/layer{l}/alpha", f"α_h · layer {l}") for l in range(layers)]
    plots += [plot(f"bias/layer{l}/learned_rms", f"RMS tanh Δ_h · L{l}") for l in range(layers)]
    right = [rrb.Grid(*plots, grid_columns=4, name="training")]
    if layers:  # the biases only: the evaluations' attention is logged too, and `inspect` is where it shows
        right.append(gt_views(names, layers, heads)[0])
    robot = robot_view("evaluation rollouts", reach, ["+ /**", "- /train/**", "- /eval/**", "- /bias/**",
                                                       "- /bias_panel/**", "- /attention/**",
                                                       "- /attention_panel/**"], focus)
    return rrb.Blueprint(
        rrb.Horizontal(robot, rrb.Vertical(*right, row_shares=[5, 6][: len(right)]), column_shares=[2, 3]),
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
        env = trainer.eval_env
        self.dls, focus = _dls_metrics(trainer)
        last = getattr(self.cfg, "total_steps", None)
        bp = training_blueprint(env.chain.names, float(np.sum(env.chain.link_lengths)), layers, heads, focus, last)
        self.rec = open_recording(self.run_dir / name, f"train_{self.cfg.actor}_{self.cfg.robot}", bp)
        spec = trainer.spec
        self.tree = log_urdf(self.rec, spec.urdf, spec.package_dirs, see_through="rollout")
        self._log_styles(layers, heads)
        if layers:
            log_gt_layout(self.rec, env.chain.names, layers, heads)

    def _log_styles(self, layers: int, heads: int) -> None:
        rec = self.rec
        for k in EVAL_METRICS:
            rec.log(f"eval/{k}/policy", rr.SeriesLines(colors=POLICY, names="policy"), static=True)
            rec.log(f"eval/{k}/dls", rr.SeriesLines(colors=DLS, names="DLS"), static=True)
        for l in range(layers):
            for h in range(heads):
                for part in ("alpha", "learned_rms"):
                    rec.log(f"bias/layer{l}/{part}/head{h}", rr.SeriesLines(colors=head_color(h), names=f"head {h}"),
                            static=True)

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
            if k in row:
                rec.log(f"eval/{k}/policy", rr.Scalars(float(row[k])))
            if self.dls is not None and k in self.dls:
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


def _dls_metrics(trainer) -> tuple[dict | None, np.ndarray | None]:
    """The DLS controller's mean held-out metrics (the reference line) and the points its episodes visit
    (where the camera looks); (None, None) if it cannot run."""
    from envs.dls import DLSController
    from envs.evaluation import run_episodes, summarize

    env = trainer.eval_env
    episodes = max(1, int(getattr(trainer.cfg, "eval_episodes", 1)))
    runs = run_episodes(env, DLSController.for_env(env), episodes)
    summary = summarize(r.metrics() for r in runs)
    focus = task_points(runs)
    return {k: summary[k]["mean"] for k in EVAL_METRICS if k in summary}, focus
