"""Plugin manager and component registry.

Loading order: the built-in modules of :data:`DEFAULT_PLUGINS`, then every plugin of the
``wamkit`` entry-point group (optionally limited by ``WAMKIT_LOAD_PLUGINS``), then
``check_pending()``. Each ``register_<kind>s`` hook implementation is then called once
per plugin with a ``register`` callback bound to that plugin, so the registry knows who
contributed each component, rejects duplicates naming both plugins, and reports a hook
that raises with the plugin's name. ``WAMKIT_TRACE_PLUGINS=1`` prints every hook call.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import os
import sys
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Iterator, Mapping

import pluggy

from wamkit.core import hookspecs
from wamkit.core.attention import AttentionBackend
from wamkit.core.config.dims import SIZES
from wamkit.core.errors import PluginError, UnknownComponent
from wamkit.core.interfaces import (KINDS, Component, ComponentConfig, FittedCodec, FittedCodecConfig, FlowConfig,
                                    FlowTarget, MaskPolicyConfig, TargetConfig)
from wamkit.core.inference import InferenceMode
from wamkit.core.io import load_yaml
from wamkit.core.masks import MaskPattern
from wamkit.core.runs import RUN_NAME
from wamkit.core.simulators import Simulator

ENTRY_POINT_GROUP = "wamkit"

DEFAULT_PLUGINS: tuple[str, ...] = (
    "wamkit.components.models",
    "wamkit.components.encoders",
    "wamkit.components.teachers",
    "wamkit.components.masks",
    "wamkit.components.attention",
    "wamkit.components.targets",
    "wamkit.components.mtwam.streams",
    "wamkit.components.fields",
    "wamkit.components.presets",
    "wamkit.runtime.inference",
    "wamkit.runtime.eval.simulators",
    "wamkit.cli.commands",
    "wamkit.cli.data",
    "wamkit.cli.cache",
    "wamkit.cli.report",
    "wamkit.cli.world",
    "wamkit.cli.lerobot",
)

HOOK_KIND: dict[str, str] = {
    "register_backbones": "backbone",
    "register_action_experts": "action_expert",
    "register_branches": "branch",
    "register_targets": "target",
    "register_mask_policies": "mask_policy",
    "register_latent_codecs": "latent_codec",
    "register_text_encoders": "text_encoder",
    "register_teachers": "teacher",
    "register_field_producers": "field_producer",
    "register_simulators": "simulator",
    "register_mask_patterns": "mask_pattern",
    "register_inference_modes": "inference_mode",
    "register_attention_backends": "attention_backend",
    "register_presets": "preset",
    "register_commands": "command",
}
"""Hook name → registry kind (every component kind of ``KINDS`` plus simulators, the extension kinds of
:data:`EXTENSIONS`, presets and commands)."""

EXTENSIONS: dict[str, type] = {"mask_pattern": MaskPattern, "inference_mode": InferenceMode,
                               "attention_backend": AttentionBackend}
"""Registered classes with a name and methods but no config: kind → interface."""


@dataclass
class Registration:
    kind: str
    name: str
    obj: Any
    plugin: str


@dataclass
class PluginInfo:
    name: str
    version: str
    module: str
    builtin: bool
    hooks: list[str] = field(default_factory=list)
    error: str | None = None
    """Why the plugin is disabled (it failed to import or broke a registration contract)."""


class Registry:
    """Everything the loaded plugins registered, by kind and name."""

    def __init__(self) -> None:
        self._items: dict[str, dict[str, Registration]] = {k: {} for k in HOOK_KIND.values()}
        self.plugins: dict[str, PluginInfo] = {}

    # -- adding
    def add(self, kind: str, name: str, obj: Any, plugin: str) -> None:
        owner = self._items[kind].get(name)
        if owner is not None:
            raise PluginError(duplicate(kind, name, owner.plugin, plugin))
        self._items[kind][name] = Registration(kind, name, obj, plugin)

    # -- reading
    def names(self, kind: str) -> list[str]:
        return sorted(self._items[kind])

    def entries(self, kind: str) -> list[Registration]:
        return [self._items[kind][n] for n in self.names(kind)]

    def entry(self, kind: str, name: str) -> Registration:
        if name not in self._items[kind]:
            raise UnknownComponent(kind, name, self.names(kind), self.broken())
        return self._items[kind][name]

    def plugin_of(self, kind: str, name: str) -> str:
        """The plugin that registered ``kind`` ``name`` (``"?"`` when none did): for error lines."""
        found = self._items.get(kind, {}).get(name)
        return found.plugin if found is not None else "?"

    def broken(self) -> dict[str, str]:
        """Disabled plugins and why (only when loaded with ``isolate=True``)."""
        return {n: i.error for n, i in self.plugins.items() if i.error}

    def get(self, kind: str, name: str) -> Any:
        return self.entry(kind, name).obj

    def mask_patterns(self) -> dict[str, tuple[Any, str]]:
        """Mask pattern name → (an instance, its plugin): what :func:`wamkit.core.masks.build_mask` reads."""
        return {e.name: (e.obj(), e.plugin) for e in self.entries("mask_pattern")}

    def contributed_by(self, plugin: str) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for kind, items in self._items.items():
            for reg in items.values():
                if reg.plugin == plugin:
                    out.setdefault(kind, []).append(reg.name)
        return {k: sorted(v) for k, v in out.items()}


def _check_class(kind: str, cls: Any, iface: type, plugin: str, concrete: bool = False) -> tuple[str, str]:
    """``(where, name)`` of a class registered as ``kind``: a subclass of ``iface`` with a valid ``name``
    (and, ``concrete``, every abstract method implemented)."""
    where = f"plugin {plugin!r}: {kind} {getattr(cls, '__name__', cls)!r}"
    if not (isinstance(cls, type) and issubclass(cls, iface)):
        raise PluginError(f"{where} must be a subclass of {iface.__module__}.{iface.__name__}")
    name = getattr(cls, "name", "")
    if not isinstance(name, str) or not name or not name.replace("-", "").replace("_", "").isalnum():
        raise PluginError(f"{where} needs a class attribute `name` (letters, digits, '-', '_')")
    if concrete and inspect.isabstract(cls):
        raise PluginError(f"{where} does not implement {', '.join(sorted(cls.__abstractmethods__))}")
    return where, name


def check_component(kind: str, cls: Any, plugin: str) -> str:
    """Validate a component class against its kind's interface; returns its name."""
    where, name = _check_class(kind, cls, KINDS[kind], plugin)
    config = getattr(cls, "Config", None)
    if not (isinstance(config, type) and issubclass(config, ComponentConfig)):
        raise PluginError(f"{where} needs a `Config` subclass of wamkit.core.interfaces.ComponentConfig")
    type_field = config.model_fields.get("type")
    if type_field is None or getattr(type_field.annotation, "__args__", None) != (name,):
        raise PluginError(f"{where}: Config must declare `type: Literal[{name!r}] = {name!r}`")
    if config.model_config.get("extra") != "forbid":
        raise PluginError(f"{where}: Config must keep extra='forbid'")
    undocumented = [f for f, info in config.model_fields.items() if not info.description]
    if undocumented:
        raise PluginError(f"{where}: Config fields without a description: {', '.join(undocumented)}")
    for size, fields in cls.size_defaults.items():
        unknown = sorted(set(fields) - set(config.model_fields))
        if size not in SIZES or unknown:
            raise PluginError(f"{where}: size_defaults[{size!r}] " + (
                f"names no size (sizes: {', '.join(SIZES)})" if size not in SIZES else
                f"sets fields its Config does not have: {', '.join(unknown)}"))
    for protocol, base in ((FlowTarget, FlowConfig), (FittedCodec, FittedCodecConfig)):
        if issubclass(cls, protocol) and not issubclass(config, base):  # the core reads its fields
            raise PluginError(f"{where} is a {protocol.__name__}, so its Config must derive from "
                              f"wamkit.api.{base.__name__}")
    for k, base in (("target", TargetConfig), ("mask_policy", MaskPolicyConfig)):
        if kind == k and not issubclass(config, base):  # the core reads its fields
            raise PluginError(f"{where}: a {kind.replace('_', ' ')}'s Config must derive from "
                              f"wamkit.api.{base.__name__}")
    return name


