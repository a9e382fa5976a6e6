"""Where a LeRobot dataset named only by its repo id lives on this machine — lerobot's own
places, looked up without a network call (wamkit never downloads at run time):

1. ``$HF_LEROBOT_HOME/<repo_id>`` (default ``~/.cache/huggingface/lerobot/<repo_id>``): a local
   copy, or one an older lerobot downloaded there;
2. lerobot's revision-safe Hub cache ``$HF_LEROBOT_HOME/hub``, and the Hugging Face hub cache
   ``$HF_HUB_CACHE`` (where ``hf download <repo_id> --repo-type dataset`` puts it): the snapshot a
   ``v3.*`` ref names (the revision lerobot picks), else ``main``'s, else the newest snapshot.

A snapshot counts only when it holds ``meta/info.json``.
"""

from __future__ import annotations

import os
from pathlib import Path


def lerobot_home() -> Path:
    """``$HF_LEROBOT_HOME`` as lerobot computes it (``$HF_HOME/lerobot``)."""
    from huggingface_hub import constants

    hf_home = os.getenv("HF_HOME", constants.HF_HOME)
    return Path(os.getenv("HF_LEROBOT_HOME", Path(hf_home) / "lerobot")).expanduser()


def hub_caches() -> list[Path]:
    """lerobot's Hub cache, then the Hugging Face hub cache."""
    from huggingface_hub import constants

    hf_home = os.getenv("HF_HOME")
    hub = os.getenv("HF_HUB_CACHE") or (str(Path(hf_home) / "hub") if hf_home else constants.HF_HUB_CACHE)
    return [lerobot_home() / "hub", Path(hub).expanduser()]


def _snapshot(repo: Path, refs: tuple[str, ...], marker: str | None) -> Path | None:
    """The snapshot of a cached repo that the first ref named in ``refs`` points at (a name ending
    in ``*`` matches by prefix, newest name first), else the newest snapshot; only snapshot folders
    holding ``marker`` (a relative path; None: any folder) count."""
    snaps = repo / "snapshots"
    if not snaps.is_dir():
        return None
    ok = (lambda p: p.is_dir()) if marker is None else (lambda p: (p / marker).is_file())  # noqa: E731
    named = sorted((p for p in (repo / "refs").iterdir() if p.is_file()), key=lambda p: p.name,
                   reverse=True) if (repo / "refs").is_dir() else []
    for want in refs:
        for ref in named:
            if ref.name == want or (want.endswith("*") and ref.name.startswith(want[:-1])):
                snap = snaps / ref.read_text().strip()
                if ok(snap):
                    return snap
    found = [p for p in snaps.iterdir() if ok(p)]
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def cached_dataset(repo_id: str) -> tuple[Path | None, list[Path]]:
    """``(folder, None)`` of ``repo_id`` in lerobot's caches, or ``(None, places looked in)``."""
    looked: list[Path] = []
    local = lerobot_home() / repo_id
    looked.append(local)
    if (local / "meta" / "info.json").is_file():
        return local, looked
    for cache in hub_caches():
        repo = cache / ("datasets--" + repo_id.replace("/", "--"))
        looked.append(repo)
        snap = _snapshot(repo, ("v3.*", "main"), "meta/info.json")
        if snap is not None:
            return snap, looked
    return None, looked


def cached_model(repo_id: str) -> tuple[Path | None, list[Path]]:
    """``(folder, looked)`` of a model repo (a lerobot ``pretrained_model`` on the Hub) in the HF
    hub cache (``models--<org>--<name>``, the snapshot ``main`` names, else the newest)."""
    looked: list[Path] = []
    for cache in hub_caches()[1:]:
        repo = cache / ("models--" + repo_id.replace("/", "--"))
        looked.append(repo)
        snap = _snapshot(repo, ("main",), None)
        if snap is not None:
            return snap, looked
    return None, looked


def looks_like_repo_id(text: str) -> bool:
    """``org/name`` that is not a path on this machine."""
    parts = text.split("/")
    return (len(parts) == 2 and all(parts) and not text.startswith((".", "~", "/"))
            and not Path(text).exists())
