"""Built-in inference modes (hook ``register_inference_modes``; see :mod:`wamkit.core.inference`).

* ``cached`` (Fast-WAM): one pass over the inference groups fills a per-layer KV cache, then only
  the action expert runs per flow step;
* ``joint``: the whole training layout — future video and actions — denoised together;
* ``two_stage`` (IDM): the future video is imagined first (with what it reads under the mask),
  then the actions are denoised from the cache of the reference and the imagined video.

A plugin mode subclasses :class:`~wamkit.api.InferenceMode` (or one of these) and is named by a
mask policy's ``inference()``.
"""

from __future__ import annotations

from typing import Any

import torch

from wamkit.core.hookspecs import hookimpl
from wamkit.core.inference import InferenceMode


class CachedMode(InferenceMode):
    """One pass over the video, then the action expert against its KV cache per step."""

    name = "cached"
    cached_sampler = True

    def sample(self, model, ref: torch.Tensor, ctx: Any, noise: torch.Tensor, steps: int,
               generator: Any = None) -> torch.Tensor:
        prefill, step = model.cached_sampler()
        cache, text_cache = prefill(ref, ctx), model.action_expert.context_cache(ctx)
        return model.action_flow.sample(lambda a, t: step(a, t, ctx, cache, text_cache), noise, steps)


def _future_noise(model, ref: torch.Tensor, generator: Any) -> torch.Tensor:
    """``[B, C, Tf, h, w]`` initial noise of the future video."""
    shape = (ref.shape[0], ref.shape[1], model.asm.geometry.future_frames, *ref.shape[3:])
    return model.noise(shape, generator).to(ref.device, ref.dtype)


class JointMode(InferenceMode):
    """Future video and actions denoised together over the training layout."""

    name = "joint"
    closed = False

    def sample(self, model, ref: torch.Tensor, ctx: Any, noise: torch.Tensor, steps: int,
               generator: Any = None) -> torch.Tensor:
        return model.sample_joint(ref, _future_noise(model, ref, generator), noise, ctx, steps)[1]


class TwoStageMode(InferenceMode):
    """Imagine the future video without actions, then denoise the actions from its cache."""

    name = "two_stage"

    def sample(self, model, ref: torch.Tensor, ctx: Any, noise: torch.Tensor, steps: int,
               generator: Any = None) -> torch.Tensor:
        stage1 = model.world_layout()
        video = model.video_flow.sample(lambda v, t: model.video_velocity(ref, v, t, ctx, stage1),
                                        _future_noise(model, ref, generator), steps)
        cache, text_cache = model.prefill(ref, ctx, future=video), {}
        return model.action_flow.sample(
            lambda a, t: model.action_velocity_cached(a, t, ctx, cache, text_cache), noise, steps)


@hookimpl
def register_inference_modes(register):
    for cls in (CachedMode, JointMode, TwoStageMode):
        register(cls)
