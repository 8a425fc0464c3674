"""`structprior-tune SEARCH.toml --out DIR`: tune one learner's settings on the validation targets with Ray Tune —
Optuna's TPE sampler proposes settings, ASHA stops the weak trials early — on one budget of
training time, so that every learner of a comparison is tuned alike (issue 26, item 3).

A search file names the learner (robot, actor, preset, algorithm — ``td3``, ``shac``, or Stable-Baselines3's
``sb3_td3`` / ``sb3_sac`` (tools.sb3_learner) — task, simulator, envs), the
budget (``trials`` × ``minutes`` of training time each, evaluations not counted), the evaluation
schedule, the metric and the search space::

    name = "td3_twin"
    robot = "iiwa"
    actor = "gt"
    preset = "quick"
    algo = "td3"
    sim = "kinematic"
    num_envs = 16
    trials = 16
    minutes = 2.0
    eval_every = 1000
    [space]
    "td3.actor_lr" = { log_uniform = [1e-5, 1e-3] }
    "td3.batch_size" = { choice = [128, 256, 512] }

Every trial is an ordinary run (``OUT/trials/TRIAL``, made by ``tools.trainer.make_config``, so a
setting is checked as ``train --set`` checks it), trained in its Ray worker with one torch thread and
evaluated on the validation targets every ``eval_every`` steps (or every ``eval_every_s`` training
seconds, the same clock for learners of different step rates); each evaluation is reported to Tune
with ``train_s`` (training seconds, ASHA's clock). The metric defaults to the held-out RMSE
(minimised): it is continuous, where the share of *tracked* episodes (reported too) ties most trials
of a 10-episode evaluation. ``OUT/tune.json`` holds the search, every trial's settings and every
report, and the best settings — the raw results a comparison commits. The test targets are never
used here: the tuned settings are then reported on them with fresh seeds (``study --targets test``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from structprior.errors import StructPriorError, printable
from structprior.files import atomic_write_text, make_folder
from tools.common import run_cli

KINDS = ("log_uniform", "uniform", "int", "choice")
METRICS = {"rmse": "min", "max_deviation": "min", "tracked": "max", "success": "max", "return": "max"}


@dataclass(frozen=True)
class Search:
    """One learner's tuning: what it is, its budget and its space (see the module docstring)."""

    name: str
    robot: str = "iiwa"
    actor: str = "gt"
    preset: str = "quick"
    algo: str = "td3"
    task: str = "tracking"
    sim: str | None = None  # None: what make_config picks for the algorithm and actor
    num_envs: int | None = None
    trials: int = 16  # settings sampled (TPE), each trained for at most `minutes`
    minutes: float = 2.0  # training minutes per trial (evaluations not counted)
    eval_every: int = 1000
    eval_every_s: float = 0.0  # > 0: evaluate every this many training seconds instead (every learner alike)
    eval_episodes: int = 10
    metric: str = "rmse"
    seed: int = 0  # the trials' training seed, and the sampler's
    space: dict = field(default_factory=dict)
    set: dict = field(default_factory=dict)  # fixed overrides, as train --set takes them

    @classmethod
    def from_file(cls, path: Path) -> Search:
        try:
            d = tomllib.loads(path.read_text())
        except (OSError, UnicodeDecodeError) as exc:
            raise StructPriorError(f"cannot read search file {path}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise StructPriorError(f"search file {path} is not TOML: {exc}") from None
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise StructPriorError(f"search file {path}: unknown setting '{printable(unknown[0], 80)}'; "
                                   f"known: {', '.join(sorted(known))}")  # fmt: skip
        if "name" not in d:
            raise StructPriorError(f"search file {path} has no name (the learner's label, e.g. name = \"td3_twin\")")
        return cls(**d).checked()

    def checked(self) -> Search:
        if not isinstance(self.trials, int) or isinstance(self.trials, bool) or not 1 <= self.trials <= 10_000:
            raise StructPriorError(f"trials must be an integer in [1, 10000], got {printable(repr(self.trials), 80)}")
        if not isinstance(self.minutes, int | float) or not 0 < self.minutes <= 24 * 60:
            raise StructPriorError(f"minutes must be in (0, 1440], got {printable(repr(self.minutes), 80)}")
        from tools.common import test_arms_in

        if arms := test_arms_in(self.robot):
            raise StructPriorError(f"{', '.join(arms)}: test arm(s) (robots.ARM_SETS), kept for a result's final "
                                   "report; tune on the training or validation arms")  # fmt: skip
        if isinstance(self.eval_every_s, bool) or not isinstance(self.eval_every_s, int | float) or not (
                0 <= self.eval_every_s <= 60 * self.minutes):
            raise StructPriorError(f"eval_every_s must be 0 (evaluate every eval_every steps) or a number of training "
                                   f"seconds up to the budget, got {printable(repr(self.eval_every_s), 80)}")  # fmt: skip
        if self.metric not in METRICS:
            raise StructPriorError(f"unknown metric '{printable(str(self.metric), 80)}'; known: {', '.join(METRICS)}")
        if not self.space or not isinstance(self.space, dict):
            raise StructPriorError("the search space is empty: give [space] with at least one setting")
        for key, spec in self.space.items():
            _dimension(key, spec)  # raises on a malformed entry
        if self.sb3:  # an independent learner (tools.sb3_learner): PyBullet, one env, its own settings
            from tools.sb3_learner import check_settings

            if self.sim not in (None, "pybullet") or self.num_envs not in (None, 1):
                raise StructPriorError(f"{self.algo} trains in PyBullet with one env; drop sim and num_envs")
            import robots
            from envs import TASKS

            if self.task not in TASKS:
                raise StructPriorError(f"unknown task '{printable(str(self.task), 80)}'; known: {', '.join(TASKS)}")
            robots.resolve(self.robot)  # one line naming an unknown robot
        first = {k: _first(v) for k, v in self.space.items()}
        # every value a trial may draw is checked before Ray starts: a range's two ends, a choice's every
        # option (a bad one would otherwise fail trial after trial, each in its own worker)
        for key, spec in self.space.items():
            for value in _extremes(spec):
                params = first | {key: value}
                if self.sb3:
                    check_settings(self.algo, self.set | params)
                else:
                    self.config(params)
        return self

    @property
    def sb3(self) -> bool:
        from tools.sb3_learner import ALGOS

        return self.algo in ALGOS

    def config(self, params: dict):
        """The whole run config of one trial with ``params`` (a dict of config keys)."""
        from tools.trainer import make_config

        over = self.set | params | {"eval_every": self.eval_every, "eval_every_s": self.eval_every_s,
                                    "eval_episodes": self.eval_episodes,
                                    "checkpoint_every": 10**12, "seed": self.seed}  # fmt: skip
        return make_config(self.robot, self.actor, preset_name=self.preset, algo=self.algo, task=self.task,
                           sim=self.sim, num_envs=self.num_envs, device="cpu", overrides=over)  # fmt: skip


def _dimension(key: str, spec):
    """Ray Tune's distribution of one ``[space]`` entry, or one line naming what is wrong."""
    from ray import tune

    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in KINDS:
        raise StructPriorError(f"space {printable(key, 80)}: give one of {', '.join(KINDS)}, "
                               f"e.g. {{ log_uniform = [1e-5, 1e-3] }}; got {printable(repr(spec), 80)}")  # fmt: skip
    kind, v = next(iter(spec.items()))
    if kind == "choice":
        if not isinstance(v, list) or not v:
            raise StructPriorError(f"space {printable(key, 80)}: choice takes a non-empty list")
        return tune.choice(v)
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int | float) and math.isfinite(x) for x in v)
            and v[0] < v[1]):  # fmt: skip
        raise StructPriorError(f"space {printable(key, 80)}: {kind} takes [low, high] with low < high, "
                               f"got {printable(repr(v), 80)}")  # fmt: skip
    if kind == "log_uniform":
        if v[0] <= 0:
            raise StructPriorError(f"space {printable(key, 80)}: log_uniform needs low > 0, got {v[0]}")
        return tune.loguniform(*v)
    return tune.randint(int(v[0]), int(v[1]) + 1) if kind == "int" else tune.uniform(*v)


