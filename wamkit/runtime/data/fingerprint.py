"""Cheap content identities of what a cache entry was computed from: a LeRobot dataset (so a
dataset regenerated at the same path never hits the old entries) and the local weight files a
component config names (so new weights at the same path never serve old outputs)."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any


def dataset_fingerprint(root: Path, chunk: int = 1 << 20) -> str:
    """sha256 over a LeRobot dataset's content: every file under ``meta/`` and ``data/`` in
    full, and each video file's size with its first and last ``chunk`` bytes (the videos
    are large; their metadata and table rows change whenever they do)."""
    root = Path(root).expanduser()
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root).as_posix()
        if rel.startswith((".", "wamkit")) or "/." in rel:
            continue
        h.update(rel.encode() + b"\0")
        size = path.stat().st_size
        h.update(str(size).encode() + b"\0")
        with open(path, "rb") as f:
            if rel.startswith(("meta/", "data/")) or size <= 2 * chunk:
                h.update(f.read())
            else:
                h.update(f.read(chunk))
                f.seek(size - chunk)
                h.update(f.read(chunk))
    return h.hexdigest()


def file_stamps(config: Any) -> dict[str, list]:
    """For each string field of a component config that names an existing local file or folder:
    ``[(relative path, size, mtime_ns), ...]`` of its files (a folder's, up to 10 000)."""
    from pydantic import BaseModel

    fields = config.model_dump(mode="json") if isinstance(config, BaseModel) else dict(config)
    out: dict[str, list] = {}
    for key, value in sorted(fields.items()):
        if not isinstance(value, str) or not value or key == "type":
            continue
        path = Path(value).expanduser()
        try:
            if path.is_file():
                st = path.stat()
                out[key] = [(path.name, st.st_size, st.st_mtime_ns)]
            elif path.is_dir():
                out[key] = [(p.relative_to(path).as_posix(), p.stat().st_size, p.stat().st_mtime_ns)
                            for p in sorted(path.rglob("*"))[:10_000] if p.is_file()]
        except OSError:
            continue
    return out
