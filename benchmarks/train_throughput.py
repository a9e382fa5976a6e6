"""Training throughput at the CPU default size, against this machine's matmul peak and
lerobot's Fast-WAM port at identical dimensions, in one run.

    .venv/bin/python benchmarks/train_throughput.py [--steps 10] [--batch 8]

Model-only (batches already encoded, as the training loop sees them after the data
pipeline): step time (median), samples/s, tokens/s, FLOPs per step (torch's FlopCounterMode,
forward + backward; it counts the matmuls and gives SDPA 0 FLOPs on real CPU tensors, so the
fraction is a lower bound) and the achieved FLOP/s as a fraction of a float32 matmul peak
measured here (torch.mm, 2048², 2 threads). Variants, each a fresh model: eager with the
foreach AdamW the trainer used before, eager with fused AdamW (the trainer's default now), and
``train.compile`` (regional inductor compile of every block; "first step" includes compiling).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from _timing import median_seconds  # benchmarks/ is on sys.path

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
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from model_helpers import tiny_batch

    return tiny_batch(model, b)


VARIANTS = {  # name -> (AdamW kwargs, compile the blocks)
    "eager, foreach AdamW (before)": ({"foreach": True}, False),
    "eager, fused AdamW (default)": ({"fused": True}, False),
    "train.compile + fused AdamW": ({"fused": True}, True),
}


def measure(preset: str, steps: int, b: int, variant: str) -> dict:
    adamw, compile_blocks = VARIANTS[variant]
    torch.manual_seed(0)
    model = WorldActionModel(resolve(preset)).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.95), weight_decay=0.01, **adamw)
    batch = batch_for(model, b)
    with FlopCounterMode(display=False) as fc:  # before compiling: counts the eager ops
        model.losses(batch)[0].backward()
    flops = fc.get_total_flops()
    if compile_blocks:
        compiled.compile_regions(model, "cpu")

    def step():
        opt.zero_grad(set_to_none=True)
        model.losses(batch)[0].backward()
        opt.step()

    t0 = time.perf_counter()
    step()  # compiles, when compiling
    first = time.perf_counter() - t0
    step()
    dt = median_seconds(step, steps)
    tokens = model.layout.total * b
    return {"step_ms": dt * 1000, "samples_s": b / dt, "tokens_s": tokens / dt, "flops": flops, "flop_s": flops / dt,
            "first_s": first}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--batch", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(2)
    peak = matmul_peak()
    print(f"matmul peak (float32, 2048^2, {torch.get_num_threads()} threads): {peak / 1e9:.1f} GFLOP/s")
    for preset in ("fast-wam", "mt-wam"):
        base = None
        for variant in VARIANTS:
            r = measure(preset, args.steps, args.batch, variant)
            base = base or r["samples_s"]
            print(f"{preset:<9} {variant:<30} step {r['step_ms']:6.1f} ms | {r['samples_s']:5.1f} samples/s "
                  f"({r['samples_s'] / base:4.2f}x) | {r['tokens_s']:6.0f} tokens/s | {r['flops'] / 1e9:5.2f} GFLOP/step"
                  f" | {100 * r['flop_s'] / peak:4.1f} % of peak | first step {r['first_s']:5.1f} s", flush=True)
    from model_latency import lerobot  # same dims, same machine, same run

    ref = lerobot(args.steps)
    print(f"lerobot fastwam train step at identical dims (batch 8, fwd+bwd, no optimizer): "
          f"{ref['lerobot fastwam train step']:.1f} ms")
