"""The one GPU check (≤ 10 minutes on one 80 GB GPU), ready for when a GPU machine is lent:
paper-size replan latency and memory for fast-wam, mt-wam and fast-wam-joint, the per-layer
latency (prefill ÷ layers), the mt-wam / fast-wam and joint / cached ratios, and the peak memory of
one bf16 training pass (batch 1, activation checkpointing on, no optimizer state).

    bash benchmarks/gpu_check.sh          # writes $OUT/gpu_check.json when $OUT is set

Random weights (latency and memory do not depend on them); nothing is downloaded or loaded.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import torch

from flops import paper_sets  # noqa: E402  (a sibling script: its folder is on sys.path)

from wamkit.testing.models import model_batch as tiny_batch  # noqa: E402

from wamkit.core.config.presets import resolve  # noqa: E402
from wamkit.runtime.wam import WorldActionModel  # noqa: E402

DEV = torch.device("cuda")


def timed(fn, repeats: int = 5) -> float:
    fn()
    torch.cuda.synchronize()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2] * 1000


def check(preset: str) -> dict:
    cfg = resolve(preset, sets=[*paper_sets(preset), "model.backbone.init=random", "model.action_expert.init=random"])
    with torch.device(DEV):
        model = WorldActionModel(cfg)
    model = model.to(torch.bfloat16).eval()
    g = model.asm.geometry
    ref = torch.randn(1, g.latent_channels, g.ref_frames, g.grid[0] * 2, g.grid[1] * 2, device=DEV, dtype=torch.bfloat16)
    text = torch.randn(1, 128, cfg.model.dims.text_dim, device=DEV, dtype=torch.bfloat16)
    proprio = torch.randn(1, g.proprio_dim, device=DEV, dtype=torch.bfloat16)
    out = {"params_b": sum(p.numel() for p in model.parameters()) / 1e9, "mode": model.asm.policy.inference()}
    torch.cuda.reset_peak_memory_stats()
    with torch.no_grad():
        out["replan_ms"] = timed(lambda: model.sample_actions(ref, text, proprio, steps=10))
        if model.inference_mode().cached_sampler:
            ctx = model.context(text, proprio)
            out["prefill_ms"] = timed(lambda: model.prefill(ref, ctx))
            out["layer_ms"] = out["prefill_ms"] / cfg.model.dims.num_layers
    out["replan_peak_gib"] = torch.cuda.max_memory_allocated() / 2 ** 30
    model.train()
    model.mot.checkpointing = True
    batch = {k: (v.to(DEV, torch.bfloat16) if v.is_floating_point() else v.to(DEV)) if torch.is_tensor(v) else v
             for k, v in tiny_batch(model, batch_size=1).items()}
    torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    loss, _ = model.losses(batch)
    loss.backward()
    torch.cuda.synchronize()
    out["train_pass_s"] = time.perf_counter() - t0
    out["train_peak_gib"] = torch.cuda.max_memory_allocated() / 2 ** 30
    return out  # the model is freed with this frame


def main() -> None:
    if not torch.cuda.is_available():
        raise SystemExit("gpu_check: no CUDA device here")
    res = {"device": torch.cuda.get_device_name(), "torch": torch.__version__}
    for preset in ("fast-wam", "mt-wam", "fast-wam-joint"):
        res[preset] = check(preset)
        torch.cuda.empty_cache()
        print(preset, json.dumps(res[preset]), flush=True)
    res["mt-wam/fast-wam"] = res["mt-wam"]["replan_ms"] / res["fast-wam"]["replan_ms"]
    res["joint/cached"] = res["fast-wam-joint"]["replan_ms"] / res["fast-wam"]["replan_ms"]
    print(json.dumps({k: res[k] for k in ("device", "mt-wam/fast-wam", "joint/cached")}))
    if os.environ.get("OUT"):
        Path(os.environ["OUT"], "gpu_check.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
