"""Screenshots of each kind of recording, taken with the real Rerun viewer (the README's pictures).

    python -m tools.screenshots --out docs/img             # prior, a 40k-step SHAC GT run (~1 min), inspect of it
    python -m tools.screenshots --algo td3 --train-steps 8000 --run runs/iiwa_gt_quick_tracking_seed0 --out docs/img

Makes ``prior.rrd`` (``structprior build ROBOT --rerun``), a training recording (``train --rerun``
of GT on the tracking task in the twin, by ``--algo``, ``--train-steps`` long) and an ``inspect`` recording of
``--run`` (default: that fresh run) with its ``--figure`` (``biases_figure.png``), then opens each in the native
viewer with ``rerun FILE
--screenshot-to PNG`` on a virtual X screen. No clicks: what the PNG shows is what a user sees on
opening the file with its saved blueprint.

Needs Xvfb and a Vulkan driver (Debian: ``apt-get install xvfb mesa-vulkan-drivers``; the
viewer's GL fallback does not start headless). Not part of the test suite.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from structprior.errors import StructPriorError
from tools.common import run_cli

VIEWER = Path(sys.executable).with_name("rerun")
WINDOW = "1600x900"


def check_tools() -> None:
    if shutil.which("Xvfb") is None:
        raise StructPriorError("Xvfb not found; install it (Debian: apt-get install xvfb mesa-vulkan-drivers)")
    if not VIEWER.exists():
        raise StructPriorError(f"the Rerun viewer is not at {VIEWER}; install rerun-sdk in this environment")


class VirtualScreen:
    """An Xvfb display for the lifetime of a ``with`` block."""

    def __init__(self, display: str = ":97"):
        self.display, self.proc = display, None

    def __enter__(self) -> str:
        self.proc = subprocess.Popen(
            # wider than the window (3200 px: the viewer renders at 2x): X puts the pointer at the centre, outside
            # the viewer (a pointer over a view shows a hover tooltip in the screenshot)
            ["Xvfb", self.display, "-screen", "0", "7200x2400x24"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        time.sleep(1.5)
        if self.proc.poll() is not None:
            raise StructPriorError(f"Xvfb could not start on display {self.display}; is another server using it?")
        return self.display

    def __exit__(self, *exc) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)


def screenshot(rrd: Path, png: Path, display: str, timeout_s: float = 180) -> None:
    """Open ``rrd`` in the native viewer and save what it shows (RUST_LOG=error: no warning toasts)."""
    env = {**os.environ, "DISPLAY": display, "RUST_LOG": "error"}
    cmd = [str(VIEWER), str(rrd), "--screenshot-to", str(png), "--window-size", WINDOW]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
    if p.returncode != 0 or not png.exists():
        tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or ["no output"]
        raise StructPriorError(f"the viewer made no screenshot of {rrd} (exit {p.returncode}): {tail[0]}")


def halve(png: Path) -> None:
    """The viewer renders at 2× (HiDPI); half size reads the same in a README and weighs a quarter."""
    from PIL import Image

    with Image.open(png) as im:
        small = im.resize((im.width // 2, im.height // 2), Image.LANCZOS)
    small.save(png, optimize=True)


def make_recordings(work: Path, run: Path | None, robot: str, steps: int, algo: str = "shac") -> dict[str, Path]:
    from tools.structprior_cli import main as structprior
    from tools.train import main as train

    rec = {"prior": work / "prior.rrd"}
    if structprior(["build", robot, "--out", str(work / "prior.json"), "--rerun", str(rec["prior"])]) != 0:
        raise StructPriorError("structprior build failed")
    fresh = work / "run"
    argv = ["--preset", "quick", "--robot", robot, "--actor", "gt", "--algo", algo, "--sim", "kinematic",
            "--task", "tracking",
            "--threads", "1", "--steps", str(steps), "--eval-every", str(max(steps // 10, 100)),
            "--eval-episodes", "5", "--out", str(fresh), "--rerun"]  # fmt: skip
    if algo == "td3" and steps < 10_000:  # a short demo run: leave it some learning steps after the preset's warm-up
        argv += ["--warmup", str(steps // 3)]
    if train(argv) != 0:
        raise StructPriorError("the training run failed")
    rec["training"] = fresh / "recording.rrd"
    run = run or fresh
    rec["inspect"] = work / "inspect.rrd"
    figure = ["--figure", str(work / "biases.png")]  # the paper figure of the same run (issue 31, item 5)
    if structprior(["inspect", str(run), "--episodes", "2", "--out", str(rec["inspect"]), *figure]) != 0:
        raise StructPriorError("structprior inspect failed")
    return rec


def _main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="screenshots", description=__doc__.split("\n")[0])
    p.add_argument("--out", default="docs/img", help="folder for the PNGs (default docs/img)")
    p.add_argument("--run", type=Path, help="the run to inspect (default: the fresh training run)")
    p.add_argument("--algo", choices=["shac", "td3"], default="shac", help="learner of the recorded GT run")
    p.add_argument("--train-steps", type=int, default=40_000, help="length of the recorded GT training run")
    p.add_argument("--robot", default="iiwa")
    p.add_argument("--keep", type=Path, help="also keep the .rrd files in this folder")
    args = p.parse_args(argv)
    check_tools()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp, VirtualScreen() as display:
        recs = make_recordings(Path(tmp), args.run, args.robot, args.train_steps, args.algo)
        shutil.copy(Path(tmp) / "biases.png", out / "biases_figure.png")
        for kind, rrd in recs.items():
            png = out / f"recording_{kind}.png"
            screenshot(rrd, png, display)
            halve(png)
            print(f"{kind:<9} {rrd.stat().st_size / 2**20:6.2f} MiB  → {png}")
            if args.keep:
                args.keep.mkdir(parents=True, exist_ok=True)
                shutil.copy(rrd, args.keep / f"{kind}.rrd")
    return 0


main = run_cli(_main, "screenshots")

if __name__ == "__main__":
    sys.exit(main())
