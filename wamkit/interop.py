"""The public surface for bridges to other frameworks (the shipped lerobot env and policy plugins):
the closed-loop policy, its normaliser, the evaluation's scenes and seeds, the lerobot gym env.

    from wamkit.interop import WamPolicy, Perturbation, episode_seed

Like :mod:`wamkit.api`, the names here keep their meaning across releases (pinned by
``docs/api-snapshot.txt``); they are imported on first use, so importing this module is cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "WamPolicy": "wamkit.runtime.eval.policy",
    "PolicyError": "wamkit.runtime.eval.protocol",
    "Normalizer": "wamkit.runtime.data.normalize",
    "native_camera_sizes": "wamkit.core.datasets",
    "Perturbation": "wamkit.runtime.eval.perturb",
    "PERTURBATION_AXES": ("wamkit.runtime.eval.perturb", "AXES"),
    "PERTURBATION_LEVELS": ("wamkit.runtime.eval.perturb", "LEVELS"),
    "PARAPHRASES": "wamkit.runtime.eval.perturb",
    "episode_seed": "wamkit.runtime.eval.spec",
    "camera_key": "wamkit.runtime.sim.metaworld",
    "MetaWorldGymEnv": "wamkit.runtime.eval.lerobot_policy",
    "write_text_atomic": "wamkit.core.io",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'wamkit.interop' has no attribute {name!r} (it has {', '.join(__all__)})")
    where = _WHERE[name]
    module, attr = where if isinstance(where, tuple) else (where, name)
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
