"""The test plugin's extension kinds, written against :mod:`wamkit.api` only: a mask pattern
(``frame_window``), an inference mode (``cached-midpoint``) with a mask policy that names it
(``uncond-midpoint``), and an attention backend (``chunked``)."""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import Field

from wamkit.api import AttentionBackend, InferenceMode, MaskPattern, RulesConfig, UncondMask, frame_ids, hookimpl


class FrameWindow(MaskPattern):
    """A query token sees the key tokens of its own frame and of the frame before (a sliding
    causal window of two frames)."""

    name = "frame_window"

    def block(self, query, key):
        gap = frame_ids(query)[:, None] - frame_ids(key)[None, :]
        return (gap >= 0) & (gap <= 1)


class CachedMidpoint(InferenceMode):
    """Fast-WAM's one-pass cache, integrated with the explicit midpoint rule (two action-expert
    passes per step, second-order accurate) instead of Euler."""

    name = "cached-midpoint"
    cached_sampler = True

    def sample(self, model, ref, ctx, noise, steps, generator=None):
        prefill, step = model.cached_sampler()
        cache, text_cache = prefill(ref, ctx), model.action_expert.context_cache(ctx)
        flow, x = model.action_flow, noise
        grid = flow.sigmas(steps).tolist()

        def velocity(a, sigma):
            t = torch.full((a.shape[0],), sigma * flow.T, device=a.device)
            return step(a, t, ctx, cache, text_cache)

        for s0, s1 in zip(grid[:-1], grid[1:]):
            mid = (s0 + s1) / 2
            x_mid = x + velocity(x, s0) * (mid - s0)
            x = x + velocity(x_mid, mid) * (s1 - s0)
        return x


class UncondMidpoint(UncondMask):
    """Fast-WAM's mask, sampled with :class:`CachedMidpoint`."""

    name = "uncond-midpoint"

    class Config(RulesConfig):
        type: Literal["uncond-midpoint"] = Field(default="uncond-midpoint",
                                                 description="Fast-WAM's mask, midpoint sampling.")

    def inference(self) -> str:
        return "cached-midpoint"


class Chunked(AttentionBackend):
    """Scaled dot-product attention over chunks of 4 queries (bounds the score matrix's memory)."""

    name = "chunked"
    chunk = 4

    def __call__(self, q, k, v, mask):
        out = []
        for start in range(0, q.shape[-2], self.chunk):
            rows = slice(start, start + self.chunk)
            m = mask
            if m is not None and m.ndim >= 2 and m.shape[-2] == q.shape[-2]:
                m = m[..., rows, :]
            out.append(F.scaled_dot_product_attention(q[..., rows, :], k, v, attn_mask=m))
        return torch.cat(out, dim=-2)


@hookimpl
def register_mask_patterns(register):
    register(FrameWindow)


@hookimpl
def register_inference_modes(register):
    register(CachedMidpoint)


@hookimpl
def register_mask_policies(register):
    register(UncondMidpoint)


@hookimpl
def register_attention_backends(register):
    register(Chunked)
