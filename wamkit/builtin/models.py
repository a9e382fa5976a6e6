"""Built-in experts: the Wan2.2-style video DiT and the Fast-WAM action DiT."""

from __future__ import annotations

from ..hookspecs import hookimpl
from ..models.action_dit import ActionDiT
from ..models.wan_dit import WanVideoDiT


@hookimpl
def register_backbones(register):
    register(WanVideoDiT)


@hookimpl
def register_action_experts(register):
    register(ActionDiT)
