"""A trained ugt-task run without its null-space motion: ``…/NAME/multi`` → ``…/NAME_nonull/multi``, the
same checkpoint with ``net.null_space`` false (RESULTS.md ``agnostic_followable``: the learned null-space
motion drives unseen arms' joints into their limits; evaluated without it, the same policies track more).

    .venv/bin/python benchmarks/drop_null_space.py runs/procedural/recipe_C_a11_s11-task_100000_f/multi

``--hand-head-off`` (→ ``…/NAME_ponly/multi``) also zeroes the hand head's last layer: what is left is the
learned feedback gain through each arm's Jacobian, v = k ref_err — the ablation that shows what the learned
hand command adds to a proportional controller (RESULTS.md ``agnostic_gain``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_checkpoint  # noqa: E402
from structprior.errors import StructPriorError  # noqa: E402
from structprior.files import atomic_write_text  # noqa: E402
from tools.common import run_cli  # noqa: E402


def drop_null_space(run: Path, hand_head_off: bool = False) -> Path:
    ck = load_checkpoint(run / CHECKPOINT_NAME)  # digest, finite values checked
    if ck["config"]["actor"] != "ugt-task":
        raise StructPriorError(f"{run} is a run of actor '{ck['config']['actor']}'; only ugt-task has a null-space motion")
    ck["config"]["net"]["null_space"] = False
    if hand_head_off:
        actor = ck["agent"]["actor"]
        for key in ("hand_head.2.weight", "hand_head.2.bias"):
            actor[key] = actor[key] * 0.0
    out = run.parent.parent / f"{run.parent.name}_{'ponly' if hand_head_off else 'nonull'}" / run.name
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out / CHECKPOINT_NAME, {k: v for k, v in ck.items() if k != "digest"})
    atomic_write_text(out / "config.json", json.dumps(ck["config"], indent=1))
    return out


def _main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    off = "--hand-head-off" in args
    for run in (a for a in args if a != "--hand-head-off"):
        print(drop_null_space(Path(run), off))
    return 0


main = run_cli(_main, "drop_null_space")

if __name__ == "__main__":
    sys.exit(main())
