"""Named layouts of flat observation vectors: which slice of ``s`` is which quantity.

An environment declares its observation as an :class:`ObsLayout` (fields with sizes, units and
meanings); every consumer — node-feature encoders, controllers, metrics, trainers — reads fields
by name (``layout.get(s, "p_ee")``) instead of index arithmetic, so adding a field is a change
in one place. The layout is plain data (``to_dict``/``from_dict``), so it travels with a trained
policy. It works on numpy arrays and torch tensors alike (fields are slices of the last axis).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from structprior.errors import StructPriorError


@dataclass(frozen=True)
class ObsField:
    """One named block of the observation: ``size`` consecutive entries with a unit."""

    name: str
    size: int
    unit: str
    meaning: str


@dataclass(frozen=True)
class ObsLayout:
    """An ordered tuple of :class:`ObsField`; the observation is their concatenation."""

    fields: tuple[ObsField, ...]

    def __post_init__(self):
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise StructPriorError(f"observation layout repeats a field name: {names}")
        if any(f.size <= 0 for f in self.fields):
            raise StructPriorError(f"observation fields must have positive sizes: {self.fields}")

    @cached_property
    def slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for f in self.fields:
            out[f.name] = slice(start, start + f.size)
            start += f.size
        return out

    @property
    def dim(self) -> int:
        return sum(f.size for f in self.fields)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def __contains__(self, name: str) -> bool:
        return name in self.slices

    def slice(self, name: str) -> slice:
        try:
            return self.slices[name]
        except KeyError:
            raise KeyError(f"observation has no field '{name}'; fields: {', '.join(self.names)}") from None

    def get(self, obs, name: str):
        """The field ``name`` of one observation (D,) or a batch (..., D), as a view."""
        return obs[..., self.slice(name)]

    def require(self, *names: str) -> None:
        """Fail with one line when a consumer needs fields this layout lacks."""
        missing = [n for n in names if n not in self]
        if missing:
            raise StructPriorError(
                f"observation layout lacks field(s) {', '.join(missing)} (has {', '.join(self.names)})"
            )

    def table(self) -> str:
        """Gymnasium-style Markdown table: index range, field, size, unit, meaning."""
        rows = ["| index | field | size | unit | meaning |", "|---|---|---|---|---|"]
        for f in self.fields:
            s = self.slices[f.name]
            rows.append(f"| {s.start}–{s.stop - 1} | `{f.name}` | {f.size} | {f.unit} | {f.meaning} |")
        return "\n".join(rows)

    def to_dict(self) -> dict:
        return {"fields": [vars(f).copy() for f in self.fields]}

    @classmethod
    def from_dict(cls, d: dict) -> ObsLayout:
        try:
            fields = [ObsField(str(f["name"]), int(f["size"]), str(f["unit"]), str(f["meaning"])) for f in d["fields"]]
            return cls(tuple(fields))
        except (KeyError, TypeError, ValueError) as exc:
            raise StructPriorError(f"not an observation layout ({exc!r})") from None
