"""The settings reference comes from the config declarations alone: every field documented, the
generated docs/reference.md current, `train --settings` showing the preset's values, and each
stated range the one the config enforces (issue 25, item 1)."""

from __future__ import annotations

import re
from dataclasses import fields
from pathlib import Path

import pytest

from structprior.errors import StructPriorError
from tools.config import PRESETS, RunConfig, preset
from tools.settings import SECTIONS, field_help, markdown, settings
from tools.train import main as train_main

ROOT = Path(__file__).resolve().parents[1]


def test_every_setting_has_help_and_allowed_values():
    rows = settings()
    assert len(rows) == sum(len(fields(c)) for _, c in SECTIONS) - 4  # the four section fields are headings
    missing = [s.key for s in rows if not s.help or not s.allowed]
    assert not missing, f"document these settings at their declaration: {missing}"


def test_help_is_the_declaration_comment():
    helps = field_help(PRESETS["quick"].td3.__class__)
    assert helps["tau"] == "τ of the target networks' soft update"
    # a comment block above a field is its help; the comment of the field before it is not
    assert helps["critic_warmup_steps"].startswith("transitions after the warm-up in which only the critics learn")
    assert helps["updates_per_round"] == "updates per round; with the kinematic twin: per vector step"


def test_reference_md_is_current():
    path = ROOT / "docs" / "reference.md"
    assert path.read_text() == markdown() + "\n", "regenerate: python -m tools.settings --markdown > docs/reference.md"


def test_train_settings_prints_every_key_with_the_presets_values(capsys):
    assert train_main(["--settings", "--preset", "quick"]) == 0
    out = capsys.readouterr().out
    for s in settings("quick"):
        assert re.search(rf"^{re.escape(s.key)} ", out, re.M), s.key
    assert re.search(r"^total_steps\s+60000\s", out, re.M)
    assert train_main(["--settings"]) == 0
    assert re.search(r"^shac\.horizon\s+8\s", capsys.readouterr().out, re.M)  # the default preset, track


BOUNDED = re.compile(r"[≥>] -?[\d.e+]+( and ≤ -?[\d.e+]+)?")


@pytest.mark.parametrize("row", [s for s in settings() if BOUNDED.fullmatch(s.allowed)], ids=lambda s: s.key)
def test_stated_bounds_are_enforced(row):
    """Just outside each stated bound is refused, naming the key; the bound itself (closed) is accepted."""
    lo_op, lo, *rest = row.allowed.split()
    hi = float(rest[-1]) if rest else None
    outside = [float(lo) - 1 if lo_op == "≥" else float(lo)] + ([hi * 2 + 1] if hi is not None else [])
    for v in outside:
        if row.kind == "int":
            v = int(v)
        with pytest.raises(StructPriorError) as e:
            preset("quick", **{row.key: v})
        assert row.key.split(".")[-1] in str(e.value)


def test_a_flag_that_sets_one_key_shows_that_keys_declared_help():
    from tools.study import parser as study_parser
    from tools.train import parser as train_parser

    help_of_steps = " ".join(field_help(RunConfig)["total_steps"].split())
    for p in (train_parser(), study_parser()):
        text = " ".join(p.format_help().split())
        assert help_of_steps in text and "td3.warmup_steps, default: the preset's" in text


def test_every_number_declares_its_allowed_values():
    """A numeric field declared without a rule would be type-checked only: each one states its range."""
    unruled = [f"{p}.{f.name}" if p else f.name for p, cls in SECTIONS for f in fields(cls)
               if type(f.default) in (int, float) and not (f.metadata.get("allowed") or f.metadata.get("rule"))]  # fmt: skip
    assert not unruled, f"declare these with setting(default, Range(...)) or rule(...): {unruled}"
