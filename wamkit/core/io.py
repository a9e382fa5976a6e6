"""File helpers: atomic writes (a reader sees the old file or the new one, never half of one),
YAML mappings read with a path-named error, local model folders checked before use."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import yaml

from wamkit.core.errors import ConfigError


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temp file in the same folder + ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def model_folder_problem(path: Path) -> str | None:
    """Why ``path`` is not a local model folder (``"does not exist"`` / ``"has no config.json"``),
    or None when it is one. Callers word the error for their own config field."""
    if (path / "config.json").is_file():
        return None
    return "does not exist" if not path.exists() else "has no config.json"


def missing_path(field: str, path: str | None, folder: bool = True) -> list[str]:
    """``["<field>: ... does not exist"]`` when a configured local model path is unusable
    (a folder without config.json, or a missing file), else ``[]``; for ``preflight``."""
    if not path:
        return []
    p = Path(path).expanduser()
    what = model_folder_problem(p) if folder else (None if p.is_file() else "does not exist")
    return [f"{field}: {str(p)!r} {what}"] if what else []


def load_yaml(path: Path) -> dict[str, Any]:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError([f"{path}: cannot read ({exc.strerror})"]) from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError([f"{path}: invalid YAML: {exc}".replace("\n", " ")]) from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError([f"{path}: top level must be a mapping, got {type(data).__name__}"])
    return data