def _extremes(spec: dict) -> list:
    kind, v = next(iter(spec.items()))
    return list(v) if kind == "choice" else [int(x) for x in v] if kind == "int" else list(v)


def _first(spec: dict):
    kind, v = next(iter(spec.items()))
    return v[0] if kind != "int" else int(v[0])


class _Report:
    """A training-loop callback: every held-out evaluation goes to Ray Tune (ASHA reads train_s)."""

    def evaluation(self, step: int, loop, row: dict, episode) -> None:
        from ray import tune

        keys = ("rmse", "max_deviation", "tracked", "success", "return")
        tune.report({"step": step, "train_s": row["train_s"], **{k: row[k] for k in keys if k in row}})


def _trial(params: dict, search: dict, out: str) -> None:
    """One Ray Tune trial: a run of the search's learner with ``params``, for at most ``minutes``."""
    from ray import tune

    from tools.common import set_threads
    from tools.trainer import build_trainer

    set_threads(1)
    s = Search(**search)
    run_dir = Path(out) / "trials" / tune.get_context().get_trial_id()
    run_dir.mkdir(parents=True, exist_ok=True)
    if s.sb3:
        from tools.sb3_learner import train_sb3

        keys = ("rmse", "max_deviation", "tracked", "success", "return")
        atomic_write_text(run_dir / "config.json", json.dumps({"search": search, "params": params}, indent=1))
        train_sb3(s.algo, s.set | params, s.robot, s.task, s.seed, s.minutes, s.eval_every, s.eval_episodes, run_dir,
                  lambda row: tune.report({"step": row["step"], "train_s": row["train_s"],
                                           **{k: row[k] for k in keys if k in row}}),
                  eval_every_s=s.eval_every_s)  # fmt: skip
        return
    cfg = s.config(params)
    atomic_write_text(run_dir / "config.json", json.dumps(cfg.to_dict(), indent=1))
    trainer = build_trainer(cfg, run_dir, [_Report()])
    trainer.time_limit_s = 60 * s.minutes
    try:
        trainer.train()
    finally:
        trainer.close()


