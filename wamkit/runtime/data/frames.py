"""Decode a dataset's camera videos once, then serve training windows from memory.

Reading a window through ``LeRobotDataset`` costs ~10 ms on this machine (the demo's 16-frame
windows): a seek-and-decode of each camera's frames and a dozen Hugging Face ``datasets`` row
lookups for the action chunk. A training step of 16 windows spent ~170 ms there, a fifth of the
step, on every epoch. A :class:`FrameStore` decodes each camera of each episode once, with
lerobot's own decoder at the timestamps lerobot would query (so every frame is bit-identical),
into a uint8 file in the cache (keyed by the dataset's content), and :class:`TableColumns` holds
the numeric columns as arrays; :class:`FastWindows` then builds exactly what
``LeRobotDataset.__getitem__`` returns for a window — the frames, the action chunk, the pads
clamped at the episode's ends as lerobot clamps them — from array slices
(``tests/test_windows.py`` compares every window of a dataset bit for bit).

``data.frame_cache``: ``auto`` (the default) uses it when the decoded frames fit in
:data:`AUTO_LIMIT_BYTES` and the data has no depth; ``always``; ``never`` reads through
``LeRobotDataset``.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

NUMERIC = frozenset({"bool", "float16", "float32", "float64", "int8", "int16", "int32", "int64",
                     "uint8", "uint16", "uint32", "uint64"})
"""Feature dtypes read as table columns (others — strings, language, images — stay with LeRobot)."""
AUTO_LIMIT_BYTES = 4 << 30
"""``frame_cache: auto`` decodes a dataset once when its frames take at most this much."""
VERSION = 1


def decoded_bytes(ds: Any, keys: list[str]) -> int:
    """Bytes of every frame of ``keys`` (uint8 ``[3, H, W]`` per frame)."""
    total = 0
    for key in keys:
        shape = ds.meta.features[key]["shape"]  # (H, W, C) as LeRobot records it
        names = ds.meta.features[key].get("names") or []
        h, w, c = shape if list(names)[:1] != ["channels"] else (shape[1], shape[2], shape[0])
        total += int(h) * int(w) * int(c) * len(ds)
    return total


class NotContiguous(ValueError):
    """A table whose episodes are not contiguous runs of rows (the store cannot be written in order)."""


class FrameDecodeError(RuntimeError):
    """An episode's video that cannot be decoded (the window reader names the dataset)."""

    def __init__(self, episode: int, video: Path, cause: BaseException) -> None:
        first = (str(cause).strip().splitlines() or [""])[0]
        super().__init__(f"episode {episode} (videos {video}) cannot be read ({type(cause).__name__}: {first})")
        self.episode, self.video = episode, video


class FrameStore:
    """Every frame of one camera of one dataset: uint8 ``[N, 3, H, W]`` in dataset row order,
    memory-mapped from ``<cache>/frames/<key>.u8`` (opened lazily in each process)."""

    def __init__(self, path: Path, shape: tuple[int, ...]) -> None:
        self.path, self.shape = Path(path), tuple(shape)
        self._frames: np.ndarray | None = None

    def __getstate__(self) -> dict:  # loader workers open the file themselves
        return {"path": self.path, "shape": self.shape, "_frames": None}

    @property
    def frames(self) -> np.ndarray:
        if self._frames is None:
            self._frames = np.memmap(self.path, dtype=np.uint8, mode="r", shape=self.shape)
        return self._frames

    def read(self, rows: np.ndarray) -> torch.Tensor:
        """Frames ``rows`` as lerobot returns them: float32 ``[n, 3, H, W]`` in [0, 1]."""
        return (torch.from_numpy(np.ascontiguousarray(self.frames[rows])) / 255.0).type(torch.float32)

    @classmethod
    def open_or_build(cls, ds: Any, key: str, dataset_id: str, root: Path,
                      progress: Callable[[int], None] | None = None) -> "FrameStore":
        """The store of camera ``key`` of LeRobot dataset ``ds`` (content fingerprint
        ``dataset_id``) under ``root``: verified against its recorded checksum, or decoded now."""
        name = hashlib.sha256(json.dumps([VERSION, dataset_id, key, _backend(ds)]).encode()).hexdigest()
        path, meta_path = root / f"{name}.u8", root / f"{name}.json"
        meta = _read_meta(meta_path)
        if meta is not None and path.is_file() and path.stat().st_size == int(np.prod(meta["shape"])):
            if _sha256(path) == meta["sha256"]:  # ~0.1 s per 100 MB, once per process that opens it
                from wamkit.core.cache import touch

                touch(path)
                touch(meta_path)
                return cls(path, tuple(meta["shape"]))
        need = decoded_bytes(ds, [key])
        root.mkdir(parents=True, exist_ok=True)
        if shutil.disk_usage(root).free < need + (256 << 20):
            raise OSError(errno.ENOSPC, f"{need / 2**30:.1f} GiB needed, {shutil.disk_usage(root).free / 2**30:.1f} "
                                        f"GiB free")
        return cls._build(ds, key, path, meta_path, progress)

    @classmethod
    def _build(cls, ds: Any, key: str, path: Path, meta_path: Path, progress) -> "FrameStore":
        from lerobot.datasets.video_utils import decode_video_frames

        path.parent.mkdir(parents=True, exist_ok=True)
        arrow = ds.hf_dataset.data
        ts_all = column(arrow, "timestamp").astype(np.float64)
        episodes = column(arrow, "episode_index")
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        shape: tuple[int, ...] | None = None
        h = hashlib.sha256()
        try:
            with open(tmp, "wb") as f:  # written in row order (episodes are contiguous runs of rows)
                done = 0
                for ep in dict.fromkeys(episodes.tolist()):
                    rows = np.flatnonzero(episodes == ep)
                    if rows[0] != done or rows[-1] != done + len(rows) - 1:
                        raise NotContiguous(f"episode {ep}'s rows are not one run in table order")
                    info = ds.meta.episodes[int(ep)]
                    video = ds.root / ds.meta.get_video_file_path(int(ep), key)
                    shifted = [float(info[f"videos/{key}/from_timestamp"]) + float(t) for t in ts_all[rows].tolist()]
                    try:
                        got = decode_video_frames(video, shifted, ds.tolerance_s, _backend(ds), return_uint8=True)
                    except Exception as exc:
                        raise FrameDecodeError(int(ep), video, exc) from exc
                    block = np.ascontiguousarray(got.reshape(len(rows), *got.shape[-3:]).numpy())
                    shape = shape or (len(ds), *block.shape[1:])
                    f.write(block.tobytes())
                    h.update(block.tobytes())
                    done += len(rows)
                    if progress is not None:
                        progress(len(rows))
            if shape is None:
                raise ValueError(f"{ds.root}: no frames to decode for {key}")
            meta = {"shape": list(shape), "sha256": h.hexdigest(), "key": key, "root": str(ds.root)}
            os.replace(tmp, path)
            tmp_meta = meta_path.with_name(f".{meta_path.name}.{os.getpid()}.tmp")
            tmp_meta.write_text(json.dumps(meta))
            os.replace(tmp_meta, meta_path)
        finally:
            if tmp.exists():
                tmp.unlink()
        return cls(path, shape)


