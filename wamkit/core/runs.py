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
                             a checkpoint folder loads on its own; checksums.json: the sha256 of
                             each of those files, written with them

Integrity: every consumer reaches a checkpoint through :func:`resolve` (evaluation, export,
``imagine``, ``model.init_from``) or :func:`latest` (resume). Resolving a run's checkpoint follows
no symbolic link (``last`` naming a link, a linked checkpoint folder or file), and :func:`verify` checks
each file against ``checksums.json`` and the weights' recorded composition (:func:`composition`)
against the config beside them, so a damaged file, or weights of another preset with the same
keys, is named in one line instead of loaded.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from wamkit.core.errors import CheckpointError

RUN_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")
"""A run (or preset) name: one path component, so ``run_dir / name`` stays inside ``run_dir``."""

CONFIG_FILE = "config.yaml"
CODEC_FILE = "codec.safetensors"
"""A data-fitted latent codec's weights inside the run folder (the run config names it relatively)."""
CHECKSUMS_FILE = "checksums.json"
"""A checkpoint's ``{"sha256": {file name: hex digest}}`` of every other file in it."""
INFERENCE_SKIP = ("optimizer.safetensors",)
"""What loading a checkpoint for inference does not read, so :func:`verify` need not hash it."""


def latest(run: Path) -> Path | None:
    """The run's newest complete checkpoint folder (``last`` points at it), or None."""
    pointer = Path(run) / "last"
    if not pointer.is_file():
        return None
    name = pointer.read_text().strip()
    if not name or name in (".", "..") or "/" in name or "\\" in name:
        raise CheckpointError(f"{pointer}: names {name!r}, not a checkpoint folder inside {Path(run) / 'checkpoints'}")
    ckpt = Path(run) / "checkpoints" / name
    no_links(ckpt, f"{pointer} names {name!r}")
    return ckpt if (ckpt / "trainer.json").is_file() and (ckpt / "model.safetensors").is_file() else None


def no_links(ckpt: Path, how: str) -> None:
    """Refuse a run's checkpoint folder (or a file in it) that is a symbolic link: a run's
    checkpoints are its own, and a link would bring another run's weights in under this run's
    name. (A folder named directly — an export, a Hub snapshot of links — is the caller's choice;
    its checksums still hold.)"""
    for p in [ckpt.parent, ckpt, *(sorted(ckpt.iterdir()) if ckpt.is_dir() else [])]:  # the checkpoints/ folder too
        if p.is_symlink():
            raise CheckpointError(f"{how}: {p} is a symbolic link (to {os.readlink(p)}); a run's checkpoints "
                                  f"are its own folders and files: copy the checkpoint in, or name the other "
                                  f"run's checkpoint itself")


def resolve(path: str | Path, verify_files: bool = True) -> tuple[Path, Path]:
    """``(config folder, checkpoint folder)`` for a run directory (its last checkpoint), a checkpoint
    folder inside a run, or a checkpoint folder on its own (it carries ``config.yaml``, and the
    codec weights a data-fitted codec needs); ``CheckpointError`` naming the path otherwise.
    The config folder is where ``config.yaml`` is read from and relative paths in it resolve.
    ``verify_files``: the checkpoint's files are checked (:func:`verify`, the optimizer's left out)."""
    found = _resolve(path)
    if verify_files:
        verify(found[1], found[0] / CONFIG_FILE, skip=INFERENCE_SKIP)
    return found


def _resolve(path: str | Path) -> tuple[Path, Path]:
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


def file_digest(path: Path) -> str:
    """sha256 of a file's bytes (hex); ``CheckpointError`` naming it when it cannot be read."""
    import hashlib

    try:
        with open(path, "rb") as f:
            return hashlib.file_digest(f, "sha256").hexdigest()
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def write_checksums(ckpt: Path) -> None:
    """Record the sha256 of every file in the (not yet published) checkpoint folder ``ckpt``."""
    import json

    from wamkit.core.io import write_text_atomic

    digests = {p.name: file_digest(p) for p in sorted(ckpt.iterdir()) if p.is_file() and p.name != CHECKSUMS_FILE}
    write_text_atomic(ckpt / CHECKSUMS_FILE, json.dumps({"sha256": digests}, indent=1) + "\n")


