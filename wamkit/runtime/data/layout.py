"""A LeRobot v3.0 dataset folder checked before lerobot opens it, so that a missing or damaged
part is named (which file, which feature) instead of surfacing as lerobot's fallback to the Hub
or as a generic table-generation error.

Reads only metadata: ``meta/info.json``, the list of files, and the schema (footer) of one data
parquet file; no table or video is decoded."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

REQUIRED = ("meta/info.json", "meta/tasks.parquet")
NOT_COLUMNS = ("video", "image")  # features stored as files, not parquet columns


def read_info(root: Path, where: str) -> dict[str, Any]:
    """``meta/info.json`` as a dict, or a ``ValueError`` naming the file and the reason."""
    path = root / "meta" / "info.json"
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{where}: {path} is unreadable ({type(exc).__name__}: {exc})") from None
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise ValueError(f"{where}: {path} has no 'features' table")
    return info


def check_layout(root: Path, where: str) -> None:
    """Raise ``ValueError`` (``where: ...``) for the first part of the folder lerobot would fail on."""
    for rel in REQUIRED:
        if not (root / rel).is_file():
            raise ValueError(f"{where}: {rel} is missing (a LeRobot v3.0 dataset has {', '.join(REQUIRED)}, "
                             f"meta/episodes/ and data/)")
    info = read_info(root, where)
    version = str(info.get("codebase_version", "?"))
    if not version.startswith("v3."):
        raise ValueError(f"{where}: written in LeRobot format {version}; lerobot reads v3.0 (convert it: "
                         f"`python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=... --root=...`)")
    if not any((root / "meta" / "episodes").glob("**/*.parquet")):
        raise ValueError(f"{where}: meta/episodes/ holds no parquet file (the episode index)")
    data = sorted((root / "data").glob("**/*.parquet"))
    if not data:
        raise ValueError(f"{where}: data/ holds no parquet file")
    check_columns(info["features"], data[0], root, where)
    for key, feat in info["features"].items():
        if feat.get("dtype") == "video" and not any((root / "videos" / key).glob("**/*.mp4")):
            raise ValueError(f"{where}: feature {key!r} is a video, but videos/{key}/ holds no .mp4 file")


def check_columns(features: dict[str, Any], table: Path, root: Path, where: str) -> None:
    """Each feature ``meta/info.json`` declares as a column must be in ``table`` with as many
    values per row as its shape holds."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rel = table.relative_to(root)
    try:
        schema = pq.read_schema(table)
    except Exception as exc:  # truncated file, not parquet...
        raise ValueError(f"{where}: {rel} is unreadable ({type(exc).__name__}: {exc})") from None
    for key, feat in features.items():
        if feat.get("dtype") in NOT_COLUMNS:
            continue
        if key not in schema.names:
            raise ValueError(f"{where}: meta/info.json declares feature {key!r}, which {rel} lacks "
                             f"(its columns: {', '.join(schema.names)})")
        want = math.prod(feat.get("shape") or [1])
        kind = schema.field(key).type
        got = kind.list_size if pa.types.is_fixed_size_list(kind) else (None if pa.types.is_list(kind) else 1)
        if got is not None and got != want:
            raise ValueError(f"{where}: feature {key!r} is declared with shape {tuple(feat.get('shape') or [])} "
                             f"in meta/info.json, but {rel} holds {got} value(s) per row")
