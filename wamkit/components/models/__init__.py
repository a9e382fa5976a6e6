"""Built-in experts: the Wan2.2-style video DiT and the Fast-WAM action DiT."""

from __future__ import annotations

from wamkit.components.models.action_dit import ActionDiT
from wamkit.components.models.wan_dit import WanVideoDiT
from wamkit.core.hookspecs import hookimpl


@hookimpl
def register_backbones(register):
    register(WanVideoDiT)


@hookimpl
def register_action_experts(register):
    register(ActionDiT)
