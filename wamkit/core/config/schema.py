"""The configuration schema, built from the live registry.

Each component slot (``model.backbone``, ``model.mask_policy``, every entry of
``model.targets``...) is a discriminated union on ``type`` over the configs of the
components registered for that kind, so a plugin's component validates like a
built-in one. The schema is rebuilt for each registry (plugins register after import).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Optional, Union

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, create_model, field_validator
from pydantic_core import PydanticCustomError

from wamkit.core.config.dims import SIZES, ModelDims, SizedDims
from wamkit.core.config.paths import LocalPath
from wamkit.core.config.sections import DataConfig, TrainConfig
from wamkit.core.interfaces import KINDS
from wamkit.core.registry import Registry
from wamkit.core.registry import registry as live_registry

SCHEMA_VERSION = 1

# kind -> (config path, default component name or None)
SLOTS: dict[str, tuple[str, str | None]] = {
    "backbone": ("model.backbone", "wan22-dit"),
    "action_expert": ("model.action_expert", "action-dit"),
    "branch": ("model.branch", None),
    "mask_policy": ("model.mask_policy", "uncond"),
    "latent_codec": ("model.latent_codec", "space-to-depth"),
    "text_encoder": ("model.text_encoder", "minilm"),
}

# kind -> config path of the named instances of kinds a config holds several of
POOLS: dict[str, str] = {"target": "model.targets", "teacher": "model.teachers", "field_producer": "data.fields"}


def _check_tag(kind: str, names: list[str]):
    def check(value: Any) -> Any:
        if isinstance(value, dict):
            tag = value.get("type")
            if tag is None:
                raise PydanticCustomError(
                    "missing_type", "missing 'type' (allowed: {allowed})", {"allowed": ", ".join(names)}
                )
            if tag not in names:
                raise PydanticCustomError(
                    "unknown_component",
                    "unknown {kind} '{tag}' (allowed: {allowed})",
                    {"kind": kind, "tag": tag, "allowed": ", ".join(names) or "none registered"},
                )
        return value

    return BeforeValidator(check)


def component_union(reg: Registry, kind: str) -> Any:
    """``Annotated`` union of the registered configs of ``kind`` (None when empty)."""
    configs = [e.obj.Config for e in reg.entries(kind)]
    names = reg.names(kind)
    if not configs:
        return None
    union = configs[0] if len(configs) == 1 else Annotated[Union[tuple(configs)], Field(discriminator="type")]
    return Annotated[union, _check_tag(kind, names)]


def _slot_field(reg: Registry, kind: str, default: str | None) -> tuple[Any, Any]:
    union = component_union(reg, kind)
    names = reg.names(kind)
    desc = f"The {kind.replace('_', ' ')} component, chosen by `type` (registered: {', '.join(names) or 'none'})."
    if union is None:
        def nothing_registered(value: Any) -> Any:
            if value is not None:
                raise PydanticCustomError("no_component", "no {kind} plugin is registered", {"kind": kind})
            return value

        return (Annotated[Optional[None], BeforeValidator(nothing_registered)],
                Field(default=None, description=desc + " No plugin provides one yet."))
    if default is not None and default in names:
        cfg_cls = reg.get(kind, default).Config
        return (union, Field(default_factory=cfg_cls, description=desc))
    return (Optional[union], Field(default=None, description=desc))


class _Base(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def build_schema(reg: Registry | None = None) -> type[BaseModel]:
    """The top-level config model (``WamConfig``) for ``reg`` (default: the live registry)."""
    reg = reg or live_registry()
    cached = getattr(reg, "_schema", None)
    if cached is not None:
        return cached

    slots = {kind: _slot_field(reg, kind, default) for kind, (_, default) in SLOTS.items()}
    target_union = component_union(reg, "target")
    target_type = dict[str, Optional[target_union]] if target_union is not None else dict[str, None]
    teacher_union = component_union(reg, "teacher")
    teacher_type = dict[str, Optional[teacher_union]] if teacher_union is not None else dict[str, None]

    ModelConfig = create_model(
        "ModelConfig",
        __base__=(SizedDims, _Base),
        __doc__="The model: geometry, components and training targets.",
        size=(Literal[tuple(SIZES)], Field(default="cpu", description="Named size profile that fills `dims`: " + ", ".join(SIZES) + ".")),
        dims=(ModelDims, Field(description="Dimensions; explicit values override the size profile.")),
        targets=(target_type, Field(default_factory=dict, description=(
            "Prediction targets by instance name; each picks its plugin with `type`. "
            "Set an entry to null to drop an inherited target."))),
        teachers=(teacher_type, Field(default_factory=dict, description=(
            "Frozen teachers by name (targets refer to them by this name); each picks its plugin with `type`."))),
        init_from=(Optional[LocalPath], Field(default=None, description=(
            "A run folder (its last checkpoint) or checkpoint folder whose video expert and proprio encoder start "
            "this model (e.g. a `video-pretrain` run), or a Fast-WAM checkpoint (.safetensors file, shard folder or "
            "lerobot `pretrained_model` folder, official or lerobot `fastwam` key layout: both experts and the "
            "proprio encoder; its flow targets must predict velocity), or the Hub repo id of one found in the HF "
            "hub cache (never downloaded; the folder found is written into the run's config); loaded strictly by "
            "`wamkit train`, not on resume."))),
        attention=(Literal[tuple(reg.names("attention_backend"))] if reg.names("attention_backend") else str, Field(
            default="sdpa", description=(
                "The attention kernel, a registered attention backend (registered: "
                + (", ".join(reg.names("attention_backend")) or "none") + "); set process-wide when the model is built."))),
        **slots,
    )

    def _drop_nulls(cls, v: dict) -> dict:
        return {k: t for k, t in v.items() if t is not None}

    def _cached_init(cls, v: Optional[str]) -> Optional[str]:
        """A repo id (``org/name``, no such path here) → its snapshot in the HF hub cache."""
        from wamkit.core.hub_cache import cached_model, looks_like_repo_id

        if v is None or not looks_like_repo_id(v):
            return v
        found, _ = cached_model(v)
        return v if found is None else str(found)  # not cached: the plan names where it looked

    ModelConfig = create_model(
        "ModelConfig",
        __base__=ModelConfig,
        __validators__={"_targets": field_validator("targets", "teachers")(_drop_nulls),
                        "_init": field_validator("init_from")(_cached_init)},
    )
    ModelConfig.registered_components = {kind: reg.names(kind) for kind in SLOTS}
    ModelConfig.size_defaults = {kind: {e.name: e.obj.size_defaults for e in reg.entries(kind) if e.obj.size_defaults}
                                 for kind in KINDS}

    field_union = component_union(reg, "field_producer")
    field_type = dict[str, Optional[field_union]] if field_union is not None else dict[str, None]
    DataCfg = create_model(
        "DataConfig",
        __base__=DataConfig,
        __validators__={"_fields": field_validator("fields")(_drop_nulls)},
        fields=(field_type, Field(default_factory=dict, description=(
            "Extra batch fields read from the dataset, by name; each picks its field producer with `type` "
            "(e.g. `future-state` for a target that needs `proprio.future`). Set an entry to null to drop it."))),
    )

    WamConfig = create_model(
        "WamConfig",
        __base__=_Base,
        __doc__="A complete wamkit configuration (what a preset resolves to).",
        name=(str, Field(default="custom", max_length=200, description="Preset or run name.")),
        description=(str, Field(default="", max_length=1000, description=(
            "One-line description shown by `wamkit presets list`."))),
        schema_version=(int, Field(default=SCHEMA_VERSION, description="Config schema version this file was written for.")),
        model=(ModelConfig, Field(default_factory=ModelConfig, description="Model geometry, components and targets.")),
        data=(DataCfg, Field(default_factory=DataCfg, description="Training data.")),
        train=(TrainConfig, Field(default_factory=TrainConfig, description="Optimisation and run settings.")),
    )
    reg._schema = WamConfig  # type: ignore[attr-defined]
    return WamConfig
