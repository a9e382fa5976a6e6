"""Training-time image augmentation of window clips (``data.augment``), with torchvision v2.

A window's video is ``[B, 3, T, H, C·W]`` in [-1, 1] (the cameras side by side). Each camera of each
sample is one clip ``[T, 3, H, W]`` that gets **one** draw of the transform — the same shift and the
same colour change on every frame — so the future frames stay consistent with the reference
frame they are predicted from. Sample ``i`` draws from its own generator (a
:class:`~wamkit.core.flow.SampleNoise` stream), so a run's augmentation follows from its seed,
resumes exactly, and does not depend on how a batch is split.
"""

from __future__ import annotations

from typing import Any

import torch


class ClipAugment:
    """Random shift (edge pad, random crop back) then colour jitter, one draw per clip."""

    def __init__(self, cfg: Any, image_size: tuple[int, int]) -> None:
        from torchvision.transforms import v2

        ops: list[Any] = []
        if cfg.shift:
            ops += [v2.Pad(cfg.shift, padding_mode="edge"), v2.RandomCrop(tuple(image_size))]
        if cfg.brightness or cfg.contrast or cfg.saturation or cfg.hue:
            ops.append(v2.ColorJitter(brightness=cfg.brightness or None, contrast=cfg.contrast or None,
                                      saturation=cfg.saturation or None, hue=cfg.hue or None))
        self.transform = v2.Compose(ops)
        self.width = int(image_size[1])

    def __call__(self, video: torch.Tensor, generators: list[torch.Generator]) -> torch.Tensor:
        """``video`` ``[B, 3, T, H, C·W]`` in [-1, 1] → the same shape, augmented; ``generators``: one per sample."""
        if len(generators) != video.shape[0]:
            raise ValueError(f"{len(generators)} augmentation streams for a batch of {video.shape[0]}")
        cams = video.shape[-1] // self.width
        frames = ((video + 1) / 2).clamp(0, 1)
        out = torch.empty_like(frames)
        for b, gen in enumerate(generators):
            for c in range(cams):
                cols = slice(c * self.width, (c + 1) * self.width)
                clip = frames[b, :, :, :, cols].permute(1, 0, 2, 3)  # [T, 3, H, W]
                seed = int(torch.randint(0, 2 ** 62, (1,), generator=gen))
                with torch.random.fork_rng(devices=[]):  # torchvision draws from the global generator
                    torch.manual_seed(seed)
                    clip = self.transform(clip)
                out[b, :, :, :, cols] = clip.permute(1, 0, 2, 3)
        return out * 2 - 1
