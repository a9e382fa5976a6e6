"""Model geometry shared by every expert, and the named size profiles.

Joint attention concatenates the q/k/v of every expert, so all experts share depth,
head count and head width; only hidden and FFN widths differ per expert. A *size
profile* (``model.size``) fills every dimension; any field given explicitly under
``model.dims`` overrides its profile value.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

SIZES: dict[str, dict[str, int]] = {
    # contract tests and unit tests: a few thousand parameters
    "tiny": dict(hidden_dim=32, num_layers=4, num_heads=2, head_dim=16, ffn_dim=64,
                 action_hidden_dim=16, action_ffn_dim=32, text_dim=32, freq_dim=32),
    # the default: trains on 2 CPU cores in minutes
    "cpu": dict(hidden_dim=128, num_layers=6, num_heads=4, head_dim=32, ffn_dim=384,
                action_hidden_dim=64, action_ffn_dim=192, text_dim=384, freq_dim=64),
    # Wan2.2-TI2V-5B video expert + the Fast-WAM 1 B action expert (method-notes I)
    "paper": dict(hidden_dim=3072, num_layers=30, num_heads=24, head_dim=128, ffn_dim=14336,
                  action_hidden_dim=1024, action_ffn_dim=4096, text_dim=4096, freq_dim=256),
}


class ModelDims(BaseModel):
    """Dimensions of the video expert, the action expert and their shared attention."""

    model_config = ConfigDict(extra="forbid")

    hidden_dim: int = Field(gt=0, description="Video expert hidden width D_v.")
    num_layers: int = Field(gt=0, description="Transformer depth N, shared by every expert.")
    num_heads: int = Field(gt=0, description="Attention heads H, shared by every expert.")
    head_dim: int = Field(gt=0, description="Width of one attention head, shared by every expert.")
    ffn_dim: int = Field(gt=0, description="Video expert FFN inner width.")
    action_hidden_dim: int = Field(gt=0, description="Action expert hidden width D_a.")
    action_ffn_dim: int = Field(gt=0, description="Action expert FFN inner width.")
    text_dim: int = Field(gt=0, description="Width of the text encoder's token states.")
    freq_dim: int = Field(gt=0, description="Width of the sinusoidal flow-time embedding.")

    @property
    def attn_dim(self) -> int:
        """Inner width of the joint attention, ``num_heads * head_dim``."""
        return self.num_heads * self.head_dim


def resolve_dims(size: str, overrides: dict[str, Any] | None) -> dict[str, Any]:
    """The profile's dimensions updated with explicit ``overrides``."""
    if size not in SIZES:
        raise ValueError(f"unknown size {size!r} (allowed: {', '.join(SIZES)})")
    return {**SIZES[size], **(overrides or {})}


class SizedDims(BaseModel):
    """Mixin validator: fills ``dims`` from ``size`` before validation."""

    @model_validator(mode="before")
    @classmethod
    def _fill_dims(cls, data: Any) -> Any:
        if isinstance(data, dict):
            size = data.get("size", "cpu")
            # an unknown size is reported by the `size` field itself; fill from "cpu" so
            # that it is the only error
            data = {**data, "dims": resolve_dims(size if size in SIZES else "cpu", data.get("dims"))}
        return data
