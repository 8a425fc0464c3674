"""Every setting of a run, read from its one declaration: ``train --settings`` and docs/reference.md.

A setting is a field of one of the config dataclasses (:data:`SECTIONS`): its name, type and
default are the field's, its one line of help is the comment on (or the comment lines just above)
its declaration, and its allowed values come from the section's check table (the same one
``__post_init__`` enforces). Nothing here restates a setting, so the reference cannot drift from
the code; ``tests/test_settings.py`` keeps every field documented and docs/reference.md current:

    .venv/bin/python -m tools.settings --markdown > docs/reference.md
"""

from __future__ import annotations

import argparse
import ast
import functools
import inspect
import io
import math
import sys
import textwrap
import tokenize
from dataclasses import MISSING, dataclass, fields

from agents.config import NetConfig, Range, SHACConfig, TD3Config
from envs.task import FIELD_RULES, VARIANT_FIELDS, TaskConfig
from tools.config import DEFAULT_PRESET, PRESETS, RunConfig

# (--set prefix, dataclass); run fields are bare keys
SECTIONS = (("", RunConfig), ("net", NetConfig), ("td3", TD3Config), ("task", TaskConfig), ("shac", SHACConfig))
ROBOT_KEYS = ("home", "target_low", "target_high", "velocity_bound", "ee", "base")  # robots.resolve overrides


@dataclass(frozen=True)
class Setting:
    key: str  # as --set takes it: "seed", "td3.tau", "task.w_goal"
    kind: str
    default: object  # the preset's value
    allowed: str
    help: str


def field_help(cls) -> dict[str, str]:
    """Field name → the comment on its declaration line, else the comment lines right above it."""
    src = textwrap.dedent(inspect.getsource(cls))
    comments = {t.start[0]: t.string.lstrip("#").strip() for t in tokenize.generate_tokens(io.StringIO(src).readline)
                if t.type == tokenize.COMMENT}  # fmt: skip
    out = {}
    for node in ast.parse(src).body[0].body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            line, above = node.lineno, []
            while line - 1 - len(above) in comments and line - 1 - len(above) not in _code_lines(src):
                above.insert(0, comments[line - 1 - len(above)])
            out[node.target.id] = comments.get(node.end_lineno) or " ".join(above)
    return out


def _code_lines(src: str) -> set[int]:
    """Lines that hold code (a trailing comment there belongs to that code, not to the next field)."""
    layout = (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT)
    return {t.start[0] for t in tokenize.generate_tokens(io.StringIO(src).readline) if t.type not in layout}


def _task_rule(name: str) -> str:
    if name == "variant":
        return "one of: " + ", ".join(VARIANT_FIELDS) + " (name the task whole: --task)"
    kind, low, high = FIELD_RULES[name]
    if kind == "bool":
        return "true or false"
    if kind in ("trajectory", "timing"):
        from envs.trajectory import FAMILIES, FILE_SUFFIXES, TIMINGS

        if kind == "timing":
            return "one of: " + ", ".join(TIMINGS)
        return f"comma-separated {', '.join(FAMILIES)}, or a {'/'.join(FILE_SUFFIXES)} file"
    lo = "" if low == -math.inf else (f"> {low:g}" if kind == "positive" else f"≥ {low:g}")
    hi = "" if high == math.inf else f"≤ {high:g}"
    return " and ".join(p for p in (lo, hi) if p) or "any finite number"


def allowed(prefix: str, f, default) -> str:
    """The values a setting accepts, as its declaration (``agents.config.setting``) states them."""
    if prefix == "task":
        return _task_rule(f.name)
    rule = f.metadata.get("allowed")
    if isinstance(rule, tuple):
        return "one of: " + ", ".join(rule)
    if isinstance(rule, Range):
        return rule.text()
    if isinstance(rule, str):
        return rule
    if isinstance(default, bool):
        return "true or false"
    return "written by train" if prefix == "" else ""


def settings(preset: str = DEFAULT_PRESET) -> list[Setting]:
    """Every --set key with the preset's value, its allowed values and its help."""
    base = PRESETS[preset]
    out = []
    for prefix, cls in SECTIONS:
        helps, values = field_help(cls), base if not prefix else getattr(base, prefix)
        for f in fields(cls):
            if prefix == "" and f.name in dict(SECTIONS):
                continue
            value = getattr(values, f.name)
            kind = type(f.default if f.default is not MISSING else value).__name__
            out.append(Setting(f"{prefix}.{f.name}" if prefix else f.name, kind, value, allowed(prefix, f, value),
                               helps.get(f.name, "")))  # fmt: skip
    return out


