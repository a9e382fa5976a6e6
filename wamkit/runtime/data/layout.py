"""A LeRobot v3.0 dataset folder checked before lerobot opens it, so that a missing or damaged
part is named (which file, which feature) instead of surfacing as lerobot's fallback to the Hub
or as a generic table-generation error.

Reads only metadata: ``meta/info.json``, the list of files, the footers of the data parquet files
(schema, row counts) and the stream header of one video per camera; no table or frame is decoded."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

REQUIRED = ("meta/info.json", "meta/tasks.parquet")
NOT_COLUMNS = ("video", "image")  # features stored as files, not parquet columns
ARROW_TYPES = {"float32": ("float",), "float64": ("double",), "int64": ("int64",), "int32": ("int32",),
               "bool": ("bool",), "string": ("string", "large_string")}
"""A declared feature dtype → the arrow value types its column may hold (a float of another width
passes: lerobot casts it on load)."""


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
    check_row_count(info, data, root, where)
    for key, feat in info["features"].items():
        if feat.get("dtype") != "video":
            continue
        videos = sorted((root / "videos" / key).glob("**/*.mp4"))
        if not videos:
            raise ValueError(f"{where}: feature {key!r} is a video, but videos/{key}/ holds no .mp4 file")
        check_video(info, key, feat, videos[0], root, where)


def check_row_count(info: dict[str, Any], data: list[Path], root: Path, where: str) -> None:
    """``total_frames`` of ``meta/info.json`` against the rows the data files hold (their footers)."""
    import pyarrow.parquet as pq

    declared = info.get("total_frames")
    if not isinstance(declared, int):
        return
    rows = 0
    for table in data:
        try:
            rows += pq.read_metadata(table).num_rows
        except Exception as exc:  # noqa: BLE001 — truncated file, not parquet...
            raise ValueError(f"{where}: {table.relative_to(root)} is unreadable ({type(exc).__name__}: {exc})") from None
    if rows != declared:
        raise ValueError(f"{where}: meta/info.json declares total_frames {declared}, but the data/ parquet files hold "
                         f"{rows} rows")


def _declared_sizes(feat: dict[str, Any]) -> list[tuple[str, tuple[int, int]]]:
    """``(how, (height, width))`` for each place a video feature declares its frame size: its
    ``info`` block and its ``shape`` (by ``names``); lerobot reads the shape."""
    out = []
    vi = feat.get("info") or {}
    if isinstance(vi.get("video.height"), int) and isinstance(vi.get("video.width"), int):
        out.append(("", (vi["video.height"], vi["video.width"])))
    shape, names = feat.get("shape") or [], feat.get("names") or []
    if len(shape) == 3 and len(names) == 3 and "height" in names and "width" in names:
        out.append((f" (shape {list(shape)})", (shape[names.index("height")], shape[names.index("width")])))
    return out


def check_video(info: dict[str, Any], key: str, feat: dict[str, Any], video: Path, root: Path, where: str) -> None:
    """The frame rate and frame size ``meta/info.json`` declares against one video's stream header."""
    import av

    rel = video.relative_to(root)
    try:
        with av.open(str(video)) as container:
            stream = container.streams.video[0]
            rate = float(stream.average_rate or stream.guessed_rate or 0)
            size = (stream.codec_context.height, stream.codec_context.width)
    except Exception:  # noqa: BLE001 — not a video: named with the episode when it is read
        return
    fps = info.get("fps")
    if isinstance(fps, (int, float)) and rate and abs(rate - fps) > 1e-3 * fps:
        raise ValueError(f"{where}: meta/info.json declares fps {fps:g}, but {rel} plays at {rate:g} fps")
    vfps = (feat.get("info") or {}).get("video.fps")
    if isinstance(vfps, (int, float)) and rate and abs(rate - vfps) > 1e-3 * vfps:
        raise ValueError(f"{where}: meta/info.json declares feature {key!r} with video.fps {vfps:g}, but {rel} "
                         f"plays at {rate:g} fps")
    for how, declared in _declared_sizes(feat):
        if tuple(declared) != size:
            raise ValueError(f"{where}: meta/info.json declares feature {key!r} as {declared[0]}x{declared[1]} "
                             f"frames{how}, but {rel} holds {size[0]}x{size[1]} frames")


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
        value = kind
        while pa.types.is_list(value) or pa.types.is_fixed_size_list(value) or pa.types.is_large_list(value):
            value = value.value_type  # a 2-d feature: lists of lists
        allowed = ARROW_TYPES.get(str(feat.get("dtype")))
        if allowed is not None and str(value) not in allowed and not (
                pa.types.is_floating(value) and str(feat.get("dtype")).startswith("float")):  # lerobot casts widths
            raise ValueError(f"{where}: feature {key!r} is declared as {feat['dtype']} in meta/info.json, but {rel} "
                             f"holds {value} values")
