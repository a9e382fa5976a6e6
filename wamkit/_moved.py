"""Module paths of wamkit before the layered package (0.1.0): importing one says where its names
went in one line, instead of a bare ``ModuleNotFoundError``."""

from __future__ import annotations

import importlib.abc
import sys

MOVED: dict[str, str] = {
    "assembly": "wamkit.core.plan", "attention": "wamkit.core.attention", "builtin": "wamkit.components / wamkit.cli",
    "cache": "wamkit.core.cache", "codec_fit": "wamkit.components.codecs.conv_vae", "codecs": "wamkit.components.codecs",
    "config": "wamkit.core.config", "data": "wamkit.runtime.data", "eval": "wamkit.runtime.eval",
    "flow": "wamkit.core.flow", "hookspecs": "wamkit.core.hookspecs", "imagine": "wamkit.runtime.imagine",
    "interfaces": "wamkit.core.interfaces", "io": "wamkit.core.io", "learned_codec": "wamkit.components.codecs.conv_vae",
    "masks": "wamkit.core.masks", "models": "wamkit.components.models", "mot": "wamkit.core.mot",
    "plugins": "wamkit.core.registry", "teachers": "wamkit.components.teachers",
    "teachers_cotracker": "wamkit.components.teachers", "text": "wamkit.components.text", "tokens": "wamkit.core.tokens",
    "train": "wamkit.runtime.train", "wam": "wamkit.runtime.wam", "weights": "wamkit.core.weights",
}
"""Old top-level module → where it lives now (internal: it may move again)."""


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        parts = fullname.split(".")
        if len(parts) >= 2 and parts[0] == "wamkit" and parts[1] in MOVED:
            old = ".".join(parts[:2])
            raise ModuleNotFoundError(
                f"{old} was moved in wamkit 0.1.0 (now {MOVED[parts[1]]}, internal); a plugin imports from "
                f"wamkit.api (interfaces, hookimpl, ConfigError, plan, registry...) — see CHANGELOG.md", name=fullname)
        return None


def install() -> None:
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedFinder())
