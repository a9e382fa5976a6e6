"""One line for an exception raised inside a plugin's code while a command runs: which plugin,
which component and method, and the config path that selected the component (the traceback is
behind ``wamkit --debug``)."""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import re
import sys
from pathlib import Path
from typing import Any

from wamkit.core.interfaces import KINDS

RUNTIME_KINDS: tuple[str, ...] = (*KINDS, "simulator", "mask_pattern", "inference_mode", "attention_backend")
"""Every registry kind whose objects run plugin code while a command runs (components, simulators and
the extension kinds; not presets or commands)."""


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

    paths: list[str] = []
    if kind == "attention_backend":
        return ["model.attention"] if getattr(config.model, "attention", None) == name else []
    if kind == "inference_mode":  # chosen by the mask policy's inference()
        return ["model.mask_policy"]
    if kind == "mask_pattern":  # named by a rule: the config's extra_rules, else the policy's or a target's
        extra = getattr(config.model.mask_policy, "extra_rules", None) or []
        return ["model.mask_policy.extra_rules" if any(re.search(rf":\s*{re.escape(name)}\s*$", r) for r in extra)
                else "model.mask_policy"]
    if kind in SLOTS and getattr(getattr(config.model, kind, None), "type", None) == name:
        paths.append(SLOTS[kind][0])
    if kind in POOLS:
        section, field = POOLS[kind].split(".")
        items = getattr(getattr(config, section), field)
        paths += [f"{POOLS[kind]}.{k}" for k, v in items.items() if getattr(v, "type", None) == name]
    return paths


def _registered(reg: Any, cls: type | None, args: argparse.Namespace | None = None) -> tuple[str, str] | None:
    """``(kind, name)`` under which ``cls`` is registered (a component, a simulator, an extension); an
    env of the simulator ``--env`` names counts as that simulator (``make`` builds it, unregistered)."""
    if cls is None:
        return None
    for kind in RUNTIME_KINDS:
        for entry in reg.entries(kind):
            if entry.obj is cls:
                return kind, entry.name
    from wamkit.core.simulators import SimEnv

    env = getattr(args, "env", None)
    if isinstance(env, str) and issubclass(cls, SimEnv) and env in reg.names("simulator"):
        return "simulator", env
    return None


def _owner(frame: Any) -> type | None:
    """The class a frame's method runs on: ``self``'s type, or ``cls`` of a classmethod."""
    loc = frame.f_locals
    if "self" in loc:
        return type(loc["self"])
    return loc["cls"] if isinstance(loc.get("cls"), type) else None


def _in_process(exc: BaseException, roots: dict[str, str], reg: Any,
                args: argparse.Namespace | None = None) -> tuple[str, type | None, str, str] | None:
    """``(plugin, component class or None, function, innermost function)`` of ``exc``'s plugin frames:
    the innermost one that runs on a registered class (a helper it called may be innermost), else the
    innermost plugin frame."""
    frames = []
    tb = exc.__traceback__
    while tb is not None:
        mod = str(tb.tb_frame.f_globals.get("__name__", ""))
        if mod.split(".")[0] in roots:
            frames.append(tb.tb_frame)
        tb = tb.tb_next
    if not frames:
        return None
    inner = frames[-1].f_code.co_name
    hit = next((f for f in reversed(frames) if _registered(reg, _owner(f), args) is not None), frames[-1])
    return roots[str(hit.f_globals["__name__"]).split(".")[0]], _owner(hit), hit.f_code.co_name, inner


_FRAME = re.compile(r'^\s*File "([^"]+)", line \d+, in (\S+)', re.M)


def worker_error_line(exc: BaseException) -> str | None:
    """The original error line (``module.Type: message``) of an exception a DataLoader worker
    re-raised in this process (its message is the worker's traceback), or None."""
    text = str(exc)
    if "Original Traceback" not in text:
        return None
    return [line for line in text.splitlines() if line.strip()][-1].strip()


def _traceback_text(exc: BaseException) -> tuple[str, str] | None:
    """``(original error line, where)`` of an exception whose message carries another process's
    traceback: a DataLoader worker's, or an eval worker's (``wamkit eval --workers N``)."""
    last = worker_error_line(exc)
    if last is not None:
        return last, "in a data-loader worker"
    text = str(exc)
    if "Traceback (most recent call last):" not in text:
        return None
    return [line for line in text.splitlines() if line.strip()][-1].strip(), "in a worker process"