def check_simulator(cls: Any, plugin: str) -> str:
    """Validate a simulator class's declarations (see :class:`wamkit.core.simulators.Simulator`)."""
    where, name = _check_class("simulator", cls, Simulator, plugin, concrete=True)
    tasks = cls.default_tasks
    if not (isinstance(tasks, tuple) and tasks and all(isinstance(t, str) and t for t in tasks)):
        raise PluginError(f"{where}: default_tasks must be a non-empty tuple of task names, got {tasks!r}")
    if not (isinstance(cls.action_dim, int) and cls.action_dim > 0):
        raise PluginError(f"{where}: action_dim must be a positive int (the width of one action), "
                          f"got {cls.action_dim!r}")
    if not (isinstance(cls.max_steps, int) and cls.max_steps > 0):
        raise PluginError(f"{where}: max_steps must be a positive int, got {cls.max_steps!r}")
    size = cls.image_size
    if not (isinstance(size, tuple) and len(size) == 2 and all(isinstance(x, int) and x > 0 for x in size)):
        raise PluginError(f"{where}: image_size must be (H, W) positive ints, got {size!r}")
    return name


def check_extension(kind: str, cls: Any, plugin: str) -> str:
    """Validate a mask pattern, inference mode or attention backend class: a concrete subclass of
    its interface with a valid ``name``."""
    where, name = _check_class(kind, cls, EXTENSIONS[kind], plugin, concrete=True)
    try:
        cls()
    except Exception as exc:
        raise PluginError(f"{where} cannot be built without arguments (the core calls {cls.__name__}()): {exc!r}")
    if kind == "inference_mode" and not (isinstance(cls.closed, bool) and isinstance(cls.cached_sampler, bool)):
        raise PluginError(f"{where}: `closed` and `cached_sampler` must be bools")
    return name


