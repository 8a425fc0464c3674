"""What a study commits (issue 26, item 4): the study without its checkpoints, copied to a results
folder from which ``study RESULTS --aggregate-only`` rebuilds every table and figure."""

from __future__ import annotations

import shutil
from pathlib import Path

from agents.runlog import read_json
from structprior.errors import StructPriorError


def check_results_dir(study_dir: Path, results: Path) -> None:
    """``--results`` is a folder of its own: not the study, nor inside or above it (the copy would
    write over the files it reads), and not a file. Checked before anything is written."""
    res, study = results.resolve(), study_dir.resolve()
    if res == study or study in res.parents or res in study.parents:
        raise StructPriorError(f"--results {results} is the study folder, inside it or above it; "
                               "give a folder of its own (e.g. results/NAME)")  # fmt: skip
    if results.exists() and not results.is_dir():
        raise StructPriorError(f"--results {results} is a file; give a folder")


RAW_FILES = ("config.json", "metrics.jsonl", "reference.json", "study_eval.json")  # per trial: all aggregate reads


def copy_results(study_dir: Path, results: Path) -> None:
    """The study without its checkpoints into ``results``: study.json, timing.json, each finished
    trial's :data:`RAW_FILES` and the aggregate — a folder that ``study RESULTS --aggregate-only``
    rebuilds the aggregate from (issue 26: every headline regenerable from committed files)."""
    from tools.study_plan import STUDY_FILE, trial_dir

    if results.exists() and not results.is_dir():
        raise StructPriorError(f"--results {results} is a file; give a folder")
    files = [study_dir / STUDY_FILE, study_dir / "timing.json"]
    for name in read_json(study_dir / STUDY_FILE)["trials"]:
        files += [trial_dir(study_dir, name) / f for f in RAW_FILES]
    files += sorted(f for f in (study_dir / "aggregate").rglob("*") if f.is_file())
    for f in files:
        if f.is_file() and not f.is_symlink():
            dst = results / f.relative_to(study_dir)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, dst)
