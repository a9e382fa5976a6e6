"""One line for an exception raised inside a plugin's code while a command runs: which plugin,
which component and method, and the config path that selected the component (the traceback is
behind ``wamkit --debug``)."""

from __future__ import annotations

import argparse
from typing import Any


def _roots(reg: Any) -> dict[str, str]:
    """Top-level module of every third-party plugin → plugin name."""
    out = {}
    for name, info in reg.plugins.items():
        if not info.builtin and info.module:
            out[info.module.split(":")[0].split(".")[0]] = name
    return out


def _config_paths(config: Any, kind: str, name: str) -> list[str]:
    """Config paths whose component is ``kind`` ``name`` (``model.targets.depth``...)."""
    from wamkit.core.config.schema import SLOTS

    m, paths = config.model, []
    if kind in SLOTS and getattr(getattr(m, kind, None), "type", None) == name:
        paths.append(SLOTS[kind][0])
    groups = {"target": ("model.targets", m.targets), "teacher": ("model.teachers", m.teachers),
              "field_producer": ("data.fields", config.data.fields)}
    if kind in groups:
        prefix, items = groups[kind]
        paths += [f"{prefix}.{k}" for k, v in items.items() if getattr(v, "type", None) == name]
    return paths


def _registered(reg: Any, cls: type | None) -> tuple[str, str] | None:
    """``(kind, name)`` under which ``cls`` is registered, if it is a component."""
    from wamkit.core.interfaces import KINDS

    for kind in KINDS:
        for entry in reg.entries(kind):
            if cls is not None and entry.obj is cls:
                return kind, entry.name
    return None


def plugin_fault(exc: BaseException, reg: Any, args: argparse.Namespace) -> str | None:
    """The one-line report of ``exc`` when its innermost frames are a third-party plugin's code
    (None otherwise: a wamkit error keeps its own handling)."""
    roots = _roots(reg)
    if not roots:
        return None
    hit = None
    tb = exc.__traceback__
    while tb is not None:
        mod = str(tb.tb_frame.f_globals.get("__name__", ""))
        if mod.split(".")[0] in roots:
            hit = tb.tb_frame
        tb = tb.tb_next
    if hit is None:
        return None
    plugin = roots[str(hit.f_globals["__name__"]).split(".")[0]]
    owner = hit.f_locals.get("self")
    cls = type(owner) if owner is not None else None
    where = f"{cls.__name__}.{hit.f_code.co_name}" if cls is not None else hit.f_code.co_name
    path = ""
    found = _registered(reg, cls)
    if found is not None:
        kind, name = found
        where = f"{kind} {name!r} ({where})"
        try:
            from wamkit.cli import config_from_args

            paths = _config_paths(config_from_args(args), kind, name) if hasattr(args, "sets") else []
        except Exception:  # the config itself is not what failed: report without a path
            paths = []
        path = f" at {', '.join(paths)}" if paths else ""
    return (f"wamkit {args.command}: plugin {plugin!r} failed in {where}{path}: {type(exc).__name__}: {exc} "
            f"(wamkit --debug {args.command} ... shows the traceback)")
