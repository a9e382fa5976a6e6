"""Tiny real models and batches for model tests."""

import torch

from wamkit.config.presets import resolve
from wamkit.wam import WorldActionModel

TINY = ["model.size=tiny", "model.backbone.init=random", "model.action_expert.init=random",
        "data.image_size=[64, 64]", "data.num_frames=17"]


def tiny_model(preset="fast-wam", *sets, seed=0):
    torch.manual_seed(seed)
    cfg = resolve(preset, sets=[*TINY, *sets])
    model = WorldActionModel(cfg)
    with torch.no_grad():  # make every head non-zero so outputs depend on everything
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    return model.eval()


def tiny_batch(model, batch_size=2, seed=0):
    g = model.asm.geometry
    gen = torch.Generator().manual_seed(seed)
    h, w = g.grid[0] * 2, g.grid[1] * 2
    d = model.config.model.dims
    return {
        "latents": torch.randn(batch_size, g.latent_channels, g.ref_frames + g.future_frames, h, w, generator=gen),
        "latents_valid": torch.ones(batch_size, g.future_frames, dtype=torch.bool),
        "actions": torch.randn(batch_size, g.action_horizon, g.action_dim, generator=gen),
        "actions_valid": torch.ones(batch_size, g.action_horizon, dtype=torch.bool),
        "text": torch.randn(batch_size, 5, d.text_dim, generator=gen),
        "proprio": torch.randn(batch_size, g.proprio_dim, generator=gen),
    }
