"""What a LeRobot dataset on disk offers, from its ``meta/info.json`` alone (no video decoded, no
lerobot import): the checks ``plan`` makes on ``data.datasets`` and what ``wamkit data inspect``
prints.

:func:`read_info` reads one dataset's metadata; :func:`dataset_problems` lists, as
``path: message`` lines, every way the config's ``data`` section disagrees with the datasets it
names — a missing root, a camera, state or action feature the dataset lacks (with the ones it
has), a width that is not ``data.action_dim`` / ``data.proprio_dim``, datasets of different fps.
:func:`suggest_overlay` is the ``data`` overlay that trains on a dataset as it is.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

IMAGE_PREFIX = "observation.images."
MODEL_HEIGHT = 64
"""The suggested training height per camera at the CPU default (widths keep the aspect ratio)."""
SIZE_MULTIPLE = 16
"""Per-camera sizes must be multiples of this (codec factor × patch size at the CPU default)."""
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")
"""Columns every LeRobot dataset has (not data)."""
DEMO_FPS = 20
"""Frame rate of the embedded Meta-World demo dataset."""
ACTION_HORIZON = 16
"""Actions per chunk in the suggested overlay (as the presets); the seconds it spans follow the fps."""


class DatasetInfoError(ValueError):
    """A dataset folder whose metadata cannot be read."""


@dataclass
class DatasetInfo:
    """One dataset's metadata: ``cameras`` maps a camera name to its ``(height, width)``."""

    root: Path
    fps: float
    total_episodes: int
    total_frames: int
    version: str
    features: dict[str, dict[str, Any]]
    cameras: dict[str, tuple[int, int]] = field(default_factory=dict)
    tasks: list[str] = field(default_factory=list)

    def vectors(self) -> dict[str, int]:
        """The 1-d data features (bookkeeping columns left out) and their widths."""
        return {k: w for k in self.features if k not in BOOKKEEPING and (w := self.vector_width(k)) is not None}

    def vector_width(self, key: str) -> int | None:
        """Width of a 1-d feature (``None`` when absent or not 1-d)."""
        ft = self.features.get(key)
        if ft is None or len(ft.get("shape", ())) != 1:
            return None
        return int(ft["shape"][0])


def _image_size(ft: dict[str, Any]) -> tuple[int, int]:
    shape, names = list(ft["shape"]), list(ft.get("names") or [])
    if "height" in names and "width" in names:
        return int(shape[names.index("height")]), int(shape[names.index("width")])
    if len(shape) == 3 and shape[0] in (1, 3) and shape[-1] not in (1, 3):  # [C, H, W]
        return int(shape[1]), int(shape[2])
    return int(shape[0]), int(shape[1])  # [H, W, C]


def _tasks(root: Path) -> list[str]:
    """Task strings of a v3.0 dataset (``meta/tasks.parquet``, index = the task), else of v2.x
    (``meta/tasks.jsonl``); empty when neither is readable."""
    parquet, jsonl = root / "meta" / "tasks.parquet", root / "meta" / "tasks.jsonl"
    try:
        if parquet.is_file():
            import pyarrow.parquet as pq

            table = pq.read_table(parquet)
            cols = table.column_names
            col = "task" if "task" in cols else ("__index_level_0__" if "__index_level_0__" in cols else cols[0])
            return [str(t) for t in table.column(col).to_pylist()]
        if jsonl.is_file():
            return [json.loads(line)["task"] for line in jsonl.read_text().splitlines() if line.strip()]
    except Exception:  # noqa: BLE001 - tasks are informational here; training reads them through lerobot
        return []
    return []


def read_info(root: str | Path) -> DatasetInfo:
    """The metadata of the LeRobot dataset at ``root``; :class:`DatasetInfoError` naming the file otherwise."""
    root = Path(root).expanduser()
    path = root / "meta" / "info.json"
    if not root.is_dir():
        raise DatasetInfoError(f"{root}: no such folder")
    if not path.is_file():
        raise DatasetInfoError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    try:
        info = json.loads(path.read_text())
        features = dict(info["features"])
        out = DatasetInfo(root=root, fps=float(info["fps"]), total_episodes=int(info.get("total_episodes", 0)),
                          total_frames=int(info.get("total_frames", 0)), version=str(info.get("codebase_version", "?")),
                          features=features)
        if not out.fps > 0:
            raise ValueError(f"fps {info['fps']!r} is not positive")
        for key, ft in features.items():
            if key.startswith(IMAGE_PREFIX) and ft.get("dtype") in ("video", "image"):
                out.cameras[key[len(IMAGE_PREFIX):]] = _image_size(ft)
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise DatasetInfoError(f"{path}: unreadable LeRobot metadata ({exc!r})") from None
    out.tasks = _tasks(root)
    return out