def _in_worker(exc: BaseException, roots: dict[str, str], reg: Any,
               args: argparse.Namespace | None = None) -> tuple[str, type | None, str, str] | None:
    """The same for an exception a worker process re-raised in this process: its frames exist
    only as text (a traceback in the message). Also returns the original error line and where."""
    found = _traceback_text(exc)
    if found is None:
        return None
    last, where = found
    text = str(exc)
    dirs = {}
    for root, plugin in roots.items():
        spec = importlib.util.find_spec(root)
        if spec is not None and spec.origin:
            dirs[str(Path(spec.origin).parent)] = (root, plugin)
    hits = []
    for file, func in _FRAME.findall(text):
        for folder, (root, plugin) in dirs.items():
            if file.startswith(folder):
                hits.append((file, func, plugin))
    if not hits:
        return None

    def owner(file: str, func: str) -> type | None:
        """The registered class defining ``func`` in ``file``, else the one class there that does."""
        hit = next((e.obj for kind in RUNTIME_KINDS for e in reg.entries(kind) if isinstance(e.obj, type)
                    and func in vars(e.obj) and Path(inspect.getsourcefile(e.obj) or "") == Path(file)), None)
        if hit is not None:
            return hit
        mod = next((m for m in list(sys.modules.values()) if getattr(m, "__file__", None)
                    and Path(m.__file__) == Path(file)), None)
        classes = [c for c in vars(mod).values() if isinstance(c, type) and c.__module__ == mod.__name__
                   and func in vars(c)] if mod is not None else []
        return classes[0] if len(classes) == 1 else None

    file, func, plugin = next((h for h in reversed(hits) if _registered(reg, owner(h[0], h[1]), args) is not None),
                              hits[-1])
    return plugin, owner(file, func), func, f"{last} ({where})"


def _run_config(args: argparse.Namespace) -> Any:
    """The config of the command: from ``--preset`` / ``--config`` / ``--set``, or the run a
    ``--checkpoint`` names (``eval``, ``imagine``, ``export``); None when there is none."""
    if hasattr(args, "sets"):
        from wamkit.cli import config_from_args

        return config_from_args(args)
    if isinstance(getattr(args, "checkpoint", None), str) and args.checkpoint != "expert":
        from wamkit.core.config.run_config import read_run_config
        from wamkit.runtime.eval.policy import resolve_checkpoint

        return read_run_config(resolve_checkpoint(args.checkpoint, verify=False)[0])
    return None


def plugin_fault(exc: BaseException, reg: Any, args: argparse.Namespace) -> str | None:
    """The one-line report of ``exc`` when its innermost frames are a third-party plugin's code,
    in this process or in a data-loader worker (None otherwise: a wamkit error keeps its own
    handling)."""
    roots = _roots(reg)
    if not roots:
        return None
    message = f"{type(exc).__name__}: {exc}"
    found_here = _in_process(exc, roots, reg, args)
    inner = None
    if found_here is not None:
        plugin, cls, func, inner = found_here
    else:
        found_there = _in_worker(exc, roots, reg, args)
        if found_there is None:
            return None
        plugin, cls, func, message = found_there
    where = f"{cls.__name__}.{func}" if cls is not None else func
    if inner is not None and inner != func:
        where += f" -> {inner}"
    path = ""
    found = _registered(reg, cls, args)
    if found is not None:
        kind, name = found
        where = f"{kind} {name!r} ({where})"
        if kind == "simulator":
            paths = [f"--env {name}"]
        else:
            try:
                config = _run_config(args)
                paths = _config_paths(config, kind, name) if config is not None else []
            except Exception:  # the config itself is not what failed: report without a path
                paths = []
        path = f" at {', '.join(paths)}" if paths else ""
    return (f"wamkit {args.command}: plugin {plugin!r} failed in {where}{path}: {message} "
            f"(wamkit --debug {args.command} ... shows the traceback)")


def is_plugin_fault(exc: BaseException, args: argparse.Namespace) -> bool:
    """Whether ``exc`` came from a third-party plugin's code: a verb that reports some errors itself
    (``ValueError``, an eval worker's failure...) re-raises these, so that they end in
    :func:`plugin_fault`'s one line (exit 3) instead of a message that names no plugin."""
    from wamkit.core.registry import registry

    try:
        return plugin_fault(exc, registry(), args) is not None
    except Exception:  # never hide the original error behind one in this check
        return False
