"""Goal targets of the task: reachable by construction (FK of in-limits configurations), inside the
target box and away from home. Split from :mod:`envs.task`, which re-exports every name here."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from envs.reward import _norm

if TYPE_CHECKING:
    from envs.task import TaskConfig

TARGET_BATCH = 256  # FK samples per target-sampling round


def target_ok(cfg: TaskConfig, p, box_low, box_high, home_ee):
    """A target is inside the box and at least ``min_target_distance`` from home (no trivial episode)."""
    in_box = (p >= box_low).all(-1) & (p <= box_high).all(-1)
    return in_box & (_norm(p - home_ee) >= cfg.min_target_distance)


def sample_targets(
    cfg: TaskConfig, k: int, draw: Callable[[int], Any], fk: Callable[[Any], Any], box_low, box_high, home_ee
):
    """k reachable targets: FK of uniform in-limits configurations (``draw(m)`` → (m, N)) that pass
    :func:`target_ok`, in draw order. Reachable by construction; a box that no sample lands in is
    reported instead of looping forever."""
    found, have = [], 0
    for _ in range(math.ceil(cfg.max_target_tries / TARGET_BATCH)):
        p = fk(draw(max(4 * (k - have), TARGET_BATCH)))
        p = p[target_ok(cfg, p, box_low, box_high, home_ee)][: k - have]
        found.append(p)
        have += len(p)
        if have == k:
            return torch.cat(found) if isinstance(p, torch.Tensor) else np.concatenate(found)
    raise ValueError(
        f"target box {_fmt(box_low)}–{_fmt(box_high)} is unreachable: none of {cfg.max_target_tries} in-limits "
        f"configurations lands inside it ≥ {cfg.min_target_distance} m from home; choose a box in the workspace"
    )


def _fmt(v) -> str:
    return "(" + ", ".join(f"{float(x):.3g}" for x in v) + ")"
