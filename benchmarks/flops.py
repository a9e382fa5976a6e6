"""Analytic FLOPs per replan at paper size (counted by torch's FlopCounterMode on the
meta device: no memory is allocated, every matmul / conv / attention is counted).

    .venv/bin/python benchmarks/flops.py

One replan = encode the observation's latents once + 10 Euler steps of the action chunk
(LIBERO geometry: two 224x224 cameras side by side → 98 tokens per latent frame, 32 actions,
128 text tokens + 1 proprio token). The table counts the DiT experts; the lines below it add
what runs once per replan outside them (the Wan2.2 VAE encode of the frame, counted on meta;
umT5-XXL, analytic) and what the reference recomputes in every Euler step and wamkit does once
(the action expert's text MLP and text K/V), for a like-for-like comparison with the paper.
"""

from __future__ import annotations

import torch
from torch.utils.flop_counter import FlopCounterMode

from wamkit.core.config.presets import resolve
from wamkit.runtime.wam import WorldActionModel

PAPER = ["model.size=paper", "data.image_size=[224, 224]", "data.num_frames=33", "data.action_dim=7",
         "data.proprio_dim=8", "model.action_expert.init=wan", "model.latent_codec.path=/not/loaded",
         "model.text_encoder.path=/not/loaded"]  # the paper profile's Wan VAE and umT5; nothing is loaded


def paper_sets(preset: str) -> list[str]:
    """PAPER, plus teacher horizons matching its 2 future latent frames where the preset has teachers."""
    teachers = resolve(preset).model.teachers
    return PAPER + [f"model.teachers.{name}.horizon=2" for name in teachers]


def replan_flops(preset: str, steps: int = 10) -> tuple[float, dict[str, int]]:
    cfg = resolve(preset, sets=paper_sets(preset))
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


def wan_vae_encode_flops(h: int = 224, w: int = 448) -> float:
    """Wan2.2-TI2V-5B VAE (diffusers AutoencoderKLWan, base 160, z 48) encoding one frame, on meta."""
    from diffusers import AutoencoderKLWan

    with torch.device("meta"):
        vae = AutoencoderKLWan(base_dim=160, decoder_base_dim=256, z_dim=48, dim_mult=[1, 2, 4, 4], num_res_blocks=2,
                               attn_scales=[], temperal_downsample=[False, True, True], is_residual=True,
                               in_channels=12, out_channels=12, patch_size=2, scale_factor_spatial=16,
                               scale_factor_temporal=4)
    with FlopCounterMode(display=False) as counter:
        vae.encode(torch.empty(1, 3, 1, h, w, device="meta"))
    return counter.get_total_flops() / 1e12


def recomputed_text_flops(steps: int = 10, tokens: int = 129, layers: int = 30, dim: int = 1024,
                          attn: int = 3072, text: int = 4096) -> float:
    """What the reference recomputes in every Euler step after the first and wamkit computes once:
    the action expert's text MLP (text → dim → dim) and its cross-attention K/V per layer."""
    per_step = 2 * tokens * (text * dim + dim * dim) + layers * 2 * 2 * tokens * dim * attn
    return (steps - 1) * per_step / 1e12


if __name__ == "__main__":
    print(f"{'preset':<16} {'TFLOPs/replan':>14}  paper")
    paper = {"fast-wam": 3.74, "fast-wam-joint": 30.67, "fast-wam-idm": None, "mt-wam": 5.14}
    totals = {}
    for preset in ("fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"):
        tf, params = replan_flops(preset)
        totals[preset] = tf
        ref = paper[preset]
        print(f"{preset:<16} {tf:>14.2f}  {ref if ref else '-'}")
    print(f"params at paper size: video {params['video'] / 1e9:.3f} B, action {params['action'] / 1e9:.3f} B")
    t5, vae, redo = umt5_xxl_encoder_flops(), wan_vae_encode_flops(), recomputed_text_flops()
    print(f"umT5-XXL encoder on 128 tokens (not counted above): {t5:.2f} TFLOPs")
    print(f"Wan2.2 VAE encode of one 224x448 frame (not counted above): {vae:.2f} TFLOPs")
    print(f"recomputed per Euler step by the reference, once in wamkit (action text MLP + K/V): {redo:.2f} TFLOPs")
    print("like for like (DiT + umT5 + VAE): " + ", ".join(f"{p} {totals[p] + t5 + vae:.2f}" for p in totals)
          + f"; mt-wam / fast-wam = {(totals['mt-wam'] + t5 + vae) / (totals['fast-wam'] + t5 + vae):.3f}")
