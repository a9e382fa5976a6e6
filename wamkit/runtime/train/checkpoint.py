"""Run directories and checkpoints, written atomically, safetensors only (no pickle); the folder
layout is :mod:`wamkit.core.runs`.

A checkpoint is written into ``checkpoints/.tmp-<step>`` (its ``checksums.json`` last) and renamed
into place, then ``last`` is replaced: a process killed mid-save leaves the previous checkpoint
intact and ``last`` pointing at it. A resume starts from the newest checkpoint that verifies
(:func:`resume_point`), saying so when that is not the one ``last`` names.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from wamkit.core.io import write_text_atomic
from wamkit.core.config.run_config import read_run_config  # noqa: F401 - re-exported
from wamkit.core.runs import (CHECKSUMS_FILE, CODEC_FILE, COMPOSITION_KEY, CONFIG_FILE, INFERENCE_SKIP,  # noqa: F401
                              checksums, composition, config_identity, config_section, file_digest, latest,
                              no_links, resolve, verify, write_checksums)
from wamkit.core.weights import (CheckpointError, check_keys, load_strict, read_shapes, read_tensors,
                                 safetensors_files, save_atomic)


def versions() -> dict[str, Any]:
    from wamkit.core import __version__
    from wamkit.core.config.schema import SCHEMA_VERSION
    from wamkit.core.registry import registry

    return {"wamkit": __version__, "schema": SCHEMA_VERSION,
            "plugins": {n: i.version for n, i in registry().plugins.items()}}


def write_run_config(run: Path, config: Any) -> None:
    cfg = config.model_dump(mode="json")
    lc = cfg["model"].get("latent_codec") or {}
    if lc.get("weights") and Path(lc["weights"]).resolve() == (Path(run) / CODEC_FILE).resolve():
        lc["weights"] = CODEC_FILE  # relative: the run folder can move
    data = {"versions": versions(), "config": cfg}
    write_text_atomic(run / "config.yaml", yaml.safe_dump(data, sort_keys=False))


def _rng_state() -> dict[str, Any]:
    return {"python": repr(random.getstate()), "numpy": json.dumps(np.random.get_state()[1].tolist())}


def optimizer_state_by_name(sd: dict[str, Any], names: list[str] | None) -> dict[str, Any]:
    """An optimizer state dict keyed by parameter *name* (``names[i]`` for id ``i``;
    ``names=None`` when it already is, as FSDP's full optimizer state dict)."""
    if names is None:
        return sd
    return {"state": {names[i]: st for i, st in sd["state"].items()},
            "param_groups": [{**g, "params": [names[i] for i in g["params"]]} for g in sd["param_groups"]]}


def optimizer_state_by_id(sd: dict[str, Any], names: list[str]) -> dict[str, Any]:
    index = {n: i for i, n in enumerate(names)}
    unknown = [n for n in sd["state"] if n not in index]
    if unknown:
        raise CheckpointError(f"optimizer state for parameters the model does not have: {', '.join(unknown[:10])}")
    return {"state": {index[n]: st for n, st in sd["state"].items()},
            "param_groups": [{**g, "params": [index[n] for n in g["params"]]} for g in sd["param_groups"]]}


def _split(sd: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors, scalars = {}, {}
    for name, st in sd["state"].items():
        for key, val in st.items():
            (tensors if isinstance(val, torch.Tensor) else scalars)[f"{name}|{key}"] = val
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _join(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict[str, Any]:
    state: dict[str, dict[str, Any]] = {}
    for flat, val in [*tensors.items(), *meta["scalars"].items()]:
        name, key = flat.rsplit("|", 1)
        state.setdefault(name, {})[key] = val
    return {"state": state, "param_groups": meta["param_groups"]}


def save_checkpoint(run: Path, step: int, model_state: dict[str, torch.Tensor], optimizer_state: dict[str, Any],
                    scheduler: Any, trainer_state: dict[str, Any], normalization_json: str, keep: int = 3,
                    config_text: str | None = None) -> Path:
    """Write one checkpoint (``optimizer_state`` keyed by parameter name) and move ``last``.

    ``config_text``: the run's ``config.yaml`` as training uses it (the trainer's copy, so an
    edit of the run's file mid-run does not travel with these weights); its identity is recorded
    in ``trainer.json``."""
    ckpts = run / "checkpoints"
    final = ckpts / f"{step:07d}"
    tmp = ckpts / f".tmp-{step:07d}"
    shutil.rmtree(tmp, ignore_errors=True)
    section = (yaml.safe_load(config_text)["config"] if config_text is not None
               else config_section(run / CONFIG_FILE) if (run / CONFIG_FILE).is_file() else None)
    model_meta = {"step": str(step)}
    if section is not None:
        model_meta[COMPOSITION_KEY] = json.dumps(composition(section), sort_keys=True)
    try:
        tmp.mkdir(parents=True)
        save_atomic(model_state, tmp / "model.safetensors", model_meta)
        tensors, meta = _split(optimizer_state)
        save_atomic(tensors, tmp / "optimizer.safetensors")
        state = {**trainer_state, "step": step, "optimizer": meta, "scheduler": scheduler.state_dict(),
                 "torch_rng": torch.get_rng_state().tolist(), "rng": _rng_state()}
        if config_text is not None:
            state["config_identity"] = config_identity(yaml.safe_load(config_text)["config"])
        write_text_atomic(tmp / "trainer.json", json.dumps(state))
        write_text_atomic(tmp / "normalization.json", normalization_json)
        _self_contained(run, tmp, config_text)
        write_checksums(tmp)
    except OSError:  # disk full, folder not writable: free what was written, keep the last checkpoint
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.is_symlink():  # a link a resume refused (another run's checkpoint): kept aside, never written through
        _set_aside(final, "linked")
    elif final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    write_text_atomic(run / "last", final.name)
    for old in sorted(p for p in ckpts.iterdir()  # a link in the folder is not this run's to delete
                      if p.is_dir() and not p.is_symlink() and not p.name.startswith("."))[:-keep]:
        shutil.rmtree(old)
    return final


def _self_contained(run: Path, ckpt: Path, config_text: str | None = None) -> None:
    """Put what loading the checkpoint needs beside its weights: the run's config and, for a
    data-fitted codec, its weights (a hard link where the filesystem allows), so the folder alone
    can be copied elsewhere and loaded (``wamkit.load_policy(folder)``, ``eval --checkpoint``)."""
    if config_text is not None:
        write_text_atomic(ckpt / CONFIG_FILE, config_text)
    elif (run / CONFIG_FILE).is_file():
        shutil.copyfile(run / CONFIG_FILE, ckpt / CONFIG_FILE)
    if (run / CODEC_FILE).is_file():
        try:
            os.link(run / CODEC_FILE, ckpt / CODEC_FILE)
        except OSError:
            shutil.copyfile(run / CODEC_FILE, ckpt / CODEC_FILE)


def init_source(init_from: str) -> tuple[Path | None, Path]:
    """``(run, checkpoint)`` of the wamkit run or checkpoint ``model.init_from`` names, its files
    verified (a fresh run loads them now), or ``(None, file)`` for a Fast-WAM checkpoint."""
    try:
        found = resolve(init_from, verify_files=False)
    except CheckpointError:
        return None, Path(init_from).expanduser()
    verify(found[1], found[0] / CONFIG_FILE, skip=INFERENCE_SKIP)
    return found


def read_trainer_state(ckpt: Path) -> dict[str, Any]:
    try:
        return json.loads((ckpt / "trainer.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{ckpt}: unreadable trainer state ({exc})") from None


def resume_point(run: Path, say: Any = print) -> tuple[Path | None, str | None]:
    """``(checkpoint, None)``: the checkpoint a resume starts from: the one ``last`` names when it
    verifies (:func:`check_resumable`), else the newest earlier checkpoint that does, with a warning
    line naming what was wrong; ``(None, why)`` when the run has no complete checkpoint.
    ``CheckpointError`` listing every checkpoint's problem when none verifies."""
    try:
        named, why = latest(run), None
        if named is None:
            why = f"{run / 'last'} names no complete checkpoint" if (run / "last").is_file() else f"{run / 'last'} is missing"
    except CheckpointError as exc:
        named, why = None, str(exc)
    own = sorted(_own_checkpoints(run), reverse=True)
    candidates = [named] + [p for p in own if p.name < named.name] if named else own
    problems, failed = [], []
    for ckpt in candidates:
        try:
            check_resumable(run, ckpt)
        except CheckpointError as exc:
            problems.append(str(exc))
            failed.append(ckpt)
            continue
        if ckpt != named:
            kept = [_set_aside(p) for p in failed]  # else the rotation counts them newest and deletes new ones
            aside = f" (kept as {', '.join(f'checkpoints/{p.name}' for p in kept)})" if kept else ""
            say(f"warning: {why or problems[0]}; resuming from {ckpt.name}, the newest checkpoint that "
                f"verifies{aside}")
        return ckpt, None
    if not problems:
        return None, why or "no complete checkpoint"
    raise CheckpointError("; ".join(problems) + ("; no earlier checkpoint verifies" if len(problems) > 1 else
                                                 "; the run has no earlier checkpoint"))


def _own_checkpoints(run: Path) -> list[Path]:
    """The run's complete checkpoint folders (not links, not set aside), whatever ``last`` says."""
    folder = run / "checkpoints"
    if folder.is_symlink():  # another run's checkpoints under this run's name (no_links names it)
        return []
    return [p for p in folder.iterdir() if p.is_dir() and not p.is_symlink() and not p.name.startswith(".")
            and (p / "trainer.json").is_file() and (p / "model.safetensors").is_file()] if folder.is_dir() else []


def has_checkpoint(run: Path) -> bool:
    """Whether ``run`` holds a complete checkpoint of its own that ``--resume`` can start from."""
    return bool(_own_checkpoints(run))


def _set_aside(ckpt: Path, why: str = "damaged") -> Path:
    """Rename a checkpoint that failed verification to ``.damaged-<name>`` (hidden from ``latest``
    and the rotation, kept for inspection); a link in the way of a new checkpoint to ``.linked-<name>``."""
    dst = ckpt.with_name(f".{why}-{ckpt.name}")
    n = 1
    while dst.exists() or dst.is_symlink():
        dst, n = ckpt.with_name(f".{why}-{ckpt.name}-{n}"), n + 1
    os.replace(ckpt, dst)
    return dst


def check_resumable(run: Path, ckpt: Path) -> None:
    """Every file a resume reads from ``ckpt`` against its checksums (the optimizer's too), the
    run's codec against the copy the checkpoint recorded, and the headers (older checkpoints)."""
    no_links(ckpt, f"checkpoint {ckpt.name} of {run}")
    codec = verify(ckpt).get(CODEC_FILE)
    if codec is not None and (run / CODEC_FILE).is_file() and file_digest(run / CODEC_FILE) != codec:
        raise CheckpointError(f"{run / CODEC_FILE}: differs from the codec checkpoint {ckpt.name} was trained "
                              f"with (its sha256 in {ckpt / CHECKSUMS_FILE}); restore it from {ckpt / CODEC_FILE}")
    check_readable(ckpt)


def check_readable(ckpt: Path) -> None:
    """Read the headers of everything resume loads from ``ckpt``, so a damaged file is named
    before anything is built (a checkpoint without checksums; :func:`resume_point` says what it
    falls back to)."""
    read_trainer_state(ckpt)
    read_shapes([ckpt / "model.safetensors", ckpt / "optimizer.safetensors"])


def load_model_weights(ckpt: Path, model: torch.nn.Module, param_names: list[str]) -> dict[str, Any]:
    """Check model keys/shapes and the optimizer's parameter set, then load the weights.

    Nothing is changed unless every check passes. Returns the trainer state."""
    state = read_trainer_state(ckpt)
    shapes = read_shapes(safetensors_files(ckpt / "model.safetensors"))
    check_keys(model.state_dict(), {k: s for k, (s, _) in shapes.items()}, str(ckpt / "model.safetensors"))
    saved = [n for g in state["optimizer"]["param_groups"] for n in g["params"]]
    if sorted(saved) != sorted(param_names):
        missing = sorted(set(param_names) - set(saved))
        extra = sorted(set(saved) - set(param_names))
        raise CheckpointError(f"{ckpt}: optimizer state does not match the model's parameters "
                              f"(missing {missing[:5]}, unexpected {extra[:5]})")
    load_strict(model, ckpt / "model.safetensors")
    return state


def optimizer_state(ckpt: Path, state: dict[str, Any]) -> dict[str, Any]:
    """The saved optimizer state, keyed by parameter name."""
    return _join(read_tensors(ckpt / "optimizer.safetensors"), state["optimizer"])


def restore_rng(state: dict[str, Any]) -> None:
    torch.set_rng_state(torch.tensor(state["torch_rng"], dtype=torch.uint8))


def config_changes(old: Any, new: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """``(dotted key, old value, new value)`` of every leaf that differs between two config sections."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new), key=str):
            out += config_changes(old.get(k, "<absent>"), new.get(k, "<absent>"), f"{prefix}{k}.")
        return out
    return [] if old == new else [(prefix.rstrip("."), old, new)]


RUNTIME_KEYS = ("train.num_workers", "train.threads", "train.compile", "train.activation_checkpointing", "train.log_every",
                "train.tensorboard", "train.wandb")
"""Run-config keys that change how a run is executed or logged, never what it computes (the data
order and the noise do not depend on them): a resume may change them."""


def check_resume(run: Path, ckpt: Path, allowed: tuple[str, ...] = ()) -> None:
    """Refuse to resume when the run's config.yaml is not what ``ckpt`` was trained with
    (``allowed`` keys may differ: changes the caller makes on purpose; so may ``RUNTIME_KEYS``)."""
    state = read_trainer_state(ckpt)
    if "config_identity" not in state or not (ckpt / CONFIG_FILE).is_file():
        return  # written before checkpoints recorded their config
    now = config_section(run / CONFIG_FILE)
    if config_identity(now) == state["config_identity"]:
        return
    changes = [c for c in config_changes(config_section(ckpt / CONFIG_FILE), now)
               if c[0] not in allowed and c[0] not in RUNTIME_KEYS]
    if changes:
        shown = "; ".join(f"{k}: {a!r} -> {b!r}" for k, a, b in changes[:8]) + (" ..." if len(changes) > 8 else "")
        hint = " (to train longer, pass --steps N with --resume)" if any(k == "train.steps" for k, _, _ in changes) else ""
        raise CheckpointError(f"{run / CONFIG_FILE} differs from the config checkpoint {ckpt.name} was trained with "
                              f"({shown}); a resumed run continues as it was trained: restore the file, or start a "
                              f"new run{hint}")


def trim_metrics(path: Path, step: int) -> int:
    """Keep the rows of ``metrics.jsonl`` up to ``step`` (a resumed run writes the later ones again)
    and drop a torn last line (a process killed mid-write); returns how many lines were dropped."""
    if not path.is_file():
        return 0
    keep, dropped = [], 0
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
            ok = isinstance(row, dict) and int(row.get("step", -1)) <= step
        except (ValueError, TypeError):
            ok = False
        if ok:
            keep.append(line)
        else:
            dropped += 1
    if dropped:
        write_text_atomic(path, "".join(f"{line}\n" for line in keep))
    return dropped


def extend_steps(run: Path, config: Any, steps: int, done: int) -> Any:
    """Write ``train.steps: steps`` into ``run``'s config.yaml and record the change (made at
    step ``done``) in ``changes.jsonl``; the config with the new length."""
    path = run / CONFIG_FILE
    data = yaml.safe_load(path.read_text())
    data["config"]["train"]["steps"] = steps
    write_text_atomic(path, yaml.safe_dump(data, sort_keys=False))
    with open(run / "changes.jsonl", "a") as f:
        f.write(json.dumps({"at_step": done, "key": "train.steps", "from": config.train.steps, "to": steps,
                            "time": time.strftime("%Y-%m-%d %H:%M:%S")}) + "\n")
    return config.model_copy(update={"train": config.train.model_copy(update={"steps": steps})})
