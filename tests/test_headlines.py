"""Every study headline of RESULTS.md is regenerable from committed files (issue 26, item 4): for
each results/NAME/ that holds a study's raw per-trial files, the RESULTS.md block NAME is the
study's tables.md, the tables are what its aggregate.json says, and the aggregate's per-run values
and point estimates are those of the raw files. (The bootstrap CIs are rebuilt by
``benchmarks/study_headline.py CONFIG --aggregate-only``, a benchmark: minutes, not a test.)"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from tools.aggregate import METRICS, _g, load_study
from tools.aggregate_report import tables

ROOT = Path(__file__).resolve().parents[1]
HEADLINES = sorted(p.parent.name for p in (ROOT / "results").glob("*/trials") if (p.parent / "study.json").is_file())
CONFIGS = {p.stem for p in (ROOT / "benchmarks" / "studies").glob("*.toml")}


def block(name: str) -> str:
    text = (ROOT / "RESULTS.md").read_text()
    m = re.search(rf"<!-- results:{re.escape(name)} -->\n(.*?)<!-- /results:{re.escape(name)} -->", text, re.S)
    assert m, f"RESULTS.md has no block {name}: run benchmarks/study_headline.py benchmarks/studies/{name}.toml"
    fenced = re.search(r"```text\n(.*?)\n```", m.group(1), re.S)
    assert fenced, f"block {name} holds no table"
    return fenced.group(1)


def test_every_study_config_has_its_committed_headline():
    assert CONFIGS, "benchmarks/studies/ holds no study config"
    assert CONFIGS <= set(HEADLINES), f"no raw results committed for {sorted(CONFIGS - set(HEADLINES))}"


@pytest.mark.parametrize("name", HEADLINES)
def test_the_results_block_is_the_studys_tables(name):
    agg_dir = ROOT / "results" / name / "aggregate"
    committed = (agg_dir / "tables.md").read_text().rstrip("\n")
    assert block(name) == committed
    agg = json.loads((agg_dir / "aggregate.json").read_text())
    assert tables(agg).rstrip("\n") == committed  # the tables say what the aggregate says


@pytest.mark.parametrize("name", HEADLINES)
def test_the_aggregate_is_that_of_the_raw_files(name):
    study = load_study(ROOT / "results" / name)
    agg = json.loads((ROOT / "results" / name / "aggregate" / "aggregate.json").read_text())
    assert not study["missing"] and sorted(t["name"] for t in study["trials"]) == sorted(agg["trials"]["finished"])
    for g in agg["groups"]:
        for actor, finals in g["final"].items():
            runs = sorted((t for t in study["trials"] if (t["robot"], t["task"], t["algo"], t["actor"]) ==
                           (g["robot"], g["task"], g["algo"], actor)), key=lambda t: t["seed"])  # fmt: skip
            for m in METRICS:
                raw = [_g(t["final"].get(m)) for t in runs]
                assert finals[m]["values"] == raw, (name, actor, m)
                v = np.array([x for x in raw if x is not None], dtype=float)
                if len(v):
                    assert finals[m]["iqm"] == pytest.approx(scipy.stats.trim_mean(v, 0.25), rel=1e-5, abs=1e-9)
                    assert finals[m]["mean"] == pytest.approx(v.mean(), rel=1e-5, abs=1e-9)


TUNED = sorted(p.parent.name for p in (ROOT / "results").glob("*/searches") if any(p.glob("*.json")))


def test_the_tuned_report_is_committed():
    assert TUNED, "no results/NAME/searches/: run benchmarks/tuned_report.py"


@pytest.mark.parametrize("name", TUNED)
def test_the_tuned_block_is_its_files(name):
    """benchmarks/tuned_report.py's block: the committed tables.md, and each learner's IQM that of its raw per-seed
    test files (the CIs are rebuilt by ``tuned_report.py --out results/NAME --aggregate-only``)."""
    out = ROOT / "results" / name
    assert block(name) == (out / "tables.md").read_text().rstrip("\n")
    agg = json.loads((out / "aggregate.json").read_text())
    evals = [json.loads(p.read_text()) for p in sorted(out.glob("*/test_eval.json"))]
    learners = {e["learner"] for e in evals}
    assert learners and learners <= set(agg)
    searches = {json.loads(p.read_text())["search"]["name"] for p in (out / "searches").glob("*.json")}
    assert learners == searches  # every reported learner was tuned, every tuned learner reported
    for learner in learners:
        mine = [e for e in evals if e["learner"] == learner]
        assert all(e["targets"] == "test" for e in mine) and len({e["seed"] for e in mine}) == len(mine) >= 5
        rmse = [e["final"]["summary"]["rmse"]["mean"] for e in mine]
        assert agg[learner]["rmse"]["iqm"] == pytest.approx(scipy.stats.trim_mean(rmse, 0.25), rel=1e-5)
        # time to 90 % tracked: each seed's first validation evaluation at tracked ≥ 0.9, else its budget
        times = []
        for e in sorted(mine, key=lambda e: e["seed"]):
            curve = [json.loads(x) for x in (out / f"{learner}_seed{e['seed']}" / "metrics.jsonl").read_text().splitlines()
                     if x.strip()]  # fmt: skip
            hit = next((r for r in curve if r.get("tracked", 0) >= 0.9), curve[-1])
            times.append(hit["train_s"])
        got = agg[learner]["time_to_90_tracked"]
        assert sorted(got["values"]) == pytest.approx(sorted(times), rel=1e-5)  # stored to 6 digits
        assert got["reached"] == sum(any(json.loads(x).get("tracked", 0) >= 0.9 for x in
                                         (out / f"{learner}_seed{e['seed']}" / "metrics.jsonl").read_text().splitlines())
                                     for e in mine)  # fmt: skip


@pytest.mark.parametrize("name", TUNED)
def test_every_tuned_learner_was_evaluated_on_one_clock(name):
    """Issue 26, item 3: every learner's validation curve on the same interval of training seconds, so the
    times to 90 % tracked compare at one resolution (``tuned_report.py --eval-every-s S``)."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from tuned_report import eval_clock  # the report's own reading of a run's config ("15 s" or "N steps")

    clocks = {run.name: eval_clock(run) for run in sorted(p.parent for p in (ROOT / "results" / name).glob("*/test_eval.json"))}
    assert clocks and len(set(clocks.values())) == 1 and next(iter(clocks.values())).endswith(" s"), clocks