@functools.cache
def _by_key(preset: str) -> dict[str, Setting]:
    return {s.key: s for s in settings(preset)}  # reading the declarations' source takes ~0.2 s: once


def flag_help(key: str, preset: str = DEFAULT_PRESET, default: str | None = None) -> str:
    """A command-line flag's help for the config key it sets: the key's own help and allowed values,
    read from its declaration (so ``train --help`` and ``study --help`` say what ``--settings`` says).
    ``default`` replaces "the preset's" where the command picks the value (a study's shared settings)."""
    s = _by_key(preset)[key]
    said = default if default is not None else f"the preset's, {_shown(s.default)} in {preset}"
    return f"{s.help} [{s.allowed}; {key}, default: {said}]"


SETTING = "setting:"  # a flag's help "setting:KEY" (or "setting:KEY=DEFAULT") is KEY's own, filled in when shown


def setting_help(key: str, default: str | None = None) -> str:
    """The help placeholder of a flag that sets ``key`` (:class:`SettingsHelp` fills it in)."""
    return SETTING + key + ("" if default is None else "=" + default)


class SettingsHelp(argparse.HelpFormatter):
    """Help text of flags that set one config key each, read from the key's declaration only when
    ``--help`` is shown (reading the declarations costs ~0.2 s, which every ``train`` would pay)."""

    def _get_help_string(self, action):
        h = action.help
        if not (isinstance(h, str) and h.startswith(SETTING)):
            return h
        key, sep, default = h[len(SETTING):].partition("=")
        return flag_help(key, default=default if sep else None).replace("%", "%%")


def _shown(v) -> str:
    return "null" if v is None else str(v).lower() if isinstance(v, bool) else repr(v) if isinstance(v, str) else str(v)


def _cell(s: str) -> str:
    return s.replace("|", "\\|")  # a bar inside a Markdown table cell ends the cell


def text(preset: str = DEFAULT_PRESET) -> str:
    rows = settings(preset)
    width = max(len(s.key) for s in rows)
    lines = [
        f"settings of preset {preset} (train --settings --preset NAME for another); change any with --set KEY=VALUE"
    ]
    for s in rows:
        lines.append(f"{s.key:<{width}}  {_shown(s.default):<12}  {s.help}" + (f"  [{s.allowed}]" if s.allowed else ""))
    lines.append(
        f"{'robot.' + '|'.join(ROBOT_KEYS):<{width}}  derived       the robot's spec fields (README: Any URDF)"
    )
    return "\n".join(lines)


def markdown() -> str:
    names = list(PRESETS)
    per = {p: {s.key: s for s in settings(p)} for p in names}
    head = ["# Settings reference", "",
            "Generated by `python -m tools.settings --markdown` from the config dataclasses' declarations",
            "(tests/test_settings.py keeps it current). Every key works as `train --set KEY=VALUE`; run fields",
            "are bare, the others dotted. Columns: each preset's value (`train --preset NAME`; "
            f"`{DEFAULT_PRESET}` is the default), what the check accepts, and the help.", ""]  # fmt: skip
    for prefix, cls in SECTIONS:
        keys = [k for k in per[names[0]] if (k.split(".")[0] if "." in k else "") == prefix]
        head += [f"## {prefix + '.*' if prefix else 'run'} ({cls.__name__})", "",
                 "| key | " + " | ".join(names) + " | allowed | help |", "|---" * (len(names) + 3) + "|"]  # fmt: skip
        for k in keys:
            s = per[names[0]][k]
            vals = " | ".join(f"`{_shown(per[p][k].default)}`" for p in names)
            head.append(f"| `{k}` | {vals} | {_cell(s.allowed)} | {_cell(s.help)} |")
        head.append("")
    keys = "`, `".join("robot." + k for k in ROBOT_KEYS)
    head += ["## robot.*", "", f"`{keys}`: override the robot's derived spec (home pose, target box,",
             "velocity bound) or its chain's end links; README, Any URDF.", ""]  # fmt: skip
    return "\n".join(head)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.settings", description=__doc__.split("\n")[0])
    ap.add_argument("--markdown", action="store_true", help="the docs/reference.md text")
    ap.add_argument("--preset", choices=list(PRESETS), default=DEFAULT_PRESET)
    args = ap.parse_args(argv)
    print(markdown() if args.markdown else text(args.preset))
    return 0


if __name__ == "__main__":
    sys.exit(main())
