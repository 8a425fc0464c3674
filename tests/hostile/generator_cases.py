"""Hostile output folders for the arm generator, `python -m robots.procedural OUT` (issue 30): it
never writes through a link or into a non-regular file, never replaces an arm runs may have trained
on unless asked, and checks its flags before it creates anything."""

from __future__ import annotations

import os
from pathlib import Path

from hostile import SECRET, Result, case, cli


def gen(out: Path, *args) -> Result:
    return cli("procedural", [out, "--count", "2", *args])


def _secret_intact(tmp: Path, result: Result) -> str | None:
    return None if (tmp / "secret.txt").read_text() == SECRET else "the file behind the link was overwritten"


@case(10, check=_secret_intact)
def symlink_planted_at_an_arm_name(tmp: Path) -> Result:
    (tmp / "secret.txt").write_text(SECRET)
    (tmp / "arms").mkdir()
    os.symlink(tmp / "secret.txt", tmp / "arms" / "rand_0_0.urdf")
    return gen(tmp / "arms")


@case(10, limit_s=30, isolate=True)
def fifo_planted_at_an_arm_name(tmp: Path) -> Result:
    (tmp / "arms").mkdir()
    os.mkfifo(tmp / "arms" / "rand_0_1.urdf")
    return gen(tmp / "arms")


def _arm_kept(tmp: Path, result: Result) -> str | None:
    return None if (tmp / "arms" / "rand_0_0.urdf").read_text() == "<robot name='mine'/>" else "an arm was replaced"


@case(10, check=_arm_kept)
def another_arm_already_there(tmp: Path) -> Result:
    """An arm file a run may have trained on is not replaced without --overwrite."""
    (tmp / "arms").mkdir()
    (tmp / "arms" / "rand_0_0.urdf").write_text("<robot name='mine'/>")
    return gen(tmp / "arms")


def _same_arms(tmp: Path, result: Result) -> str | None:
    first = (tmp / "first.txt").read_text()
    return None if result.out.strip() == first.strip() else "the second run printed other arms"


@case(10, expect="handled", check=_same_arms)
def the_same_command_twice(tmp: Path) -> Result:
    """The same command again finds the same arms and keeps them (a benchmark's rerun)."""
    r = gen(tmp / "arms", "--seed", "5")
    (tmp / "first.txt").write_text(r.out)
    return gen(tmp / "arms", "--seed", "5")


def _not_created(tmp: Path, result: Result) -> str | None:
    return "the folder was created before the refusal" if (tmp / "arms").exists() else None


@case(10, check=_not_created)
def negative_seed(tmp: Path) -> Result:
    return gen(tmp / "arms", "--seed", "-1")


@case(10, check=_not_created)
def seed_past_the_bound(tmp: Path) -> Result:
    return gen(tmp / "arms", "--seed", str(2**70))


@case(10)
def reach_too_short_for_a_task(tmp: Path) -> Result:
    r = gen(tmp / "arms", "--reach", "0.05", "0.05")
    if r.code == 2 and "--reach" not in r.err:
        return Result(1, err=f"advice does not name --reach: {r.err.strip()}")
    return r
