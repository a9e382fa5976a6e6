"""Where a run keeps what: the folder layout, read by the plan (``model.init_from``), training,
evaluation and ``wamkit imagine`` alike. Writing is :mod:`wamkit.runtime.train.checkpoint`'s job.

::

    runs/<name>/
      config.yaml            the fully resolved config + wamkit, schema and plugin versions
      normalization.json     action/state statistics
      codec.safetensors      a data-fitted latent codec's weights (the config names it relatively)
      metrics.jsonl          one JSON object per step
      loss.png               loss curves (end of run, or `wamkit plot`)
      last                   name of the newest complete checkpoint
      checkpoints/<step>/    model.safetensors, optimizer.safetensors, trainer.json,
                             normalization.json, and copies of config.yaml (+ codec.safetensors):
                             a checkpoint folder loads on its own
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from wamkit.core.errors import CheckpointError

RUN_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")
"""A run (or preset) name: one path component, so ``run_dir / name`` stays inside ``run_dir``."""

CONFIG_FILE = "config.yaml"
CODEC_FILE = "codec.safetensors"
"""A data-fitted latent codec's weights inside the run folder (the run config names it relatively)."""


def latest(run: Path) -> Path | None:
    """The run's newest complete checkpoint folder (``last`` points at it), or None."""
    pointer = Path(run) / "last"
    if not pointer.is_file():
        return None
    name = pointer.read_text().strip()
    if not name or name in (".", "..") or "/" in name or "\\" in name:
        raise CheckpointError(f"{pointer}: names {name!r}, not a checkpoint folder inside {Path(run) / 'checkpoints'}")
    ckpt = Path(run) / "checkpoints" / name
    return ckpt if (ckpt / "trainer.json").is_file() and (ckpt / "model.safetensors").is_file() else None


def resolve(path: str | Path) -> tuple[Path, Path]:
    """``(config folder, checkpoint folder)`` for a run directory (its last checkpoint), a checkpoint
    folder inside a run, or a checkpoint folder on its own (it carries ``config.yaml``, and the
    codec weights a data-fitted codec needs); ``CheckpointError`` naming the path otherwise.
    The config folder is where ``config.yaml`` is read from and relative paths in it resolve."""
    p = Path(path).expanduser().absolute()
    if (p / "model.safetensors").is_file():
        if (p / CONFIG_FILE).is_file() and _verified(p):
            return p, p
        if (p.parent.parent / CONFIG_FILE).is_file():
            return p.parent.parent, p
    elif (p / CONFIG_FILE).is_file():
        ckpt = latest(p)
        if ckpt is None:
            raise CheckpointError(f"{p}: run has no complete checkpoint yet (`last` names no checkpoint folder with "
                                  f"model.safetensors and trainer.json)")
        # the config the weights were trained with travels with them; the run's own config.yaml may
        # have been edited since
        return (ckpt, ckpt) if _verified(ckpt) else (p, ckpt)
    raise CheckpointError(f"{p}: not a wamkit run directory ({CONFIG_FILE}) or checkpoint folder "
                          "(model.safetensors with a config.yaml beside it or in its run folder)")


def config_identity(section: Any) -> str:
    """sha256 of a run config's ``config`` section (canonical JSON): what a checkpoint records
    of the config its weights were trained with."""
    import hashlib

    from wamkit.core.cache import canonical

    return hashlib.sha256(canonical(section).encode()).hexdigest()


def config_section(path: Path) -> dict:
    """The ``config`` section of a run's or checkpoint's ``config.yaml``."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise CheckpointError(f"{path}: unreadable ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("config"), dict):
        raise CheckpointError(f"{path}: no `config` section")
    return data["config"]


def _verified(ckpt: Path) -> bool:
    """Whether ``ckpt`` carries its own config.yaml; raises when trainer.json records another
    config than that file holds (a config.yaml copied or edited beside the weights)."""
    import json

    if not (ckpt / CONFIG_FILE).is_file():
        return False
    try:
        recorded = json.loads((ckpt / "trainer.json").read_text()).get("config_identity")
    except (OSError, ValueError):
        recorded = None
    if recorded is not None and recorded != config_identity(config_section(ckpt / CONFIG_FILE)):
        raise CheckpointError(f"{ckpt / CONFIG_FILE}: not the config these weights were trained with (its identity "
                              f"differs from the one trainer.json records)")
    return True
