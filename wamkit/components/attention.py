"""Built-in attention backends: ``sdpa`` and ``math`` (:mod:`wamkit.core.attention` defines them,
as the default the core runs before any model is built), registered like any plugin's."""

from __future__ import annotations

from wamkit.core.attention import MathBackend, SdpaBackend
from wamkit.core.hookspecs import hookimpl


@hookimpl
def register_attention_backends(register):
    for cls in (SdpaBackend, MathBackend):
        register(cls)