def _backend(ds: Any) -> str:
    """The video backend ``ds`` decodes with (LeRobotDataset keeps it private)."""
    from lerobot.datasets.video_utils import get_safe_default_video_backend

    return str(getattr(ds, "_video_backend", None) or get_safe_default_video_backend())


def _read_meta(path: Path) -> dict | None:
    try:
        meta = json.loads(path.read_text())
        return meta if isinstance(meta, dict) and {"shape", "sha256"} <= set(meta) else None
    except (OSError, ValueError):
        return None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def column(arrow: Any, key: str) -> np.ndarray:
    """Column ``key`` of an Arrow table as an array ``[N, ...]``: scalars as they are, fixed-length
    lists (LeRobot's vector features) stacked."""
    import pyarrow as pa

    col = arrow.column(key).combine_chunks()
    shape: list[int] = []
    while pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type) or pa.types.is_large_list(col.type):
        n = len(col)
        col = col.flatten()
        shape.append(len(col) // max(n, 1))
    values = col.to_numpy(zero_copy_only=False)
    # LeRobot's rows come through torch.tensor(python values): floats as float32, integers as int64
    if values.dtype.kind == "f":
        values = values.astype(np.float32, copy=False)
    elif values.dtype.kind in "iu":
        values = values.astype(np.int64, copy=False)
    return values.reshape(len(arrow), *shape) if shape else values


class TableColumns:
    """The numeric columns a window reads, as arrays in row order, and each row's episode bounds."""

    def __init__(self, ds: Any, keys: list[str]) -> None:
        arrow = ds.hf_dataset.data  # the Arrow table: whole columns without a per-row Python round trip
        self.index = column(arrow, "index").astype(np.int64)
        self.episode = column(arrow, "episode_index").astype(np.int64)
        self.frame = column(arrow, "frame_index").astype(np.int64)
        self.task_index = column(arrow, "task_index").astype(np.int64)
        self.columns = {k: column(arrow, k) for k in keys}
        self.start = np.zeros(len(self.index), dtype=np.int64)
        self.end = np.zeros(len(self.index), dtype=np.int64)
        for ep in np.unique(self.episode):
            info = ds.meta.episodes[int(ep)]
            rows = self.episode == ep
            self.start[rows], self.end[rows] = int(info["dataset_from_index"]), int(info["dataset_to_index"])
        self.tasks = list(ds.meta.tasks.index)

    @property
    def contiguous(self) -> bool:
        """Whether row ``i`` holds absolute index ``i`` (true of a whole, unfiltered dataset)."""
        return bool(np.array_equal(self.index, np.arange(len(self.index))))


class FastWindows:
    """``LeRobotDataset.__getitem__`` for a window, from a :class:`TableColumns` and one
    :class:`FrameStore` per camera: ``deltas`` maps each queried key to its frame offsets
    (lerobot's ``delta_indices``)."""

    def __init__(self, table: TableColumns, stores: dict[str, FrameStore], deltas: dict[str, list[int]]) -> None:
        self.table, self.stores = table, stores
        self.deltas = {k: np.asarray(v, dtype=np.int64) for k, v in deltas.items()}

    def __getitem__(self, idx: int) -> dict[str, Any]:
        t = self.table
        start, end = t.start[idx], t.end[idx]
        item: dict[str, Any] = {}
        for key, delta in self.deltas.items():
            want = idx + delta
            rows = np.clip(want, start, end - 1)
            pad = torch.from_numpy((want < start) | (want >= end))
            if key in self.stores:
                item[key] = self.stores[key].read(rows)
            else:
                item[key] = torch.from_numpy(t.columns[key][rows])
            item[f"{key}_is_pad"] = pad
        for key, col in t.columns.items():
            if key not in self.deltas:
                item[key] = torch.from_numpy(np.array(col[idx]))
        item["episode_index"] = torch.tensor(t.episode[idx])
        item["frame_index"] = torch.tensor(t.frame[idx])
        item["task"] = t.tasks[int(t.task_index[idx])]
        return item
