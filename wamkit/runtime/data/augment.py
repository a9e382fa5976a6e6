"""Training-time image augmentation of window clips (``data.augment``), batched.

A window's video is ``[B, 3, T, H, C·W]`` in [-1, 1] (the cameras side by side). Each camera of each
sample is one clip ``[T, 3, H, W]`` that gets **one** draw of the transform — the same shift and the
same colour change on every frame — so the future frames stay consistent with the reference
frame they are predicted from. Sample ``i`` draws from its own generator (a
:class:`~wamkit.core.flow.SampleNoise` stream), so a run's augmentation follows from its seed,
resumes exactly, and does not depend on how a batch is split.

The ops are torchvision's (``v2.Pad(padding_mode="edge")`` + ``v2.RandomCrop``, and
``adjust_brightness`` / ``adjust_contrast`` / ``adjust_saturation`` / ``adjust_hue`` — the
formulas ``tests/test_augment.py`` checks against torchvision itself), applied to every clip of
the batch at once with per-clip factors: torchvision takes one factor per call, and calling it
clip by clip cost ~80 ms per 16-window batch at 64×64 (its per-call overhead and a per-clip RGB↔HSV
round trip), a fifth of a CPU training step; batched, the whole augmentation takes a few ms.
Unlike ``v2.ColorJitter``, the colour ops run in one fixed order (brightness, contrast,
saturation, hue) rather than a random one.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

GRAY = (0.2989, 0.587, 0.114)
"""Luma weights of torchvision's ``rgb_to_grayscale``."""


def _per_clip(x: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """``factor`` ``[N]`` shaped to broadcast against clips ``[N, T, 3, H, W]``."""
    return factor.to(x.dtype).view(-1, *([1] * (x.dim() - 1)))


def gray(x: torch.Tensor) -> torch.Tensor:
    """``[..., 3, H, W]`` → ``[..., 1, H, W]`` luma."""
    r, g, b = x.unbind(dim=-3)
    return (GRAY[0] * r + GRAY[1] * g + GRAY[2] * b).unsqueeze(-3)


def brightness(x: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    return (x * _per_clip(x, f)).clamp(0, 1)


def contrast(x: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """Blend towards each frame's mean luma (torchvision's ``adjust_contrast``)."""
    f = _per_clip(x, f)
    return (f * x + (1 - f) * gray(x).mean(dim=(-3, -2, -1), keepdim=True)).clamp(0, 1)


def saturation(x: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """Blend towards the pixel's luma (torchvision's ``adjust_saturation``)."""
    f = _per_clip(x, f)
    return (f * x + (1 - f) * gray(x)).clamp(0, 1)


def hue(x: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Rotate the hue by ``shift`` turns (in [-0.5, 0.5]): RGB → HSV (hexcone), h + shift, → RGB."""
    r, g, b = x.unbind(dim=-3)
    v, _ = x.max(dim=-3)
    c = v - x.min(dim=-3).values
    safe_c = torch.where(c > 0, c, torch.ones_like(c))
    s = c / torch.where(v > 0, v, torch.ones_like(v))
    h = torch.where(v == r, (g - b) / safe_c,  # the red sector wins ties, as torchvision's does
                    torch.where(v == g, (b - r) / safe_c + 2, (r - g) / safe_c + 4))
    h = torch.where(c > 0, h / 6, torch.zeros_like(h))
    h = torch.remainder(h + _per_clip(h, shift), 1.0)
    k = torch.remainder(torch.stack([5 + 6 * h, 3 + 6 * h, 1 + 6 * h], dim=-3), 6)  # R, G, B
    ramp = torch.minimum(k, 4 - k).clamp(0, 1)
    return (v.unsqueeze(-3) * (1 - s.unsqueeze(-3) * ramp)).clamp(0, 1)


class ClipAugment:
    """Random shift (edge pad, random crop back) then colour jitter, one draw per clip."""

    def __init__(self, cfg: Any, image_size: tuple[int, int]) -> None:
        self.cfg = cfg
        self.width = int(image_size[1])  # a camera's width: the side-by-side video splits at it

    def factors(self, generators: list[torch.Generator], cams: int) -> torch.Tensor:
        """``[B·C, 6]`` per clip (sample-major): row and column offset of the crop, brightness,
        contrast, saturation factors and hue shift, drawn as torchvision's ranges are
        (``[max(0, 1 − x), 1 + x]``; hue ``[−h, h]``; an offset in ``[0, 2·shift]``)."""
        u = torch.cat([torch.rand((cams, 6), generator=g, dtype=torch.float64) for g in generators])
        a = self.cfg
        out = torch.empty_like(u)
        out[:, :2] = torch.floor(u[:, :2] * (2 * a.shift + 1)).clamp(max=2 * a.shift)
        for j, x in enumerate((a.brightness, a.contrast, a.saturation), start=2):
            lo = max(0.0, 1.0 - x)
            out[:, j] = lo + u[:, j] * (1.0 + x - lo)
        out[:, 5] = (2 * u[:, 5] - 1) * a.hue
        return out

    def __call__(self, video: torch.Tensor, generators: list[torch.Generator]) -> torch.Tensor:
        """``video`` ``[B, 3, T, H, C·W]`` in [-1, 1] → the same shape, augmented; ``generators``: one per sample."""
        if len(generators) != video.shape[0]:
            raise ValueError(f"{len(generators)} augmentation streams for a batch of {video.shape[0]}")
        bsz, _, t, h, cw = video.shape
        cams, w, a = cw // self.width, self.width, self.cfg
        p = self.factors(generators, cams).to(video.device)  # drawn on the CPU: the same on every device
        clips = ((video + 1) / 2).clamp(0, 1).reshape(bsz, 3, t, h, cams, w).permute(0, 4, 2, 1, 3, 5)
        clips = clips.reshape(bsz * cams, t, 3, h, w)  # [N, T, 3, H, W], clip n = sample n // C, camera n % C
        if a.shift:
            s = a.shift
            pad = F.pad(clips.reshape(bsz * cams, t * 3, h, w), (s, s, s, s), mode="replicate")
            dev = video.device
            rows = p[:, 0].long()[:, None] + torch.arange(h, device=dev)  # [N, H]
            cols = p[:, 1].long()[:, None] + torch.arange(w, device=dev)  # [N, W]
            n = torch.arange(bsz * cams, device=dev)[:, None, None]
            clips = pad.permute(0, 2, 3, 1)[n, rows[:, :, None], cols[:, None, :]]  # [N, H, W, T·3]
            clips = clips.permute(0, 3, 1, 2).reshape(bsz * cams, t, 3, h, w)
        for j, (amount, op) in enumerate([(a.brightness, brightness), (a.contrast, contrast),
                                          (a.saturation, saturation)], start=2):
            if amount:
                clips = op(clips, p[:, j])
        if a.hue:
            clips = hue(clips, p[:, 5])
        out = clips.reshape(bsz, cams, t, 3, h, w).permute(0, 3, 2, 4, 1, 5).reshape(bsz, 3, t, h, cw)
        return out * 2 - 1
