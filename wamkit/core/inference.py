"""The inference-mode interface: how a world action model turns a reference clip into actions.

A mask policy names its mode (``MaskPolicy.inference()``); ``WorldActionModel.sample_actions``
looks the name up in the registry (hook ``register_inference_modes``) and hands the mode the
model, the reference latents, the context and the initial noise. The built-in modes
(``wamkit.runtime.inference``) are ``cached`` (Fast-WAM: one pass over the video fills a KV
cache, the action expert denoises against it), ``joint`` (video and actions denoised together on
one grid) and ``two_stage`` (IDM: imagine the video, then denoise the actions from its cache).

What the core reads from a mode, checked by ``plan()`` and the contract suite:

* ``closed`` — tokens present at inference never attend to training-only tokens. ``plan()``
  refuses a mask that breaks it (the cached actions would then differ from the training pass);
  a mode that denoises the whole training layout (``joint``) sets it False.
* ``cached_sampler`` — the mode samples through ``model.cached_sampler()``, so
  ``wamkit eval --compile`` compiles the prefill and the denoising step as whole graphs; other
  modes get their transformer blocks compiled.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import torch


class InferenceMode(ABC):
    """One way of sampling an action chunk; registered by class, used as ``cls()``."""

    kind: ClassVar[str] = "inference_mode"
    name: ClassVar[str] = ""
    closed: ClassVar[bool] = True
    """The mask must keep inference tokens off training-only tokens (see the module doc)."""
    cached_sampler: ClassVar[bool] = False
    """Samples through ``model.cached_sampler()`` (what ``--compile`` compiles whole)."""

    @abstractmethod
    def sample(self, model: Any, ref: torch.Tensor, ctx: Any, noise: torch.Tensor, steps: int,
               generator: Any = None) -> torch.Tensor:
        """``model``: the ``wamkit.runtime.wam.WorldActionModel`` (its ``cached_sampler()``,
        ``prefill``, ``action_velocity_cached``, ``velocities_full``, ``video_velocity``,
        ``sample_joint``, ``world_layout``, ``action_flow`` / ``video_flow``). Denoise ``noise`` ``[B, Ha, A]`` into an action chunk ``[B, Ha, A]`` in ``steps`` flow steps,
        given the reference latents ``[B, C, Tr, h, w]`` and the model's context ``ctx``
        (``model.context(text, proprio)``). ``generator`` (a ``torch.Generator`` or a
        ``SampleNoise``) draws any further noise, e.g. of the future video; draw it with
        ``model.noise(shape, generator)`` so a sample does not depend on its batch."""
