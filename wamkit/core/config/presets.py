"""Presets, overlays and the resolution order of a config.

Resolution: component defaults < preset (after its ``extends`` chain) < ``--config FILE``
overlays < ``--set a.b=c`` overrides. Merging is a deep merge of mappings where ``null``
deletes a key, lists replace, and a mapping whose ``type`` changes replaces the old one
whole (the old component's fields do not belong to the new one).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml
from pydantic import BaseModel, ValidationError

from wamkit.core.errors import ConfigError, UnknownComponent
from wamkit.core.io import load_yaml, strict_yaml
from wamkit.core.registry import Registry
from wamkit.core.registry import registry as live_registry


def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(dict(base))
    for key, val in over.items():
        old = out.get(key)
        if val is None:
            out.pop(key, None)
        elif isinstance(val, Mapping) and isinstance(old, Mapping) and val.get("type", old.get("type")) == old.get("type"):
            out[key] = deep_merge(old, val)
        else:
            out[key] = copy.deepcopy(val)
    return out


def preset_data(name: str, reg: Registry | None = None, _seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """The raw mapping of preset ``name`` with its ``extends`` chain merged in."""
    reg = reg or live_registry()
    if name in _seen:
        raise ConfigError([f"extends: preset cycle {' -> '.join((*_seen, name))}"])
    try:
        src = reg.get("preset", name)
    except UnknownComponent as exc:
        raise ConfigError([f"preset: unknown preset {name!r} (allowed: {', '.join(exc.allowed)})"]) from None
    data = load_yaml(Path(src)) if isinstance(src, (str, Path)) else copy.deepcopy(dict(src))
    parents = data.pop("extends", None) or []
    if isinstance(parents, str):
        parents = [parents]
    merged: dict[str, Any] = {}
    for parent in parents:
        merged = deep_merge(merged, preset_data(parent, reg, (*_seen, name)))
    merged = deep_merge(merged, data)
    merged["name"] = data.get("name", name)
    return merged


def parse_set(expr: str) -> tuple[list[str], Any]:
    """``"a.b=c"`` → (``["a", "b"]``, YAML-parsed ``c``)."""
    if "=" not in expr:
        raise ConfigError([f"--set {expr}: expected PATH=VALUE, e.g. train.lr=3e-4"])
    path, raw = expr.split("=", 1)
    keys = [k for k in path.strip().split(".") if k]
    if not keys:
        raise ConfigError([f"--set {expr}: empty path"])
    try:
        value = strict_yaml(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        why = str(getattr(exc, "problem", None) or exc).splitlines()[0]
        raise ConfigError([f"--set {expr}: the value is not YAML ({why}); quote a literal string, e.g. "
                           f"--set '{path.strip()}=\"...\"'"]) from None
    if isinstance(value, dict) and any(v is None and ":" in str(k) for k, v in value.items()):
        raise ConfigError([f"--set {expr}: YAML needs a space after ':' in a mapping, e.g. {{type: idm}}"])
    return keys, value


def apply_set(data: dict[str, Any], expr: str) -> dict[str, Any]:
    keys, value = parse_set(expr)
    over: dict[str, Any] = {}
    node = over
    for k in keys[:-1]:
        node = node.setdefault(k, {})
    node[keys[-1]] = value
    return deep_merge(data, over)


def compose(preset: str | None = None, configs: Iterable[str | Path] = (), sets: Iterable[str] = (),
            reg: Registry | None = None) -> dict[str, Any]:
    """The raw merged mapping: preset < config files < --set overrides."""
    data: dict[str, Any] = preset_data(preset, reg) if preset else {}
    for path in configs:
        overlay = load_yaml(Path(path))
        if "extends" in overlay:
            base = overlay.pop("extends")
            for parent in [base] if isinstance(base, str) else base:
                data = deep_merge(data, preset_data(parent, reg))
        data = deep_merge(data, overlay)
    for expr in sets:
        data = apply_set(data, expr)
    return data


def resolve(preset: str | None = None, configs: Iterable[str | Path] = (), sets: Iterable[str] = (),
            reg: Registry | None = None) -> BaseModel:
    """Compose and validate; raises :class:`ConfigError` with one line per problem."""

    reg = reg or live_registry()
    data = compose(preset, configs, sets, reg)
    return validate(data, reg)


def validate(data: Mapping[str, Any], reg: Registry | None = None) -> BaseModel:
    from wamkit.core.config.schema import build_schema

    reg = reg or live_registry()
    schema = build_schema(reg)
    try:  # validators that read the registry (mask pattern names) get the one validating
        return schema.model_validate(dict(data), context={"registry": reg})
    except ValidationError as exc:
        raise ConfigError(format_errors(exc, schema, data)) from None


# --------------------------------------------------------------------------- errors


def _submodel(cls: Any, loc: tuple[Any, ...], data: Any) -> type[BaseModel] | None:
    """The pydantic model class at ``loc`` (following the input's ``type`` tags)."""
    for key in loc:
        if isinstance(data, Mapping):
            data = data.get(key)
        else:
            data = None
        cls = _field_model(cls, key, data)
        if cls is None:
            return None
    return cls


def _field_model(cls: Any, key: Any, value: Any) -> Any:
    import typing

    if isinstance(cls, type) and issubclass(cls, BaseModel):
        info = cls.model_fields.get(key) if isinstance(key, str) else None
        if info is None:
            return None
        return _unwrap(info.annotation, value)
    origin = typing.get_origin(cls)
    if origin is dict:
        return _unwrap(typing.get_args(cls)[1], value)
    if origin in (list, tuple):
        return _unwrap(typing.get_args(cls)[0], value)
    return None


def _unwrap(ann: Any, value: Any) -> Any:
    import typing

    origin = typing.get_origin(ann)
    if origin is typing.Annotated:
        return _unwrap(typing.get_args(ann)[0], value)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        members = [a for a in typing.get_args(ann) if a is not type(None)]
        tag = value.get("type") if isinstance(value, Mapping) else None
        for m in members:
            m = _unwrap(m, value)
            if isinstance(m, type) and issubclass(m, BaseModel):
                f = m.model_fields.get("type")
                if f is None or tag is None or tag in (getattr(f.annotation, "__args__", ()) or ()):
                    return m
            elif typing.get_origin(m) in (dict, list, tuple):
                return m
        return None
    return ann


def format_errors(exc: ValidationError, schema: type[BaseModel], data: Mapping[str, Any]) -> list[str]:
    lines: list[str] = []
    for err in exc.errors(include_url=False):
        loc = _config_loc(err["loc"], data)
        path = ".".join(str(p) for p in loc) or "(root)"
        kind, msg, ctx = err["type"], err["msg"], err.get("ctx") or {}
        if kind == "extra_forbidden":
            parent = _submodel(schema, loc[:-1], data)
            allowed = ", ".join(parent.model_fields) if parent else "?"
            lines.append(f"{path}: unknown field (allowed: {allowed})")
        elif kind in ("literal_error", "enum"):
            lines.append(f"{path}: invalid value {_shown(err.get('input'))} (allowed: {str(ctx.get('expected', '?')).replace(' or ', ', ')})")
        elif kind in ("unknown_component", "missing_type", "union_tag_invalid"):
            lines.append(f"{path}.type: {msg}" if kind != "union_tag_invalid" else
                         f"{path}.type: unknown tag {ctx.get('tag')!r} (allowed: {ctx.get('expected_tags')})")
        elif kind == "missing":
            lines.append(f"{path}: required field is missing")
        else:
            msg = msg.replace("Input should be", "must be").replace("Value error, ", "")
            got = err.get("input")
            suffix = f" (got {_shown(got)})" if got is not None and not isinstance(got, (dict, list)) else ""
            lines.append(f"{path}: {msg}{suffix}")
    return list(dict.fromkeys(lines))


def _shown(value: Any, limit: int = 80) -> str:
    """``repr(value)`` for an error line, a long value cut to its start and its length (a 10 MB
    description is refused in one short line, not echoed)."""
    text = repr(value)
    if len(text) <= limit:
        return text
    size = f"{len(value):,} characters" if isinstance(value, str) else f"{len(text):,} characters as text"
    return f"{text[:limit - 20]}... ({size})"


def _config_loc(loc: tuple[Any, ...], data: Any) -> tuple[Any, ...]:
    """``loc`` without the entries pydantic inserts: union tags and validator names."""
    out: list[Any] = []
    node = data
    for p in loc:
        if isinstance(p, str) and (p.startswith("function-") or "[" in p):
            continue
        if isinstance(node, Mapping) and p not in node and node.get("type") == p:
            continue  # discriminated-union member tag
        out.append(p)
        node = node.get(p) if isinstance(node, Mapping) else None
    return tuple(out)


def dump_yaml(config: BaseModel) -> str:
    """Fully resolved config as YAML (tuples as lists, defaults included)."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
