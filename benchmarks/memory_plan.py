"""Memory plan per GPU for training at paper size with FSDP, with and without activation
checkpointing — computed on the meta device (nothing is allocated).

    .venv/bin/python benchmarks/memory_plan.py [--gpus 8] [--gpu-gib 80] [--presets fast-wam mt-wam]

* **state**: trainable parameters in float32 (master weights), their float32 gradients and
  AdamW's two float32 moments = 16 bytes per parameter, sharded over the GPUs by FSDP; plus the
  largest transformer block unsharded in bf16 twice (the one running and the one prefetched).
* **activations**: the bytes autograd keeps for the backward pass of one training pass
  (``saved_tensors_hooks`` on the meta device, the model in bf16 as under autocast, attention in
  float32 as wamkit computes it), per sample, with ``train.activation_checkpointing`` off and on.
  Under checkpointing one layer is live again during its recomputation; its share is added.
  Counting stops at the first loss (it logs a float, which the meta device cannot give): the
  targets' small output heads are left out, every joint layer is in.
* **batch**: the largest per-GPU batch that fits ``--gpu-gib`` with a 10 % margin for the
  allocator, the CUDA context and temporary buffers.

The LIBERO geometry of ``flops.py`` (two 224×224 cameras, 33 frames) sets the token counts.
"""

from __future__ import annotations

import argparse

import torch

from flops import paper_sets  # noqa: E402  (a sibling script: its folder is on sys.path)

from wamkit.testing.models import model_batch as tiny_batch  # noqa: E402

from wamkit.core.config.presets import resolve  # noqa: E402
from wamkit.runtime.wam import WorldActionModel  # noqa: E402

GIB = 1024 ** 3


def saved_bytes(model: WorldActionModel, batch: dict) -> int:
    """Bytes of the distinct storages autograd keeps, parameters (and views of them) left out."""
    params = {p.untyped_storage()._cdata for p in model.parameters()}
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        storage = t.untyped_storage()
        if storage._cdata not in params:
            seen[storage._cdata] = storage.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        try:
            model.losses(batch, None)
        except RuntimeError as exc:  # a loss logs a float: the forward through every layer is counted by then
            if "meta" not in str(exc):
                raise
    return sum(seen.values())


def plan(preset: str, gpus: int, gpu_gib: float) -> dict:
    cfg = resolve(preset, sets=paper_sets(preset))
    with torch.device("meta"):
        model = WorldActionModel(cfg).to(torch.bfloat16).train()
    params = sum(p.numel() for p in model.parameters() if p.requires_grad)
    blocks = [b for e in (model.backbone, model.action_expert) for b in e.blocks]
    block = max(sum(p.numel() for p in b.parameters()) for b in blocks)
    state = 16 * params / gpus + 2 * 2 * block
    batch = {k: (v.to("meta", torch.bfloat16) if v.is_floating_point() else v.to("meta")) if torch.is_tensor(v) else v
             for k, v in tiny_batch(model, batch_size=1).items()}
    model.mot.checkpointing = False
    plain = saved_bytes(model, batch)
    model.mot.checkpointing = True
    ckpt = saved_bytes(model, batch) + plain / cfg.model.dims.num_layers  # + one layer recomputed
    budget = 0.9 * gpu_gib * GIB - state
    return {"preset": preset, "params": params, "state": state, "plain": plain, "ckpt": ckpt,
            "tokens": model.layout.total, "batch_plain": int(budget // plain), "batch_ckpt": int(budget // ckpt)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gpus", type=int, default=8)
    ap.add_argument("--gpu-gib", type=float, default=80)
    ap.add_argument("--presets", nargs="+", default=["fast-wam", "mt-wam"])
    a = ap.parse_args()
    print(f"FSDP over {a.gpus} GPUs of {a.gpu_gib:.0f} GiB, bf16 compute, fp32 master weights + AdamW\n")
    print("| preset | trainable params | joint tokens | state / GPU | activations / sample | "
          "with checkpointing | max batch / GPU (plain / checkpointed) |")
    print("|---|---|---|---|---|---|---|")
    for preset in a.presets:
        r = plan(preset, a.gpus, a.gpu_gib)
        print(f"| {r['preset']} | {r['params'] / 1e9:.2f} B | {r['tokens']} | {r['state'] / GIB:.1f} GiB | "
              f"{r['plain'] / GIB:.1f} GiB | {r['ckpt'] / GIB:.1f} GiB | {r['batch_plain']} / {r['batch_ckpt']} |")


if __name__ == "__main__":
    main()