@pytest.mark.parametrize("name", ["agnostic_zero_shot", "agnostic_task_space", "agnostic_followable", "agnostic_gain"])
def test_the_zero_shot_block_is_its_files(name):
    """benchmarks/agnostic_report.py's blocks: each table rebuilt from the committed evaluation files, each
    policy evaluated on the validation arms with validation targets and on the test arms with test targets
    (a policy only chosen among, on validation alone: that block only)."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from agnostic_report import ARMS_OF, EXTERNAL, table

    out = ROOT / "results" / name
    assert block(name) == (out / "table.md").read_text().rstrip("\n") == table(out).rstrip("\n")
    if (out / "validation.md").is_file():
        assert block(f"{name}_validation") == (out / "validation.md").read_text().rstrip("\n")
        assert block(f"{name}_validation") == table(out, ("validation",)).rstrip("\n")
    if (out / "external.md").is_file():  # the DH arms, reported after the test pass
        assert block(f"{name}_external") == (out / "external.md").read_text().rstrip("\n")
        assert block(f"{name}_external") == table(out, ("external",)).rstrip("\n")
    for run in sorted(p for p in out.iterdir() if p.is_dir()):
        assert (run / "validation.json").is_file(), run.name
        for targets, arms in ARMS_OF.items():
            if not (run / f"{targets}.json").is_file():
                continue
            doc = json.loads((run / f"{targets}.json").read_text())
            seeds = "test" if targets in EXTERNAL else targets
            assert doc["targets"] == seeds and set(doc["robots"]) == set(arms), (run.name, targets)
            assert all(r["seen"] == (a in doc["trained_on"]) for a, r in doc["robots"].items())
