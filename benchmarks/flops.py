"""Analytic FLOPs per replan at paper size (counted by torch's FlopCounterMode on the
meta device: no memory is allocated, every matmul / conv / attention is counted).

    .venv/bin/python benchmarks/flops.py

One replan = encode the observation's latents once + 10 Euler steps of the action chunk
(LIBERO geometry: two 224x224 cameras side by side → 98 tokens per latent frame, 32 actions,
128 text tokens + 1 proprio token). Counts the DiT experts only: the frozen text encoder
(umT5-XXL) and the VAE are outside.
"""

from __future__ import annotations

import torch
from torch.utils.flop_counter import FlopCounterMode

from wamkit.config.presets import resolve
from wamkit.wam import WorldActionModel

PAPER = ["model.size=paper", "data.image_size=[224, 224]", "data.num_frames=33", "data.action_dim=7",
         "data.proprio_dim=8", "model.action_expert.init=wan", "model.latent_codec.path=/not/loaded",
         "model.text_encoder.path=/not/loaded"]  # the paper profile's Wan VAE and umT5; nothing is loaded


def replan_flops(preset: str, steps: int = 10) -> tuple[float, dict[str, int]]:
    cfg = resolve(preset, sets=PAPER)
    with torch.device("meta"):
        model = WorldActionModel(cfg)
    g = model.asm.geometry
    ref = torch.empty(1, g.latent_channels, g.ref_frames, g.grid[0] * 2, g.grid[1] * 2, device="meta")
    text = torch.empty(1, 128, cfg.model.dims.text_dim, device="meta")
    proprio = torch.empty(1, g.proprio_dim, device="meta")
    noise = torch.empty(1, g.action_horizon, g.action_dim, device="meta")
    with FlopCounterMode(display=False) as counter:
        model.sample_actions(ref, text, proprio, steps=steps, noise=noise)
    params = {"video": sum(p.numel() for p in model.backbone.parameters()),
              "action": sum(p.numel() for p in model.action_expert.parameters())}
    return counter.get_total_flops() / 1e12, params


def umt5_xxl_encoder_flops(tokens: int = 128) -> float:
    """2·params·tokens for the umT5-XXL encoder's matmuls (dim 4096, 24 layers, gated FFN 10240)."""
    per_layer = 4 * 4096 * 4096 + 3 * 4096 * 10240
    attn = 24 * 2 * 2 * tokens * tokens * 4096
    return (2 * 24 * per_layer * tokens + attn) / 1e12


if __name__ == "__main__":
    print(f"{'preset':<16} {'TFLOPs/replan':>14}  paper")
    paper = {"fast-wam": 3.74, "fast-wam-joint": 30.67, "fast-wam-idm": None, "mt-wam": 5.14}
    for preset in ("fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"):
        tf, params = replan_flops(preset)
        ref = paper[preset]
        print(f"{preset:<16} {tf:>14.2f}  {ref if ref else '-'}")
    print(f"params at paper size: video {params['video'] / 1e9:.3f} B, action {params['action'] / 1e9:.3f} B")
    print(f"umT5-XXL encoder on 128 tokens (not counted above): {umt5_xxl_encoder_flops():.2f} TFLOPs")
