"""Built-in flow-matching targets: future video latents and action chunks.

Both are carried by their expert's own output head. Their batch entries are written by
the training step that noises the inputs (see :class:`wamkit.core.flow.FlowMatching`):

* ``<name>.target`` velocity ``ε − x0``; ``<name>.valid`` validity of each frame/step;
  ``<name>.sigma`` ``[B]`` the sample's noise level (for the bell-shaped weight).

**Prediction parameterisation** (``predict``): what the carrier's head outputs. The loss,
the Euler sampler and every inference mode stay velocity-based; :meth:`wamkit.core.interfaces.FlowTarget.to_velocity`
converts the head output first:

* ``velocity``: the head predicts ``v = ε − x0`` directly (Wan2.2's pretrained weights);
* ``x0``: the head predicts the clean sample ``x̂0``; ``v̂ = (x_σ − x̂0) / max(σ, σ_min)``;
* ``residual`` (video only): ``x̂0 = reference latent + head output``, so a zero head (Wan
  init) starts at "copy the reference frame".

Why: with few model dims per token value (128-wide model, 3 072 values per token under
space-to-depth) a velocity head cannot represent the noise ε it must output, so the loss
has a floor no budget crosses; the clean sample lies on a low-dimensional manifold and can
be predicted (Li & He 2025, "Back to Basics: Let Denoising Generative Models Denoise").
"""

from __future__ import annotations

from typing import Literal, Mapping

import torch
from pydantic import Field

from wamkit.core.flow import masked_mean
from wamkit.core.hookspecs import hookimpl
from wamkit.core.interfaces import FlowConfig, FlowTarget, TargetOutput


class _FlowTarget(FlowTarget):
    """The built-ins' shared loss finish and contract example."""

    key: str = ""

    def _finish(self, per_sample: torch.Tensor, sigma: torch.Tensor) -> TargetOutput:
        """``per_sample`` ``[B]`` velocity MSE → the weighted loss (``loss_space``, ``time_weighting``)."""
        if self.config.loss_space == "x0":  # |x̂0 − x0| = max(σ, σ_min)·|v̂ − v| (x0 / residual), σ·|v̂ − v| (velocity)
            floor = 0.0 if self.parameterisation == "velocity" else self.config.sigma_min
            per_sample = per_sample * sigma.to(per_sample.device).clamp_min(floor).pow(2)
        raw = per_sample.mean()
        if self.config.time_weighting:
            per_sample = per_sample * self.flow.weight(sigma).to(per_sample.device)
        return TargetOutput(per_sample.mean(), {"unweighted": float(raw.detach())})

    def _example(self, shape: tuple[int, ...], valid_shape: tuple[int, ...], g: torch.Generator):
        pred = torch.randn(shape, generator=g).requires_grad_(True)
        valid = torch.rand(valid_shape, generator=g) > 0.25
        valid[:, 0] = True
        batch = {
            f"{self.key}.target": torch.randn(shape, generator=g),
            f"{self.key}.valid": valid,
            f"{self.key}.sigma": self.flow.sample_sigma(shape[0], g),
        }
        return pred, batch


class VideoFlowTarget(_FlowTarget):
    """Future-video flow matching: MSE on latent velocity, reference frames and padded
    latent frames excluded, per-sample bell weight."""

    name = "video-flow"
    key = "video"
    carrier = "video"
    requires = ("video.target", "video.valid", "video.sigma")

    class Config(FlowConfig):
        type: Literal["video-flow"] = Field(default="video-flow", description="Future video latent flow matching.")
        predict: Literal["velocity", "x0", "residual"] = Field(default="velocity", description=(
            "What the video head outputs: `velocity` ε − x0 (what Wan2.2 weights were trained for), `x0` the "
            "clean future latent, or `residual` the future latent minus the reference latent (zero head = copy "
            "the reference). x0/residual are converted to a velocity, so loss, sampler and inference are unchanged."))

    def loss(self, prediction: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> TargetOutput:
        """``prediction``/``video.target`` ``[B, C, Tf, h, w]`` (future frames only),
        ``video.valid`` ``[B, Tf]``, ``video.sigma`` ``[B]``."""
        target, valid = batch["video.target"], batch["video.valid"]
        if prediction.shape != target.shape:
            raise ValueError(f"video-flow: prediction {tuple(prediction.shape)} != target {tuple(target.shape)}")
        per_frame = (prediction.float() - target.float()).pow(2).mean(dim=(1, 3, 4))  # [B, Tf]
        return self._finish(masked_mean(per_frame, valid, dim=1), batch["video.sigma"])

    def example(self, batch_size: int, generator: torch.Generator):
        g = self.ctx.geometry
        return self._example((batch_size, g.latent_channels, g.future_frames, *g.grid),
                             (batch_size, g.future_frames), generator)


class ActionFlowTarget(_FlowTarget):
    """Action-chunk flow matching: MSE on action velocity, padded steps excluded,
    per-sample bell weight."""

    name = "action-flow"
    key = "action"
    carrier = "action"
    requires = ("action.target", "action.valid", "action.sigma")

    class Config(FlowConfig):
        type: Literal["action-flow"] = Field(default="action-flow", description="Action chunk flow matching.")
        predict: Literal["velocity", "x0"] = Field(default="velocity", description=(
            "What the action head outputs: `velocity` ε − x0, or `x0` the clean chunk (converted to a velocity)."))

    def loss(self, prediction: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> TargetOutput:
        """``prediction``/``action.target`` ``[B, Ha, A]``, ``action.valid`` ``[B, Ha]``."""
        target, valid = batch["action.target"], batch["action.valid"]
        if prediction.shape != target.shape:
            raise ValueError(f"action-flow: prediction {tuple(prediction.shape)} != target {tuple(target.shape)}")
        per_step = (prediction.float() - target.float()).pow(2).mean(dim=-1)  # [B, Ha]
        return self._finish(masked_mean(per_step, valid, dim=1), batch["action.sigma"])

    def example(self, batch_size: int, generator: torch.Generator):
        g = self.ctx.geometry
        return self._example((batch_size, g.action_horizon, g.action_dim), (batch_size, g.action_horizon), generator)


@hookimpl
def register_targets(register):
    register(VideoFlowTarget)
    register(ActionFlowTarget)
