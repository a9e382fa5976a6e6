"""One line for an exception raised inside a plugin's code while a command runs: which plugin,
which component and method, and the config path that selected the component (the traceback is
behind ``wamkit --debug``)."""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import re
from pathlib import Path
from typing import Any

from wamkit.core.interfaces import KINDS


def _roots(reg: Any) -> dict[str, str]:
    """Top-level module of every third-party plugin → plugin name."""
    out = {}
    for name, info in reg.plugins.items():
        if not info.builtin and info.module:
            out[info.module.split(":")[0].split(".")[0]] = name
    return out


def _config_paths(config: Any, kind: str, name: str) -> list[str]:
    """Config paths whose component is ``kind`` ``name`` (``model.targets.depth``...)."""
    from wamkit.core.config.schema import POOLS, SLOTS

    paths = []
    if kind in SLOTS and getattr(getattr(config.model, kind, None), "type", None) == name:
        paths.append(SLOTS[kind][0])
    if kind in POOLS:
        section, field = POOLS[kind].split(".")
        items = getattr(getattr(config, section), field)
        paths += [f"{POOLS[kind]}.{k}" for k, v in items.items() if getattr(v, "type", None) == name]
    return paths


def _registered(reg: Any, cls: type | None) -> tuple[str, str] | None:
    """``(kind, name)`` under which ``cls`` is registered, if it is a component."""
    for kind in KINDS:
        for entry in reg.entries(kind):
            if cls is not None and entry.obj is cls:
                return kind, entry.name
    return None


def _in_process(exc: BaseException, roots: dict[str, str]) -> tuple[str, type | None, str] | None:
    """``(plugin, component class or None, function)`` of the innermost plugin frame of ``exc``."""
    hit = None
    tb = exc.__traceback__
    while tb is not None:
        mod = str(tb.tb_frame.f_globals.get("__name__", ""))
        if mod.split(".")[0] in roots:
            hit = tb.tb_frame
        tb = tb.tb_next
    if hit is None:
        return None
    owner = hit.f_locals.get("self")
    return roots[str(hit.f_globals["__name__"]).split(".")[0]], type(owner) if owner is not None else None, \
        hit.f_code.co_name


_FRAME = re.compile(r'^\s*File "([^"]+)", line \d+, in (\S+)', re.M)


def worker_error_line(exc: BaseException) -> str | None:
    """The original error line (``module.Type: message``) of an exception a DataLoader worker
    re-raised in this process (its message is the worker's traceback), or None."""
    text = str(exc)
    if "Original Traceback" not in text:
        return None
    return [line for line in text.splitlines() if line.strip()][-1].strip()


def _in_worker(exc: BaseException, roots: dict[str, str], reg: Any) -> tuple[str, type | None, str, str] | None:
    """The same for an exception a DataLoader worker re-raised in this process: its frames exist
    only as text ("Original Traceback" in the message). Also returns the original error line."""
    last = worker_error_line(exc)
    if last is None:
        return None
    text = str(exc)
    dirs = {}
    for root, plugin in roots.items():
        spec = importlib.util.find_spec(root)
        if spec is not None and spec.origin:
            dirs[str(Path(spec.origin).parent)] = (root, plugin)
    hit = None
    for file, func in _FRAME.findall(text):
        for folder, (root, plugin) in dirs.items():
            if file.startswith(folder):
                hit = (file, func, plugin)
    if hit is None:
        return None
    file, func, plugin = hit
    cls = next((e.obj for kind in KINDS for e in reg.entries(kind) if func in vars(e.obj)
                and Path(inspect.getsourcefile(e.obj) or "") == Path(file)), None)
    return plugin, cls, func, last


def plugin_fault(exc: BaseException, reg: Any, args: argparse.Namespace) -> str | None:
    """The one-line report of ``exc`` when its innermost frames are a third-party plugin's code,
    in this process or in a data-loader worker (None otherwise: a wamkit error keeps its own
    handling)."""
    roots = _roots(reg)
    if not roots:
        return None
    message = f"{type(exc).__name__}: {exc}"
    found_here = _in_process(exc, roots)
    if found_here is not None:
        plugin, cls, func = found_here
    else:
        found_there = _in_worker(exc, roots, reg)
        if found_there is None:
            return None
        plugin, cls, func, message = found_there
        message += " (in a data-loader worker)"
    where = f"{cls.__name__}.{func}" if cls is not None else func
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
    return (f"wamkit {args.command}: plugin {plugin!r} failed in {where}{path}: {message} "
            f"(wamkit --debug {args.command} ... shows the traceback)")
