"""What a run does at its start, and takes back when the start fails: the loader's workers, the files
a fresh run wrote before its first step."""

from __future__ import annotations

import os
import pickle
import shutil
from pathlib import Path
from typing import Any

from wamkit.core.errors import PluginError
from wamkit.runtime.train.checkpoint import has_checkpoint


def start_loader(loader: Any, workers: int) -> Any:
    """``iter(loader)``: its workers (forkserver) get the dataset pickled; a dataset that does not
    pickle (a plugin's field producer or config holding a lambda, a lock, an open file) is one
    ``PluginError`` naming the setting and what failed, not the pickler's traceback."""
    try:
        return iter(loader)
    except (pickle.PicklingError, TypeError, AttributeError) as exc:
        if not workers or "pickle" not in str(exc).lower():
            raise
        raise PluginError(f"train.num_workers={workers}: the data-loader workers receive the dataset pickled, and "
                          f"it does not pickle ({type(exc).__name__}: {exc}); a field producer or a plugin's config "
                          f"holds something that cannot be (a lambda, a lock, an open file): make it picklable, or "
                          f"set train.num_workers=0") from None


def forget_failed_start(run: Path, before: set[str] | None) -> None:
    """A fresh run that failed before its first step (a plugin's loss, a refused value) takes back the
    files it wrote into ``run`` (those not in ``before``), so the corrected retry is accepted; the
    caller keeps everything of a run with a step done or a checkpoint saved."""
    if before is None or not run.is_dir():
        return
    for name in sorted(set(os.listdir(run)) - before - {".lock"}):
        path = run / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)


def used_folder(run: Path, left: list[str]) -> str:
    """Why a fresh run refuses ``run``, which holds ``left`` of an earlier run, and what works next:
    ``--resume`` where there is a checkpoint to resume, else removing the folder."""
    if has_checkpoint(run):
        return (f"{run} holds checkpoints ({', '.join(left)}); continue it with `wamkit train --resume {run}`, "
                f"remove the folder, or choose another train.name")
    return (f"{run} holds files of an earlier run with no checkpoint ({', '.join(left)}), so there is nothing to "
            f"resume; remove the folder (rm -r {run}) or choose another train.name")