def dataset_problems(data: Any) -> list[str]:
    """``path: message`` lines for every disagreement between ``data`` (the config's section)
    and the datasets it names; empty for the embedded demo (built on demand)."""
    problems: list[str] = []
    infos: list[tuple[int, DatasetInfo]] = []
    for i, spec in enumerate(data.datasets):
        try:
            infos.append((i, read_info(spec.root)))
        except DatasetInfoError as exc:
            problems.append(f"data.datasets[{i}].root: {exc}")
    for i, info in infos:
        where = f"data.datasets[{i}] ({info.root})"
        missing = [c for c in data.cameras if c not in info.cameras]
        if missing:
            problems.append(f"data.cameras: {where} has no camera {', '.join(map(repr, missing))} "
                            f"(it has: {', '.join(info.cameras) or 'none'})")
        if data.depth:
            lacking = [c for c in data.cameras if f"observation.depth.{c}" not in info.features]
            if lacking:
                problems.append(f"data.depth: {where} has no depth for camera(s) {', '.join(lacking)}")
        for key_field, key, dim_field, want in (("data.action_key", data.action_key, "data.action_dim", data.action_dim),
                                                ("data.state_key", data.state_key, "data.proprio_dim",
                                                 data.proprio_dim)):
            if key not in info.features:
                problems.append(f"{key_field}: {where} has no feature {key!r} (1-d features: "
                                f"{', '.join(info.vectors()) or 'none'})")
            elif (got := info.vector_width(key)) != want:
                problems.append(f"{dim_field}: is {want}, but {key!r} of {where} has width {got}")
    fps = {info.fps for _, info in infos}
    if len(fps) > 1:
        problems.append("data.datasets: the datasets must share one fps, got " +
                        ", ".join(f"[{i}] {info.fps:g}" for i, info in infos))
    return problems


def model_size(h: int, w: int, multiple: tuple[int, int] = (SIZE_MULTIPLE, SIZE_MULTIPLE),
               height: int = MODEL_HEIGHT) -> tuple[int, int]:
    """The training size for an ``h x w`` camera: ``height`` (rounded to the multiple) and the
    width nearest the camera's aspect ratio among the multiples (``data.resize`` fits the rest)."""
    mh, mw = multiple
    th = max(mh, round(height / mh) * mh)
    return th, max(mw, round(th * w / h / mw) * mw)


def suggest_overlay(info: DatasetInfo, repo_id: str = "local/dataset",
                    multiple: tuple[int, int] = (SIZE_MULTIPLE, SIZE_MULTIPLE)) -> dict[str, Any]:
    """The ``data`` overlay that trains on ``info``'s dataset: every camera, the state and action
    widths, a per-camera size (:func:`model_size` of the first camera; ``multiple``: the
    config's codec factor × patch, 16 at the CPU default), and 16-action windows (``num_frames``
    17, video every 4 frames)."""
    if not info.cameras:
        raise DatasetInfoError(f"{info.root}: the dataset has no camera (observation.images.*); a WAM needs video")
    state = "observation.state" if info.vector_width("observation.state") else next(
        (k for k in info.vectors() if k.startswith("observation.")), None)
    if state is None or info.vector_width("action") is None:
        raise DatasetInfoError(f"{info.root}: needs a 1-d 'action' and a 1-d observation state feature "
                               f"(has: {', '.join(info.features)})")
    h, w = next(iter(info.cameras.values()))
    return {"data": {
        "datasets": [{"root": str(info.root.absolute()), "repo_id": repo_id}],
        "cameras": list(info.cameras),
        "state_key": state,
        "action_key": "action",
        "proprio_dim": info.vector_width(state),
        "action_dim": info.vector_width("action"),
        "image_size": list(model_size(h, w, multiple)),
        "num_frames": ACTION_HORIZON + 1,
        "video_stride": 4,
    }}


def native_camera_sizes(data: Any) -> dict[str, tuple[int, int]]:
    """Each configured camera's native ``(height, width)``: the first dataset's metadata where it
    is readable, else the embedded demo's render size (no datasets), else ``data.image_size``."""
    found: dict[str, tuple[int, int]] = {}
    if data.datasets:
        try:
            found = read_info(data.datasets[0].root).cameras
        except DatasetInfoError:
            found = {}
    default = tuple(data.image_size) if data.datasets else tuple(data.demo.image_size)
    return {c: tuple(found.get(c, default)) for c in data.cameras}
