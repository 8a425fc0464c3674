"""Hostile URDFs and prior files against `structprior build/show` and the loaders (classes 1, 2, 3, 6, 7)."""

from __future__ import annotations

from pathlib import Path

from hostile import Result, case, cli


@case(7)
def build_directory_as_urdf(tmp: Path) -> Result:
    (tmp / "d.urdf").mkdir()
    return cli("structprior", ["build", tmp / "d.urdf"])