def checksums(ckpt: Path) -> dict[str, str]:
    """File name → sha256 that ``ckpt``'s ``checksums.json`` records (empty for a checkpoint written
    before checksums); ``CheckpointError`` when the file is unreadable."""
    import json

    sums = ckpt / CHECKSUMS_FILE
    if not sums.is_file():
        return {}
    try:
        recorded = json.loads(sums.read_text())["sha256"]
        assert isinstance(recorded, dict)
    except (OSError, ValueError, KeyError, TypeError, AssertionError):
        raise CheckpointError(f"{sums}: unreadable (expected {{\"sha256\": {{file: digest}}}})") from None
    return recorded


def verify(ckpt: Path, config_file: Path | None = None, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """Check ``ckpt`` against its ``checksums.json`` (every recorded file but ``skip``; a checkpoint
    written before checksums has none and is taken as it is), and the composition its weights record
    against ``config_file`` (default: the checkpoint's own copy). ``CheckpointError`` naming the file.
    Returns the recorded digests (:func:`checksums`)."""
    recorded = checksums(ckpt)
    for name, digest in recorded.items():
        if name in skip:
            continue
        f = ckpt / name
        if not f.is_file():
            raise CheckpointError(f"{f}: missing, although {ckpt / CHECKSUMS_FILE} records it (the checkpoint is "
                                  f"incomplete)")
        if file_digest(f) != digest:
            raise CheckpointError(f"{f}: its content differs from the sha256 {CHECKSUMS_FILE} recorded when it was "
                                  f"written (damaged or replaced since)")
    config_file = config_file or ckpt / CONFIG_FILE
    if config_file.is_file():
        check_composition(ckpt / "model.safetensors", config_section(config_file), config_file)
    return recorded


COMPOSITION_KEY = "wamkit.composition"
"""The ``model.safetensors`` metadata key holding :func:`composition` of the config it was trained with."""


def composition(section: dict) -> dict:
    """What the weights of a run config's ``config`` section are: its preset and the components that
    define the model's computation (two configs with equal compositions can share weights)."""
    m = section.get("model") or {}

    def kind(c: Any) -> Any:
        return c.get("type") if isinstance(c, dict) else c

    return {"preset": section.get("name"), "size": m.get("size"), "backbone": kind(m.get("backbone")),
            "action_expert": kind(m.get("action_expert")), "branch": kind(m.get("branch")),
            "mask_policy": m.get("mask_policy"), "latent_codec": kind(m.get("latent_codec")),
            "targets": {k: kind(v) for k, v in sorted((m.get("targets") or {}).items()) if v}}


def check_composition(weights: Path, section: dict, config_file: Path) -> None:
    """Refuse weights whose recorded composition (metadata :data:`COMPOSITION_KEY`) differs from the
    config's, preset name aside; weights that record none (older runs, imports) pass."""
    import json

    from safetensors import safe_open

    try:
        with safe_open(str(weights), framework="pt") as h:
            meta = h.metadata() or {}
    except Exception:  # noqa: BLE001 — an unreadable header is the loader's to report, with its shapes
        return
    if COMPOSITION_KEY not in meta:
        return
    try:
        theirs = json.loads(meta[COMPOSITION_KEY])
        assert isinstance(theirs, dict)
    except (ValueError, AssertionError):
        raise CheckpointError(f"{weights}: its {COMPOSITION_KEY} metadata is not a composition record") from None
    ours = composition(section)
    diff = [k for k in ours if k != "preset" and theirs.get(k) != ours[k]]
    if diff:
        k, a, b = diff[0], theirs.get(diff[0]), ours[diff[0]]
        if isinstance(a, dict) and isinstance(b, dict) and a.get("type") != b.get("type"):
            k, a, b = f"{k}.type", a.get("type"), b.get("type")
        raise CheckpointError(f"{weights}: weights trained as {theirs.get('preset')!r} ({k}: {a!r}), but "
                              f"{config_file} is {ours.get('preset')!r} ({k}: {b!r}); these weights belong "
                              f"to another composition")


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
