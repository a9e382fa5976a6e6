"""pytest plugin (entry point ``pytest11``): fixtures for testing wamkit plugins.

Fixtures:

* ``wamkit_registry`` — the live registry (built-ins + installed plugins);
* ``temp_plugin`` — ``temp_plugin(obj, ...)`` loads a registry with extra plugin objects
  (modules or classes with ``@wamkit.hookimpl`` functions) and makes it the live one for
  the rest of the test;
* ``tiny_context`` / ``tiny_geometry`` — what contract checks build components with;
* ``tiny_config`` — ``tiny_config(preset="fast-wam", **sets)``: a resolved config at
  the tiny size;
* ``tiny_batch`` — example predictions and batch entries of every target of a config.
"""

from __future__ import annotations

import contextlib

import pytest
import torch


@pytest.fixture
def wamkit_registry():
    from wamkit.core.registry import registry

    return registry()


@pytest.fixture
def temp_plugin():
    from wamkit.core.registry import load_registry, using_registry

    with contextlib.ExitStack() as stack:
        def load(*plugins, entry_points: bool = True):
            reg = load_registry(extra=tuple(plugins), entry_points=entry_points)
            stack.enter_context(using_registry(reg))
            return reg

        yield load


@pytest.fixture
def tiny_context():
    from wamkit.testing import tiny_context as make

    return make()


@pytest.fixture
def tiny_geometry():
    from wamkit.testing import tiny_geometry as make

    return make()


@pytest.fixture
def tiny_config():
    from wamkit.core.config.presets import resolve

    def make(preset: str = "fast-wam", **sets):
        overrides = ["model.size=tiny", *(f"{k.replace('__', '.')}={v}" for k, v in sets.items())]
        return resolve(preset, sets=overrides)

    return make


@pytest.fixture
def tiny_batch():
    """``tiny_batch(config) -> {target name: (prediction, batch)}`` at the config's geometry."""
    from wamkit.core.plan import plan

    def make(config, batch_size: int = 2, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        return {name: t.example(batch_size, g) for name, t in plan(config, encoders=False).targets.items()}

    return make
