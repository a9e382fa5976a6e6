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


class StrictLoader(yaml.SafeLoader):
    """YAML's safe loader that refuses a key given twice in one mapping (PyYAML keeps the last
    silently) — what every config file and ``--set`` value is read with. Tags other than YAML's
    own (``!!python/...``) are refused by the safe loader already."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *anchor`: merged keys may be overridden
                continue
            key = self.construct_object(key_node, deep=deep)
            try:
                first = seen.setdefault(key, key_node.start_mark)
            except TypeError:  # an unhashable key: the base class names it
                continue
            if first is not key_node.start_mark:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} given twice (line {first.line + 1} and line "
                    f"{key_node.start_mark.line + 1}); keep one", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


def strict_yaml(text: str) -> Any:
    """``text`` parsed by :class:`StrictLoader`."""
    return yaml.load(text, Loader=StrictLoader)  # noqa: S506 — a SafeLoader subclass


def load_yaml(path: Path) -> dict[str, Any]:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError([f"{path}: cannot read ({exc.strerror})"]) from exc
    try:
        data = strict_yaml(text)
    except yaml.YAMLError as exc:
        mark, problem = getattr(exc, "problem_mark", None), getattr(exc, "problem", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError([f"{path}: invalid YAML{at}: {problem or exc}".replace("\n", " ")]) from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError([f"{path}: top level must be a mapping, got {type(data).__name__}"])
    return data