def _trace(msg: str) -> None:
    if os.environ.get("WAMKIT_TRACE_PLUGINS") == "1":
        print(f"[wamkit plugins] {msg}", file=sys.stderr)


def _allowlist() -> set[str] | None:
    raw = os.environ.get("WAMKIT_LOAD_PLUGINS")
    if raw is None:
        return None
    return {p.strip() for p in raw.split(",") if p.strip()}


def _dist_version(dist: Any) -> str:
    try:
        return dist.version if dist is not None else "unknown"
    except Exception:  # pragma: no cover - broken metadata
        return "unknown"


def make_plugin_manager(extra: tuple[Any, ...] = (), entry_points: bool = True,
                        isolate: bool = False) -> tuple[pluggy.PluginManager, dict[str, PluginInfo]]:
    """A plugin manager with built-ins, entry-point plugins and ``extra`` plugin objects.
    ``isolate``: a third-party plugin that fails to import or implements an unknown hook is
    left out and recorded (``PluginInfo.error``) instead of failing the whole load."""
    from wamkit.core import __version__

    pm = pluggy.PluginManager("wamkit")
    pm.add_hookspecs(hookspecs)
    infos: dict[str, PluginInfo] = {}
    for modname in DEFAULT_PLUGINS:
        mod = importlib.import_module(modname)
        pm.register(mod, name=modname)
        infos[modname] = PluginInfo(modname, __version__, modname, builtin=True)
    if entry_points:
        allow = _allowlist()
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            if allow is not None and ep.name not in allow:
                _trace(f"skip entry point {ep.name!r} (not in WAMKIT_LOAD_PLUGINS)")
                continue
            if pm.has_plugin(ep.name):
                continue
            try:
                mod = ep.load()
            except Exception as exc:
                msg = f"plugin {ep.name!r} ({ep.value}) failed to import: {exc!r}"
                if not isolate:
                    raise PluginError(msg) from exc
                infos[ep.name] = PluginInfo(ep.name, _dist_version(ep.dist), ep.value, builtin=False, error=msg)
                continue
            _trace(f"load entry point {ep.name!r} -> {ep.value}")
            pm.register(mod, name=ep.name)
            infos[ep.name] = PluginInfo(ep.name, _dist_version(ep.dist), ep.value, builtin=False)
    for obj in extra:
        name = getattr(obj, "__name__", None) or type(obj).__name__
        pm.register(obj, name=name)
        infos[name] = PluginInfo(name, "local", getattr(obj, "__module__", name), builtin=False)
    while True:
        try:
            pm.check_pending()
            break
        except pluggy.PluginValidationError as exc:
            name = pm.get_name(exc.plugin)
            msg = f"plugin {name!r}: {exc}"
            if not isolate or infos.get(name, PluginInfo(name, "", "", True)).builtin:
                raise PluginError(msg) from exc
            pm.unregister(exc.plugin)
            infos[name].error = msg
    return pm, infos


