"""DataLoader throughput for the default data at the default size (issue 4).

    .venv/bin/python benchmarks/data_throughput.py [--batches 40]

Windows of the embedded demo dataset (2 cameras 64x64, 17 frames, stride 4) through the
training DataLoader with 0, 1 and 2 workers, then the frozen encoders (the fitted codec, the
teachers, cached prompts) that turn them into model batches: computed, and read through the
latent and teacher caches as training reads them, from disk and from the in-memory memo
(``pipeline.MEMO_BYTES``). The codec is fitted first if the cache lacks it.
"""

from __future__ import annotations

import argparse
import itertools
import time

from wamkit.runtime.threads import bound_spinning

bound_spinning()  # as the `wamkit` command does, before torch loads (unbounded, a busy machine collapses this 20x)

import torch  # noqa: E402

from wamkit.core.config.presets import resolve  # noqa: E402
from wamkit.core.plan import follow_datasets, follow_geometry, plan as make_plan  # noqa: E402
from wamkit.runtime.train.pipeline import BatchEncoder, make_loader, open_dataset  # noqa: E402
from wamkit.runtime.wam import WorldActionModel  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, default=40)
    args = ap.parse_args()
    cfg = follow_datasets(resolve("mt-wam"))  # as the trainer reads it: the dataset's geometry written in
    plan = make_plan(cfg, datasets=True)
    cfg = follow_geometry(cfg, plan.geometry)
    ds, sources = open_dataset(cfg, producers=plan.producers)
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
    from wamkit.runtime.codec_cache import ensure_codec
    from wamkit.runtime.train import pipeline

    cfg = ensure_codec(cfg, ds, print)
    model = WorldActionModel(cfg, plan=plan)
    raws = list(itertools.islice(iter(make_loader(ds, cfg.train.model_copy(update={"num_workers": 0}), 0, 8)), 8))

    def per_batch(enc, sources, rounds: int) -> float:
        t0 = time.perf_counter()
        for _ in range(rounds):
            for raw in raws:
                enc(raw, sources)
        return 1000 * (time.perf_counter() - t0) / (rounds * len(raws))

    enc = BatchEncoder(cfg, torch.device("cpu"), model.asm)
    enc.fill_caches(ds, sources)  # every window's entries on disk
    print(f"encode, computed (codec + teachers + cached prompts): {per_batch(enc, None, 1):.1f} ms/batch")
    print(f"encode, read from the caches on disk: {per_batch(BatchEncoder(cfg, torch.device('cpu'), model.asm), sources, 1):.1f} ms/batch")
    enc = BatchEncoder(cfg, torch.device("cpu"), model.asm)
    per_batch(enc, sources, 1)  # read once: remembered
    if enc.latent_cache is not None and enc.latent_cache.memo_bytes:
        print(f"encode, read from the memo: {per_batch(enc, sources, 3):.1f} ms/batch "
              f"(memo {pipeline.MEMO_BYTES >> 20} MiB per cache)")


if __name__ == "__main__":
    main()
