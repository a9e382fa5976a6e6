"""Training throughput at the CPU default size, against this machine's matmul peak and
lerobot's Fast-WAM port at identical dimensions, in one run.

    .venv/bin/python benchmarks/train_throughput.py [--steps 10] [--batch 8]

Model-only (batches already encoded, as the training loop sees them after the data
pipeline): step time (median), samples/s, tokens/s, FLOPs per step (torch's FlopCounterMode,
forward + backward; it counts the matmuls and gives SDPA 0 FLOPs on real CPU tensors, so the
fraction is a lower bound) and the achieved FLOP/s as a fraction of a float32 matmul peak
measured here (torch.mm, 2048², 2 threads). Variants on one model, interleaved step by step
(×: median ratio of round times to the first variant): eager with the foreach AdamW the
trainer used before, eager with fused AdamW (the trainer's default now), and ``train.compile``
(regional inductor compile of every block, cost reported separately).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import torch
from torch.utils.flop_counter import FlopCounterMode

from wamkit.core.config.presets import resolve
from wamkit.runtime import compiled
from wamkit.runtime.wam import WorldActionModel

warnings.filterwarnings("ignore", message=".*autocast.*")


def matmul_peak(n: int = 2048, reps: int = 10) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    t0 = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t0)


def batch_for(model: WorldActionModel, b: int) -> dict:
    """A pre-encoded batch of ``b`` samples with every target's inputs (as the trainer feeds it)."""
    from wamkit.testing.models import model_batch as tiny_batch

    return tiny_batch(model, b)


VARIANTS = {  # name -> (AdamW kwargs, compiled blocks)
    "eager, foreach AdamW (before)": ({"foreach": True}, False),
    "eager, fused AdamW (default)": ({"fused": True}, False),
    "train.compile + fused AdamW": ({"fused": True}, True),
}


def measure(preset: str, rounds: int, b: int) -> dict:
    """Every variant on one model, interleaved round by round (the host's load changes between
    rounds, not within one): per variant the median step and the median ratio to the first."""
    torch.manual_seed(0)
    model = WorldActionModel(resolve(preset)).train()
    batch = batch_for(model, b)
    with FlopCounterMode(display=False) as fc:  # the eager ops
        model.losses(batch)[0].backward()
    flops = fc.get_total_flops()
    opts = {name: torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.95), weight_decay=0.01, **kw)
            for name, (kw, _) in VARIANTS.items()}
    compiled.compile_regions(model, "cpu")
    fast = [(m, m._compiled_call_impl) for m in compiled.regions(model)]

    def use(compiled_blocks: bool) -> None:
        for m, impl in fast:
            m._compiled_call_impl = impl if compiled_blocks else None

    def step(opt) -> float:
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        model.losses(batch)[0].backward()
        opt.step()
        return time.perf_counter() - t0

    use(True)
    first = step(opts["train.compile + fused AdamW"])  # compiles the blocks
    times: dict[str, list[float]] = {name: [] for name in VARIANTS}
    for _ in range(rounds + 1):
        for name, (_, on) in VARIANTS.items():
            use(on)
            step(opts[name])
            times[name].append(step(opts[name]))
    base = times[next(iter(VARIANTS))]
    out = {}
    for name, ts in times.items():
        ts = ts[1:]  # the first round warms up
        dt = statistics.median(ts)
        out[name] = {"step_ms": dt * 1000, "samples_s": b / dt, "tokens_s": model.layout.total * b / dt,
                     "flops": flops, "flop_s": flops / dt,
                     "speedup": statistics.median(a / t for a, t in zip(base[1:], ts)), "first_s": first}
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=10, help="interleaved rounds")
    ap.add_argument("--batch", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(2)
    peak = matmul_peak()
    print(f"matmul peak (float32, 2048^2, {torch.get_num_threads()} threads): {peak / 1e9:.1f} GFLOP/s")
    for preset in ("fast-wam", "mt-wam"):
        for variant, r in measure(preset, args.steps, args.batch).items():
            print(f"{preset:<9} {variant:<30} step {r['step_ms']:6.1f} ms | {r['samples_s']:5.1f} samples/s "
                  f"({r['speedup']:4.2f}x) | {r['tokens_s']:6.0f} tokens/s | {r['flops'] / 1e9:5.2f} GFLOP/step"
                  f" | {100 * r['flop_s'] / peak:4.1f} % of peak", flush=True)
        print(f"{preset:<9} compiling the blocks (first step): {r['first_s']:.1f} s")
    from model_latency import lerobot  # same dims, same machine, same run

    ref = lerobot(args.steps)
    print(f"lerobot fastwam train step at identical dims (batch 8, fwd+bwd, no optimizer): "
          f"{ref['lerobot fastwam train step']:.1f} ms")