def load_registry(extra: tuple[Any, ...] = (), entry_points: bool = True, isolate: bool = False) -> Registry:
    """Load all plugins and collect their registrations.

    By default any plugin error raises :class:`PluginError` (what tests and contract checks
    want). With ``isolate`` (the process-wide :func:`registry`, so every command) a broken
    third-party plugin — one that fails to import, raises in a hook, breaks a registration
    contract or reuses a taken name — is disabled as a whole: none of its registrations are
    kept, and ``Registry.broken()`` / ``PluginInfo.error`` say why. Built-ins always raise."""
    pm, infos = make_plugin_manager(extra, entry_points, isolate)
    reg = Registry()
    reg.plugins = infos
    staged: list[tuple[str, str, str, Any]] = []  # (plugin, kind, name, obj) in call order

    def fail(plugin: str, msg: str, exc: BaseException | None = None) -> None:
        if not isolate or reg.plugins[plugin].builtin:
            raise PluginError(msg) from exc
        if not reg.plugins[plugin].error:
            reg.plugins[plugin].error = msg

    for hook_name, kind in HOOK_KIND.items():
        caller = getattr(pm.hook, hook_name)
        for impl in caller.get_hookimpls():  # in registration order: built-ins first
            plugin = pm.get_name(impl.plugin) or "?"
            reg.plugins.setdefault(plugin, PluginInfo(plugin, "unknown", plugin, False)).hooks.append(hook_name)
            _trace(f"call {hook_name} of plugin {plugin!r}")

            def register(obj: Any, *, name: str | None = None, _kind: str = kind, _plugin: str = plugin) -> Any:
                key = _registered_name(_kind, obj, name, _plugin)
                _trace(f"  {_plugin} registers {_kind} {key!r}")
                staged.append((_plugin, _kind, key, obj))
                return obj

            try:
                impl.function(register=register)
            except PluginError as exc:
                fail(plugin, str(exc), exc)
            except Exception as exc:
                fail(plugin, f"plugin {plugin!r} raised in {hook_name}: {exc!r}", exc)
    # before anything is added, a name taken by an earlier plugin disables the later plugin whole
    # (its other registrations included); Registry.add keeps the same rule for direct callers
    owners: dict[tuple[str, str], str] = {}
    for plugin, kind, key, obj in staged:
        if reg.plugins[plugin].error:
            continue
        if (kind, key) in owners:
            fail(plugin, duplicate(kind, key, owners[kind, key], plugin))
        else:
            owners[kind, key] = plugin
    for plugin, kind, key, obj in staged:
        if not reg.plugins[plugin].error:
            reg.add(kind, key, obj, plugin)
    return reg


def duplicate(kind: str, name: str, first: str, second: str) -> str:
    """The error for a name that two plugins register."""
    return f"duplicate {kind} name {name!r}: registered by plugin {first!r} and again by plugin {second!r}"


def _registered_name(kind: str, obj: Any, name: str | None, plugin: str) -> str:
    if kind in KINDS:
        if name is not None and name != getattr(obj, "name", None):
            raise PluginError(f"plugin {plugin!r}: a component is registered under its class attribute "
                              f"`name`; got name={name!r} for {getattr(obj, '__name__', obj)!r}")
        return check_component(kind, obj, plugin)
    if kind == "simulator":
        return check_simulator(obj, plugin)
    if kind in EXTENSIONS:
        return check_extension(kind, obj, plugin)
    if kind == "preset":
        return preset_name(obj, name, plugin)
    if kind == "command":
        cname = name or getattr(obj, "name", None)
        if not cname or not callable(getattr(obj, "run", None)) or not callable(getattr(obj, "add_arguments", None)) \
                or not isinstance(getattr(obj, "help", None), str):
            raise PluginError(f"plugin {plugin!r}: a command needs a `name`, a `help` line, an "
                              f"`add_arguments(parser)` and a `run(args)` (see wamkit.api.Command)")
        return cname
    raise PluginError(f"unknown registration kind {kind!r}")  # pragma: no cover


_REGISTRY: Registry | None = None


def registry() -> Registry:
    """The process-wide registry, loaded on first use; a broken third-party plugin is disabled,
    not fatal (see :func:`load_registry`)."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = load_registry(isolate=True)
    return _REGISTRY


@contextlib.contextmanager
def using_registry(reg: Registry) -> Iterator[Registry]:
    """Temporarily make ``reg`` the process-wide registry (tests, tools)."""
    global _REGISTRY
    old, _REGISTRY = _REGISTRY, reg
    try:
        yield reg
    finally:
        _REGISTRY = old


def component(kind: str, name: str) -> type[Component]:
    return registry().get(kind, name)


def simulator(name: str) -> type[Simulator]:
    """The registered simulator ``name`` (``UnknownComponent`` lists the others)."""
    return registry().get("simulator", name)


def preset_name(obj: Any, name: str | None, plugin: str) -> str:
    """Registered name of a preset given as a path or a mapping (it names the default run folder,
    so it must be one path component)."""
    if isinstance(obj, (str, Path)):
        data = load_yaml(Path(obj))
        got = name or data.get("name") or Path(obj).stem
    elif isinstance(obj, Mapping):
        if not (name or obj.get("name")):
            raise PluginError(f"plugin {plugin!r}: a preset mapping needs a `name`")
        got = name or obj["name"]
    else:
        raise PluginError(f"plugin {plugin!r}: a preset must be a YAML path or a mapping, got {type(obj).__name__}")
    if not isinstance(got, str) or not RUN_NAME.fullmatch(got):
        raise PluginError(f"plugin {plugin!r}: preset name {got!r} must be letters, digits, '.', '_', '-' "
                          f"(it names the run folder)")
    return got
