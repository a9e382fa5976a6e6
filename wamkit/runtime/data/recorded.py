"""The scaffold every recorded dataset shares (Push-T, LIBERO): refuse to replace what is not an
earlier build of the same kind, record into a temp folder next to ``out``, write the marker last,
move into place; nothing is left behind on failure."""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path
from typing import Any, Callable, Iterator

from wamkit.runtime.data.demo import _remove_stale_tmp, _tmp_dir, move_into_place


@contextlib.contextmanager
def lerobot_writer(root: Path, repo_id: str, fps: int, features: dict, robot_type: str) -> Iterator[Any]:
    """A new ``LeRobotDataset`` at ``root`` (videos encoded quietly), finalised when the block ends,
    also when it raises (lerobot's writers hold open files)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from wamkit.runtime.data.demo import _quiet_encoders

    ds = LeRobotDataset.create(repo_id, fps, features, root=root, use_videos=True, robot_type=robot_type)
    try:
        with _quiet_encoders():
            yield ds
    except BaseException:
        with contextlib.suppress(Exception):
            ds.finalize()
        raise
    ds.finalize()


def read_marker(root: Path, marker: str) -> dict[str, Any] | None:
    try:
        return json.loads((Path(root) / marker).read_text())
    except (OSError, ValueError):
        return None


def build_into(out: Path, kind: str, label: str, marker: str, overwrite: bool,
               record: Callable[[Path], dict[str, Any]]) -> Path:
    """Run ``record(tmp)`` (it writes a LeRobot dataset at ``tmp`` and returns the marker's content)
    and put the result at ``out``. An existing ``out`` is refused unless ``overwrite`` and it is an
    earlier build of this ``kind`` (its ``marker``) or empty; ``label`` names the kind in errors."""
    out = Path(out).expanduser().absolute()
    if out.exists():
        if not overwrite:
            raise FileExistsError(f"{kind} dataset: {out} already exists (pass --force to rebuild)")
        if not out.is_dir() or (read_marker(out, marker) is None and any(out.iterdir())):
            raise FileExistsError(f"{kind} dataset: {out} exists and is not a {label} build; refusing to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_tmp(out)
    tmp = _tmp_dir(out)
    try:
        content = record(tmp)
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp / "images")  # lerobot's frame images, encoded into the videos by now
        (tmp / marker).write_text(json.dumps(content, indent=2) + "\n")
        move_into_place(tmp, out)
        return out
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
