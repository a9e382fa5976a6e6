"""Training throughput at the CPU default size, against this machine's matmul peak and
lerobot's Fast-WAM port at identical dimensions, in one run.

    .venv/bin/python benchmarks/train_throughput.py [--steps 10] [--batch 8]

Model-only (batches already encoded, as the training loop sees them after the data
pipeline): step time, samples/s, tokens/s, FLOPs per step (torch's FlopCounterMode,
forward + backward) and the achieved FLOP/s as a fraction of a float32 matmul peak
measured here (torch.mm, 2048², 2 threads).
"""

from __future__ import annotations

import argparse
import time
import warnings

import torch
from torch.utils.flop_counter import FlopCounterMode

from wamkit.core.config.presets import resolve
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
    g, d = model.asm.geometry, model.config.model.dims
    gen = torch.Generator().manual_seed(0)
    return {"latents": torch.randn(b, g.latent_channels, g.ref_frames + g.future_frames, g.grid[0] * 2, g.grid[1] * 2,
                                   generator=gen),
            "latents_valid": torch.ones(b, g.future_frames, dtype=torch.bool),
            "actions": torch.randn(b, g.action_horizon, g.action_dim, generator=gen),
            "actions_valid": torch.ones(b, g.action_horizon, dtype=torch.bool),
            "text": torch.randn(b, 32, d.text_dim, generator=gen), "proprio": torch.randn(b, g.proprio_dim, generator=gen)}


def measure(preset: str, steps: int, b: int) -> dict:
    model = WorldActionModel(resolve(preset)).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.95), weight_decay=0.01, foreach=True)
    batch = batch_for(model, b)

    def step():
        opt.zero_grad(set_to_none=True)
        model.losses(batch)[0].backward()
        opt.step()

    with FlopCounterMode(display=False) as fc:
        model.losses(batch)[0].backward()
    flops = fc.get_total_flops()
    step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    dt = (time.perf_counter() - t0) / steps
    tokens = model.layout.total * b
    return {"step_ms": dt * 1000, "samples_s": b / dt, "tokens_s": tokens / dt, "flops": flops, "flop_s": flops / dt}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--batch", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(2)
    peak = matmul_peak()
    print(f"matmul peak (float32, 2048^2, {torch.get_num_threads()} threads): {peak / 1e9:.1f} GFLOP/s")
    for preset in ("fast-wam", "mt-wam"):
        r = measure(preset, args.steps, args.batch)
        print(f"{preset:<10} step {r['step_ms']:7.1f} ms | {r['samples_s']:6.1f} samples/s | {r['tokens_s']:8.0f} tokens/s"
              f" | {r['flops'] / 1e9:6.2f} GFLOP/step | {r['flop_s'] / 1e9:5.1f} GFLOP/s = {100 * r['flop_s'] / peak:4.1f} % of peak")
    from model_latency import lerobot  # same dims, same machine, same run

    ref = lerobot(args.steps)
    print(f"lerobot fastwam train step at identical dims (batch 8, fwd+bwd, no optimizer): "
          f"{ref['lerobot fastwam train step']:.1f} ms")
