"""Built-in flow-matching targets: future video latents and action chunks.

Both are carried by their expert's own output head. Their batch entries are written by
the training step that noises the inputs (see :class:`wamkit.flow.FlowMatching`):

* ``<name>.target`` velocity ``ε − x0``; ``<name>.valid`` validity of each frame/step;
  ``<name>.sigma`` ``[B]`` the sample's noise level (for the bell-shaped weight).
"""

from __future__ import annotations

from typing import Literal, Mapping

import torch
from pydantic import Field

from ..flow import FlowMatching, masked_mean
from ..hookspecs import hookimpl
from ..interfaces import BuildContext, ComponentConfig, PredictionTarget, TargetOutput


class _FlowConfig(ComponentConfig):
    weight: float = Field(default=1.0, ge=0, description="λ of this loss in the total loss.")
    shift: float = Field(default=5.0, gt=0, description="Time shift s of σ = s·u / (1 + (s−1)·u).")
    time_weighting: bool = Field(default=True, description="Multiply each sample's loss by the bell-shaped weight w(t).")


class _FlowTarget(PredictionTarget):
    key: str = ""

    def __init__(self, config: ComponentConfig, ctx: BuildContext) -> None:
        super().__init__(config, ctx)
        self.flow = FlowMatching(shift=config.shift)

    def _finish(self, per_sample: torch.Tensor, sigma: torch.Tensor) -> TargetOutput:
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

    class Config(_FlowConfig):
        type: Literal["video-flow"] = Field(default="video-flow", description="Future video latent flow matching.")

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

    class Config(_FlowConfig):
        type: Literal["action-flow"] = Field(default="action-flow", description="Action chunk flow matching.")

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