def tune_search(search: Search, out: Path, workers: int = 2) -> dict:
    """Run the search on a local Ray with ``workers`` CPUs; writes and returns OUT/tune.json's content."""
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.optuna import OptunaSearch

    from tools.study_trial import ray_session

    make_folder(out, f"--out {out}", "pick another --out")
    mode, budget = METRICS[search.metric], 60 * search.minutes
    space = {k: _dimension(k, v) for k, v in search.space.items()}
    with ray_session(None, workers, 1.0, 0.0):
        tuner = tune.Tuner(
            tune.with_resources(tune.with_parameters(_trial, search=asdict(search), out=str(out.absolute())), {"cpu": 1}),
            param_space=space,
            tune_config=tune.TuneConfig(
                metric=search.metric, mode=mode, num_samples=search.trials, max_concurrent_trials=workers,
                search_alg=OptunaSearch(seed=search.seed),
                scheduler=ASHAScheduler(time_attr="train_s", max_t=budget, grace_period=budget / 4, reduction_factor=2),
            ),  # fmt: skip
            run_config=tune.RunConfig(name=search.name, storage_path=str((out / "ray").absolute()), verbose=0),
        )
        grid = tuner.fit()
    trials = []
    for r in grid:
        reports = [] if r.metrics_dataframe is None else r.metrics_dataframe.to_dict("records")
        keep = ("step", "train_s", "rmse", "max_deviation", "tracked", "success", "return")
        trials.append({"params": r.config, "error": None if r.error is None else str(r.error).splitlines()[0],
                       "reports": [{k: _plain(x[k]) for k in keep if k in x} for x in reports]})  # fmt: skip
    scored = [t for t in trials if t["reports"]]
    if not scored:
        raise StructPriorError(f"no trial of {search.name} reported an evaluation; see {out / 'ray'}")
    sign = 1 if mode == "min" else -1
    best = min(scored, key=lambda t: sign * t["reports"][-1][search.metric])
    doc = {"schema": "structprior.tune", "version": 1, "search": asdict(search),
           "budget": {"trials": search.trials, "minutes_each": search.minutes, "scheduler": "ASHA on train_s",
                      "sampler": "Optuna TPE"},
           "best": {"params": best["params"], "final": best["reports"][-1]}, "trials": trials}  # fmt: skip
    atomic_write_text(out / "tune.json", json.dumps(doc, indent=1))
    return doc


def _plain(x):
    return None if isinstance(x, float) and not math.isfinite(x) else (x.item() if hasattr(x, "item") else x)


def _main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="structprior-tune", description=__doc__.split("\n")[0])
    p.add_argument("search", type=Path, metavar="SEARCH.toml")
    p.add_argument("--out", type=Path, required=True, help="folder for the trials and tune.json")
    p.add_argument("--workers", type=int, default=2, help="trials at a time (one CPU each)")
    args = p.parse_args(argv)
    if not 1 <= args.workers <= 1024:
        raise StructPriorError(f"--workers must be in [1, 1024], got {args.workers}")
    doc = tune_search(Search.from_file(args.search), args.out, args.workers)
    best = doc["best"]
    print(f"{doc['search']['name']}: best of {len(doc['trials'])} trials {best['params']}: "
          f"{doc['search']['metric']} {best['final'][doc['search']['metric']]:.4g}; wrote {args.out / 'tune.json'}")
    return 0


main = run_cli(_main, "structprior-tune")

if __name__ == "__main__":
    sys.exit(main())
