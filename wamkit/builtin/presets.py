"""Built-in presets: every ``*.yaml`` file in the checkout's top-level ``presets/``."""

from __future__ import annotations

from pathlib import Path

from ..hookspecs import hookimpl

PRESET_DIR = Path(__file__).resolve().parents[2] / "presets"


@hookimpl
def register_presets(register):
    for path in sorted(PRESET_DIR.glob("*.yaml")):
        register(path)
