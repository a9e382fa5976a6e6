"""Run directories and checkpoints, written atomically, safetensors only (no pickle).

::

    runs/<name>/
      config.yaml            the fully resolved config + wamkit, schema and plugin versions
      normalization.json     action/state statistics
      metrics.jsonl          one JSON object per step
      loss.png               loss curves (end of run, or `wamkit plot`)
      last                   name of the newest complete checkpoint
      checkpoints/<step>/    model.safetensors, optimizer.safetensors, trainer.json,
                             normalization.json

A checkpoint is written into ``checkpoints/.tmp-<step>`` and renamed into place, then
``last`` is replaced: a process killed mid-save leaves the previous checkpoint intact and
``last`` pointing at it.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from safetensors.torch import load_file

from ..io import write_text_atomic
from ..weights import CheckpointError, check_keys, load_strict, read_shapes, safetensors_files, save_atomic


def versions() -> dict[str, Any]:
    from .. import __version__
    from ..config.schema import SCHEMA_VERSION
    from ..plugins import registry

    return {"wamkit": __version__, "schema": SCHEMA_VERSION,
            "plugins": {n: i.version for n, i in registry().plugins.items()}}


def write_run_config(run: Path, config: Any) -> None:
    data = {"versions": versions(), "config": config.model_dump(mode="json")}
    write_text_atomic(run / "config.yaml", yaml.safe_dump(data, sort_keys=False))


def read_run_config(run: Path) -> Any:
    """The validated config a run was started with."""
    from ..config.presets import ConfigError, validate

    path = run / "config.yaml"
    if not path.is_file():
        raise ConfigError([f"{run}: not a run directory (config.yaml missing)"])
    data = yaml.safe_load(path.read_text()) or {}
    if "config" not in data:
        raise ConfigError([f"{path}: no `config` section"])
    return validate(data["config"])


def latest(run: Path) -> Path | None:
    pointer = run / "last"
    if not pointer.is_file():
        return None
    ckpt = run / "checkpoints" / pointer.read_text().strip()
    return ckpt if (ckpt / "trainer.json").is_file() else None


def _rng_state() -> dict[str, Any]:
    return {"python": repr(random.getstate()), "numpy": json.dumps(np.random.get_state()[1].tolist())}


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for pid, st in sd["state"].items():
        for name, val in st.items():
            if isinstance(val, torch.Tensor):
                tensors[f"{pid}.{name}"] = val
            else:
                scalars[f"{pid}.{name}"] = val
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def save_checkpoint(run: Path, step: int, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                    scheduler: Any, trainer_state: dict[str, Any], normalization_json: str, keep: int = 3) -> Path:
    ckpts = run / "checkpoints"
    final = ckpts / f"{step:07d}"
    tmp = ckpts / f".tmp-{step:07d}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_atomic(model.state_dict(), tmp / "model.safetensors", {"step": str(step)})
    tensors, meta = _optimizer_tensors(optimizer)
    save_atomic(tensors, tmp / "optimizer.safetensors")
    state = {**trainer_state, "step": step, "optimizer": meta, "scheduler": scheduler.state_dict(),
             "torch_rng": torch.get_rng_state().tolist(), "rng": _rng_state()}
    write_text_atomic(tmp / "trainer.json", json.dumps(state))
    write_text_atomic(tmp / "normalization.json", normalization_json)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    write_text_atomic(run / "last", final.name)
    for old in sorted(p for p in ckpts.iterdir() if p.is_dir() and not p.name.startswith("."))[:-keep]:
        shutil.rmtree(old)
    return final


def load_checkpoint(ckpt: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None = None,
                    scheduler: Any = None) -> dict[str, Any]:
    """Restore model (strict: every key and shape checked first), optimizer, scheduler, RNG.

    Everything is checked before anything is loaded."""
    try:
        state = json.loads((ckpt / "trainer.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{ckpt}: unreadable trainer state ({exc})") from None
    shapes = read_shapes(safetensors_files(ckpt / "model.safetensors"))
    check_keys(model.state_dict(), {k: s for k, (s, _) in shapes.items()}, str(ckpt / "model.safetensors"))
    if optimizer is not None:
        groups = state["optimizer"]["param_groups"]
        have = sum(len(g["params"]) for g in optimizer.param_groups)
        if sum(len(g["params"]) for g in groups) != have:
            raise CheckpointError(f"{ckpt}: optimizer state holds {sum(len(g['params']) for g in groups)} "
                                  f"parameters, the model has {have}")
    load_strict(model, ckpt / "model.safetensors")
    if optimizer is not None:
        tensors = load_file(str(ckpt / "optimizer.safetensors"))
        meta = state["optimizer"]
        per: dict[int, dict[str, Any]] = {}
        for key, val in tensors.items():
            pid, name = key.split(".", 1)
            per.setdefault(int(pid), {})[name] = val
        for key, val in meta["scalars"].items():
            pid, name = key.split(".", 1)
            per.setdefault(int(pid), {})[name] = val
        optimizer.load_state_dict({"state": per, "param_groups": meta["param_groups"]})
    if scheduler is not None:
        scheduler.load_state_dict(state["scheduler"])
    torch.set_rng_state(torch.tensor(state["torch_rng"], dtype=torch.uint8))
    return state
