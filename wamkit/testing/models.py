"""Tiny real models and their batches, shared by the tests and the benchmarks.

``tiny_model(preset, *sets)`` builds a :class:`~wamkit.runtime.wam.WorldActionModel` at the
``tiny`` size (random init, every head nudged off zero so outputs depend on every weight);
``model_batch(model)`` is a training batch at that model's geometry, every target's inputs included.
"""

from __future__ import annotations

from typing import Any

import torch

from wamkit.core.config.presets import resolve
from wamkit.runtime.wam import WorldActionModel

TINY = ["model.size=tiny", "model.backbone.init=random", "model.action_expert.init=random",
        "data.image_size=[64, 64]", "data.num_frames=17"]


def tiny_model(preset: str = "fast-wam", *sets: str, seed: int = 0, perturb: bool = True) -> WorldActionModel:
    """``preset`` at the tiny size with ``sets`` on top, in eval mode."""
    torch.manual_seed(seed)
    model = WorldActionModel(resolve(preset, sets=[*TINY, *sets]))
    if perturb:
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn_like(p) * 0.02)
    return model.eval()


def model_batch(model: Any, batch_size: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    """A random training batch for ``model``: latents ``[B, C, 1+F, h, w]``, actions ``[B, H, A]``,
    text ``[B, 5, text_dim]``, proprio ``[B, P]``, validity masks, and every other target's inputs
    from its own example batch (e.g. ``motion.tracks``)."""
    g = model.asm.geometry
    gen = torch.Generator().manual_seed(seed)
    h, w = g.grid[0] * 2, g.grid[1] * 2
    d = model.config.model.dims
    extra = {}
    for t in model.targets.values():
        for k, v in t.example(batch_size, gen)[1].items():
            if not k.startswith(("video.", "action.")):
                extra[k] = v
    return {
        **extra,
        "latents": torch.randn(batch_size, g.latent_channels, g.ref_frames + g.future_frames, h, w, generator=gen),
        "latents_valid": torch.ones(batch_size, g.future_frames, dtype=torch.bool),
        "actions": torch.randn(batch_size, g.action_horizon, g.action_dim, generator=gen),
        "actions_valid": torch.ones(batch_size, g.action_horizon, dtype=torch.bool),
        "text": torch.randn(batch_size, 5, d.text_dim, generator=gen),
        "proprio": torch.randn(batch_size, g.proprio_dim, generator=gen),
    }
