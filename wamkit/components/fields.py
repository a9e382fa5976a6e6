"""Built-in field producers: batch fields read from the dataset for targets that need them."""

from __future__ import annotations

from typing import Literal, Mapping, Optional

import torch
from pydantic import Field

from wamkit.core.hookspecs import hookimpl
from wamkit.core.interfaces import ComponentConfig, FieldProducer


class FutureState(FieldProducer):
    """The state ``offset`` frames after the current one (default: the outcome of the action chunk),
    normalised as ``proprio`` is: ``<field>`` ``[proprio_dim]`` and ``<field>_valid`` ``[]`` (False
    where the offset lies past the episode's end)."""

    name = "future-state"

    class Config(ComponentConfig):
        type: Literal["future-state"] = Field(default="future-state", description="A future state column.")
        key: str = Field(default="observation.state", description="Dataset column to read (normalised with its "
                                                                    "dataset statistics: use data.state_key).")
        offset: Optional[int] = Field(default=None, ge=1, description=(
            "Frames after the current one; null: the action horizon (the state after the chunk's last action)."))
        field: str = Field(default="proprio.future", description=(
            "Batch key produced; `<field>_valid` comes with it."))

    def offset(self) -> int:
        return self.config.offset or self.ctx.geometry.action_horizon

    def columns(self) -> dict[str, list[int]]:
        return {self.config.key: [self.offset()]}

    def fields(self) -> dict[str, tuple[int, ...]]:
        return {self.config.field: (self.ctx.geometry.proprio_dim,), f"{self.config.field}_valid": ()}

    def produce(self, window: Mapping[str, torch.Tensor], normalize) -> dict[str, torch.Tensor]:
        key, f = self.config.key, self.config.field
        return {f: normalize(key, window[key][0].float()), f"{f}_valid": ~window[f"{key}_is_pad"][0]}


@hookimpl
def register_field_producers(register):
    register(FutureState)
