"""`train --robot ARM` with no other flag, as a user types it: wall-clock and held-out figures.

    .venv/bin/python benchmarks/bench_default_train.py [--robots iiwa panda ur5 URDF] [--seeds 0 1 2]
        [--out runs/default_train] [--record default_train]

Each (robot, seed) is one ``train --robot R --seed S --threads 1`` in its own process (the default
preset, ``tools.config.DEFAULT_PRESET``), one after the other; a finished run is read, not
retrained. The table: training steps, the process's wall-clock (start-up and evaluations
included), the final held-out PyBullet evaluation (success, RMSE, max deviation) and DLS on the same
targets. Goal (issue 25): success ≥ 0.95 and RMSE ≤ 2 cm within 5 minutes on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from results import recorded

ROOT = Path(__file__).resolve().parents[1]


def run(robot: str, seed: int, out: Path) -> dict:
    """The final evaluation row of ``out`` (trained now unless it finished before), with the wall-clock."""
    done = out / "wall.json"
    if not done.exists():
        cmd = [sys.executable, "-m", "tools.train", "--robot", robot, "--seed", str(seed), "--threads", "1",
               "--out", str(out)]  # fmt: skip
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        done.write_text(json.dumps({"wall_s": time.perf_counter() - t0}))
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x.strip()]
    ref = json.loads((out / "reference.json").read_text())
    return rows[-1] | {"wall": json.loads(done.read_text())["wall_s"], "dls_rmse": ref["rmse"]["mean"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", nargs="+", default=["iiwa", "panda", "ur5"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "default_train")
    ap.add_argument("--record", metavar="NAME", help="write the table into RESULTS.md section NAME")
    args = ap.parse_args()
    results = {(r, s): run(r, s, args.out / f"{Path(r).stem}_seed{s}") for r in args.robots for s in args.seeds}
    with recorded(args.record or "default_train", args.record is not None):
        print("`train --robot ARM --seed S --threads 1`, default preset; final held-out PyBullet evaluation\n")
        print(f"{'robot':<10}{'seed':>5}{'steps':>9}{'wall s':>8}{'success':>9}{'tracked':>8}{'RMSE mm':>9}{'max dev mm':>11}"
              f"{'DLS RMSE mm':>13}{'goal':>6}")  # fmt: skip
        for (robot, seed), r in results.items():
            met = r["success"] >= 0.95 and r["rmse"] <= 0.02 and r["wall"] <= 300
            print(f"{Path(robot).stem:<10}{seed:>5}{r['step']:>9,}{r['wall']:>8.0f}{r['success']:>9.2f}{r.get('tracked', float('nan')):>8.2f}"
                  f"{1000 * r['rmse']:>9.1f}{1000 * r['max_deviation']:>11.1f}{1000 * r['dls_rmse']:>13.1f}"
                  f"{'met' if met else 'no':>6}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
