"""Model geometry shared by every expert, and the named size profiles.

Joint attention concatenates the q/k/v of every expert, so all experts share depth,
head count and head width; only hidden and FFN widths differ per expert. A *size
profile* (``model.size``) fills every dimension; any field given explicitly under
``model.dims`` overrides its profile value.

A profile also sets what belongs to its scale besides the widths (:data:`PROFILE_COMPONENTS`):
the latent codec and text encoder of the slots the config leaves open (a config that names
the profile's component type gets the profile's fields under its own), and per-type
defaults of component fields (e.g. the MT-WAM heads' widths) that no config layer sets.
``wamkit check`` then validates the whole composition (the codec's geometry, the text width).
"""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, model_validator

SIZES: dict[str, dict[str, int]] = {
    # contract tests and unit tests: a few thousand parameters
    "tiny": dict(hidden_dim=32, num_layers=4, num_heads=2, head_dim=16, ffn_dim=64,
                 action_hidden_dim=16, action_ffn_dim=32, text_dim=384, freq_dim=32),
    # the default: trains on 2 CPU cores in minutes
    "cpu": dict(hidden_dim=128, num_layers=6, num_heads=4, head_dim=32, ffn_dim=384,
                action_hidden_dim=64, action_ffn_dim=192, text_dim=384, freq_dim=64),
    # Wan2.2-TI2V-5B video expert + the Fast-WAM 1 B action expert (method-notes I)
    "paper": dict(hidden_dim=3072, num_layers=30, num_heads=24, head_dim=128, ffn_dim=14336,
                  action_hidden_dim=1024, action_ffn_dim=4096, text_dim=4096, freq_dim=256),
}


PROFILE_COMPONENTS: dict[str, dict[str, Any]] = {
    # unit tests: the weight-free codec and the packaged text encoder
    "tiny": {"slots": {"latent_codec": {"type": "space-to-depth"}, "text_encoder": {"type": "minilm"}}, "types": {}},
    # the CPU default: the data-fitted conv VAE (64 values per token for a 128-wide model) and MiniLM
    "cpu": {"slots": {"latent_codec": {"type": "conv-vae"}, "text_encoder": {"type": "minilm"}}, "types": {}},
    # the paper: Wan2.2-TI2V-5B's VAE (48 channels, x16 / x4) and umT5-XXL (4096), heads of 512 x 2 blocks, 16 heads
    "paper": {"slots": {"latent_codec": {"type": "wan22-vae"}, "text_encoder": {"type": "umt5"}}},
}
"""Per size: ``slots`` (the component of each open slot). Per-component field defaults at a size are
the components' own (``Component.size_defaults``)."""


def _fill_component(size: str, by_type: dict[str, dict[str, dict[str, Any]]], value: Any) -> Any:
    """The component's defaults at ``size`` under a component config dict (explicit fields win)."""
    if isinstance(value, dict) and size in by_type.get(value.get("type"), {}):
        return {**by_type[value["type"]][size], **value}
    return value


def apply_profile(size: str, data: dict[str, Any], registered: dict[str, list[str]] | None = None,
                  size_defaults: dict[str, dict[str, dict[str, dict[str, Any]]]] | None = None) -> dict[str, Any]:
    """``data`` (a raw ``model`` dict) with the profile's components and each component's defaults
    at ``size`` (``size_defaults``: kind -> type -> size -> fields); a slot's component is filled
    only where ``registered`` (kind -> names) has it."""
    by_kind = size_defaults or {}
    profile = PROFILE_COMPONENTS.get(size)
    if profile is None:
        return data
    data = dict(data)
    for slot, comp in profile["slots"].items():
        if registered is not None and comp["type"] not in registered.get(slot, ()):
            continue
        given = data.get(slot, "absent")
        if given == "absent":
            data[slot] = dict(comp)
        elif isinstance(given, dict) and given.get("type", comp["type"]) == comp["type"]:
            data[slot] = {**comp, **given}
    for key, kind in (("targets", "target"), ("teachers", "teacher")):
        if isinstance(data.get(key), dict):
            data[key] = {n: _fill_component(size, by_kind.get(kind, {}), v) for n, v in data[key].items()}
    for slot in ("branch", "backbone", "action_expert", "mask_policy", "latent_codec", "text_encoder"):
        if slot in data:
            data[slot] = _fill_component(size, by_kind.get(slot, {}), data[slot])
    return data


class ModelDims(BaseModel):
    """Dimensions of the video expert, the action expert and their shared attention."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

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
    """Mixin validator: fills ``dims`` (and the profile's components) from ``size`` before validation."""

    registered_components: ClassVar[dict[str, list[str]] | None] = None
    """Kind -> registered names of the schema's registry (set by the schema builder)."""
    size_defaults: ClassVar[dict[str, dict[str, dict[str, dict[str, Any]]]] | None] = None
    """Kind -> component type -> size -> field defaults, from the registry's ``Component.size_defaults``."""

    @model_validator(mode="before")
    @classmethod
    def _fill_dims(cls, data: Any) -> Any:
        if isinstance(data, dict):
            size = data.get("size", "cpu")
            # an unknown size is reported by the `size` field itself; fill from "cpu" so
            # that it is the only error
            size = size if size in SIZES else "cpu"
            data = {**apply_profile(size, data, cls.registered_components, cls.size_defaults),
                    "dims": resolve_dims(size, data.get("dims"))}
        return data
