"""A third-party-style plugin: a `future-proprio` target, a preset that uses it, a CLI verb, a
simulator (`point-reach`, :mod:`wamkit_testplugin.sim`) and one of each extension kind — a mask
pattern, an inference mode with a mask policy that names it, an attention backend
(:mod:`wamkit_testplugin.kernels`).

Written only against wamkit's public plugin API (:mod:`wamkit.api`); wamkit's tests install it and expect it to show up in
``wamkit plugins``, validate in a preset and pass the contract suite.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Mapping

import torch
from pydantic import Field
from torch import nn

from wamkit.api import (EXIT_OK, BuildContext, Command, ComponentConfig, PredictionTarget, TargetConfig, TargetOutput,
                        add_config_args, config_from_args, hookimpl)


class FutureProprio(PredictionTarget):
    """Predict the proprio state at the end of the action chunk from the action tokens."""

    name = "future-proprio"
    carrier = "action"
    requires = ("proprio.future", "proprio.future_valid")

    class Config(TargetConfig):
        type: Literal["future-proprio"] = Field(default="future-proprio", description="Future proprio state target.")
        weight: float = Field(default=0.1, ge=0, description="λ of this loss in the total loss.")

    def __init__(self, config: ComponentConfig, ctx: BuildContext) -> None:
        super().__init__(config, ctx)
        self._head = nn.Sequential(nn.LayerNorm(ctx.dims.action_hidden_dim),
                                   nn.Linear(ctx.dims.action_hidden_dim, ctx.geometry.proprio_dim))

    def head(self) -> nn.Module:
        return self._head

    def predict(self, carrier_out: torch.Tensor) -> torch.Tensor:
        """``[B, Ha, D_a]`` action hidden states → ``[B, proprio_dim]``."""
        return self._head(carrier_out.mean(dim=1))

    def loss(self, prediction: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> TargetOutput:
        err = (prediction.float() - batch["proprio.future"].float()).pow(2).mean(-1)
        valid = batch["proprio.future_valid"].float()
        return TargetOutput((err * valid).sum() / valid.sum().clamp_min(1.0))

    def example(self, batch_size: int, generator: torch.Generator):
        d, g = self.ctx.dims, self.ctx.geometry
        hidden = torch.randn(batch_size, g.action_horizon, d.action_hidden_dim, generator=generator)
        batch = {
            "proprio.future": torch.randn(batch_size, g.proprio_dim, generator=generator),
            "proprio.future_valid": torch.ones(batch_size, dtype=torch.bool),
        }
        return hidden.requires_grad_(True), batch


@hookimpl
def register_targets(register):
    register(FutureProprio)


from wamkit_testplugin.kernels import (register_attention_backends, register_inference_modes,  # noqa: E402,F401
                                       register_mask_patterns, register_mask_policies)


@hookimpl
def register_simulators(register):
    from wamkit_testplugin.sim import PointReach

    register(PointReach)


@hookimpl
def register_presets(register):
    register(Path(__file__).with_name("mt-wam-proprio.yaml"))


# the CLI verb of the plugin guide's section 4, as the guide shows it (its transcript runs in tests)
def _tokens_args(parser):
    add_config_args(parser, preset_required=True)   # --preset, --config, --set


def _tokens_run(args):
    from wamkit.api import plan

    asm = plan(config_from_args(args), encoders=False)
    for g in asm.layout:
        span = asm.layout.span(g.name)
        print(f"{g.name:12} [{span.start}, {span.stop})  expert={g.expert}  layers={g.layers or 'all'}")
    return EXIT_OK


@hookimpl
def register_commands(register):
    register(Command("tokens", "print the token layout of a preset", _tokens_args, _tokens_run))
