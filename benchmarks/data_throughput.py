"""DataLoader throughput for the default data at the default size (issue 4).

    .venv/bin/python benchmarks/data_throughput.py [--batches 40]

Windows of the embedded demo dataset (2 cameras 64x64, 17 frames, stride 4) through the
training DataLoader with 0, 1 and 2 workers, then the frozen encoders (space-to-depth +
cached MiniLM prompts) that turn them into model batches.
"""

from __future__ import annotations

import argparse
import time

import torch

from wamkit.core.config.presets import resolve
from wamkit.runtime.train.pipeline import BatchEncoder, make_loader, open_dataset
from wamkit.runtime.wam import WorldActionModel


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, default=40)
    args = ap.parse_args()
    cfg = resolve("mt-wam")
    ds, sources = open_dataset(cfg)
    print(f"{len(ds)} windows from {sources[0].root}; batch {cfg.train.batch_size}")
    for workers in (0, 1, 2):
        t = cfg.train.model_copy(update={"num_workers": workers})
        loader = make_loader(ds, t, 0, args.batches + 2)
        it = iter(loader)
        next(it), next(it)  # start-up and the first prefetch
        t0 = time.perf_counter()
        n = sum(len(next(it)["prompt"]) for _ in range(args.batches))
        dt = time.perf_counter() - t0
        print(f"workers={workers}: {n / dt:7.1f} samples/s ({1000 * dt / args.batches:.1f} ms/batch)")
    model = WorldActionModel(cfg)
    enc = BatchEncoder(cfg, torch.device("cpu"), model.asm)
    raw = next(iter(make_loader(ds, cfg.train.model_copy(update={"num_workers": 0}), 0, 1)))
    enc(raw)
    t0 = time.perf_counter()
    for _ in range(20):
        enc(raw)
    print(f"encode (space-to-depth + cached prompts): {1000 * (time.perf_counter() - t0) / 20:.1f} ms/batch")


if __name__ == "__main__":
    main()
