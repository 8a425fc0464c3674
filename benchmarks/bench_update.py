"""Per actor at the paper's Table 1 sizes: parameters and milliseconds per critic and per actor update.

    .venv/bin/python benchmarks/bench_update.py [--batch 512] [--repeats 7] [--iters 10] [--device cpu]
                                                [--default-malloc]

Each figure is the median over ``repeats`` timings of ``iters`` updates on a random batch (the
critic update includes the TD3 target: target actor forward and target critics). The actor
update's floating-point work is counted with ``torch.utils.flop_counter`` (matmuls, convolutions
and attention: the kernels that carry the FLOPs) and divided by its time; "peak" is a large fp32
matmul timed in the same process with the same thread count. A VM core's speed drifts by ±20 %
within a minute (neighbours on the host), so the peak is timed again right before each timing of
the actor update, and "% peak" is the median over the ``repeats`` rounds of (update GFLOP/s) /
(that round's peak GFLOP/s): a ratio measured side by side. Like ``train``, the benchmark first
lets malloc keep freed memory (``tools.common.keep_freed_memory``; ``--default-malloc`` to compare).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from results import recorded

import robots
from agents import TD3, NetConfig, TD3Config, TwinCritic, make_actor
from agents.actors import ACTORS
from envs.task import TaskConfig, observation_layout
from structprior import build_prior, extract_chain
from tools.common import keep_freed_memory


def timed(fn, iters: int, repeats: int, device: str) -> float:
    fn()  # warm-up
    out = []
    for _ in range(repeats):
        if device == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        if device == "cuda":
            torch.cuda.synchronize()
        out.append((time.perf_counter() - t0) / iters * 1000)
    return statistics.median(out)


def matmul_peak(device: str, n: int = 2048, iters: int = 10, repeats: int = 5) -> float:
    """GFLOP/s of an n×n fp32 matmul (2n³ FLOPs), median of ``repeats`` timings."""
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    ms = timed(lambda: a @ b, iters, repeats, device)
    return 2 * n**3 / (ms / 1000) / 1e9


def side_by_side(update, gflop: float, iters: int, repeats: int, device: str) -> tuple[float, float, float]:
    """(median ms per update, median GFLOP/s, median fraction of peak): each of ``repeats``
    rounds times a 2048² matmul (3 products) and then ``iters`` updates."""
    ms, rates, fractions = [], [], []
    update()  # warm-up
    for _ in range(repeats):
        peak = matmul_peak(device, iters=3, repeats=1)
        t = timed(update, iters, 1, device)
        ms.append(t)
        rates.append(gflop / (t / 1000))
        fractions.append(rates[-1] / peak)
    return statistics.median(ms), statistics.median(rates), statistics.median(fractions)


def actor_update_flops(agent: TD3, s: torch.Tensor) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        agent.update_actor(s)
    return float(counter.get_total_flops())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--robot", default="iiwa")
    ap.add_argument("--actors", nargs="+", default=list(ACTORS), choices=list(ACTORS))
    ap.add_argument("--compile", action="store_true", help="also time torch.compile'd networks (side by side)")
    ap.add_argument("--default-malloc", action="store_true",
                    help="leave glibc's malloc as it is (train keeps freed memory: tools.common.keep_freed_memory)")
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    block = "bench_update_compile" if args.compile else "bench_update"
    kept = False if args.default_malloc else keep_freed_memory()
    with recorded(block, args.record):
        spec = robots.get(args.robot)
        prior = build_prior(extract_chain(spec.urdf, ee=spec.ee, base=spec.base), "urdf", 1.5, spec.workspace_scale)
        n, b, dev = prior.n, args.batch, args.device
        layout = observation_layout(TaskConfig(), n)
        print(f"robot {args.robot} (N = {n}), batch {b}, device {dev}, torch threads {torch.get_num_threads()}, "
              f"malloc keeps freed memory: {'yes' if kept else 'no'}")
        peak = matmul_peak(dev)
        print(f"fp32 matmul peak (2048², this process, at the start): {peak:.0f} GFLOP/s; "
              "% peak = median over rounds of the update's rate / the peak timed just before it")
        head = f"{'actor':<12}{'actor params':>14}{'critic ms':>11}{'actor ms':>10}"
        head += f"{'actor GFLOP':>13}{'GFLOP/s':>9}{'% peak':>8}"
        if args.compile:
            head += f"{'critic ms (compiled)':>22}{'actor ms (compiled)':>21}{'compile s':>11}"
        print(head)
        for kind in args.actors:
            torch.manual_seed(0)
            actor = make_actor(kind, prior, NetConfig(), 1.5, layout)
            agent = TD3(actor, TwinCritic(layout.dim, n), 1.5, TD3Config(), dev)
            batch = (
                torch.randn(b, layout.dim, device=dev),
                torch.rand(b, n, device=dev) * 3 - 1.5,
                torch.rand(b, device=dev),
                torch.randn(b, layout.dim, device=dev),
                torch.zeros(b, device=dev),
            )
            critic_ms = timed(lambda ag=agent, bt=batch: ag.update_critic(bt), args.iters, args.repeats, dev)
            params = sum(p.numel() for p in agent.actor.parameters())
            gflop = actor_update_flops(agent, batch[0]) / 1e9
            update = lambda ag=agent, bt=batch: ag.update_actor(bt[0])  # noqa: E731
            actor_ms, rate, fraction = side_by_side(update, gflop, args.iters, args.repeats, dev)
            line = f"{kind:<12}{params:>14,}{critic_ms:>11.1f}{actor_ms:>10.1f}"
            line += f"{gflop:>13.3f}{rate:>9.1f}{100 * fraction:>7.0f}%"
            if args.compile:
                t0 = time.perf_counter()
                agent.compile()
                agent.update_critic(batch)
                agent.update_actor(batch[0])
                compile_s = time.perf_counter() - t0
                c_ms = timed(lambda ag=agent, bt=batch: ag.update_critic(bt), args.iters, args.repeats, dev)
                a_ms = timed(lambda ag=agent, bt=batch: ag.update_actor(bt[0]), args.iters, args.repeats, dev)
                line += f"{c_ms:>22.1f}{a_ms:>21.1f}{compile_s:>11.0f}"
            print(line)


if __name__ == "__main__":
    main()
