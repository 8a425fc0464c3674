"""Seconds `structprior build` takes on serial chains of 50 to 2000 joints (issue 10, class 2).

Chain extraction composes each joint's transform once along the base → ee path, so it is O(N);
the prior's matrices are N×N (method §2), so building and writing them is O(N²) — at 2000 joints
the JSON holds 20 M numbers and writing it dominates. Before the fix, extraction alone took 32 s at
200 joints and did not finish in 120 s at 2000 (yourdfpy re-multiplied the path for every frame).

.venv/bin/python benchmarks/bench_chain.py [--sizes 50 200 1000 2000] [--record]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
import time
from pathlib import Path

from results import recorded

from structprior import build_prior, extract_chain
from tools.structprior_cli import main as structprior_main


def serial_urdf(n: int) -> str:
    """An n-joint revolute chain, 10 cm between joints, ±1 rad limits."""
    links = [f'<link name="l{i}"/>' for i in range(n + 1)]
    joints = [
        f'<joint name="j{i}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
        f'<origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>'
        f'<limit lower="-1" upper="1" effort="10" velocity="1"/></joint>'
        for i in range(n)
    ]
    return '<?xml version="1.0"?>\n<robot name="chain">\n' + "\n".join(links + joints) + "\n</robot>\n"


def timed(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def bench(n: int, folder: Path) -> tuple[float, float, float, float, float]:
    """(URDF KB, extract_chain s, build_prior s, `structprior build` s, prior JSON MB) for n joints."""
    urdf = folder / f"chain{n}.urdf"
    urdf.write_text(serial_urdf(n))
    t_chain, chain = timed(lambda: extract_chain(urdf))
    t_prior, _ = timed(lambda: build_prior(chain))
    out = folder / f"chain{n}.prior.json"
    with contextlib.redirect_stdout(io.StringIO()):
        t_build, code = timed(lambda: structprior_main(["build", str(urdf), "--out", str(out)]))
    if code != 0:
        raise SystemExit(f"structprior build failed on {n} joints (exit code {code})")
    return urdf.stat().st_size / 1024, t_chain, t_prior, t_build, out.stat().st_size / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[50, 200, 1000, 2000])
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    with recorded("bench_chain", args.record), tempfile.TemporaryDirectory() as tmp:
        print(f"{'joints':>7}{'URDF KB':>9}{'extract s':>11}{'prior s':>9}{'build s':>9}{'JSON MB':>9}")
        for n in args.sizes:
            kb, t_chain, t_prior, t_build, mb = bench(n, Path(tmp))
            print(f"{n:>7}{kb:>9.0f}{t_chain:>11.3f}{t_prior:>9.3f}{t_build:>9.2f}{mb:>9.1f}")


if __name__ == "__main__":
    main()
