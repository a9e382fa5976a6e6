"""Built-in CLI verb ``wamkit cache``: what wamkit's caches hold (``$WAMKIT_CACHE``, default
``~/.cache/wamkit``) and pruning the entries no run has used for a while.

An entry's last use is its access time, which every cache hit sets explicitly (so ``noatime``
mounts do not hide use). Every cache is content-addressed and checked on read (:mod:`wamkit.core.cache`), so a pruned
entry is simply computed again when a run needs it. ``prune`` never touches the set-up's
virtual environment (``deps-*``) or the built datasets (``datasets/``: rebuilding LIBERO's takes
an hour); it removes whole entries (a frame store's ``.u8`` with its ``.json``)."""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from wamkit.cli import EXIT_OK, EXIT_USAGE, Command, count
from wamkit.core.hookspecs import hookimpl

PRUNABLE = ("frames", "latents", "teachers", "text", "codecs")
"""Cache folders of derived data (recomputed on demand)."""


def _entries(folder: Path) -> dict[Path, list[Path]]:
    """Entry (folder / stem) → its files."""
    out: dict[Path, list[Path]] = {}
    for f in folder.rglob("*"):
        if f.is_file() and not f.is_symlink():
            out.setdefault(f.parent / f.name.split(".", 1)[0], []).append(f)
    return out


def _last_use(files: list[Path]) -> float:
    return max(max(f.stat().st_atime, f.stat().st_mtime) for f in files)


def _size(files: list[Path]) -> int:
    return sum(f.stat().st_size for f in files)


def _gib(n: int) -> str:
    return f"{n / 2**30:.2f} GiB" if n >= 2**27 else f"{n / 2**20:.1f} MiB"


def _cache_args(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="cache_command", metavar="{info,prune}", required=True)
    sub.add_parser("info", help="each cache's size and entries")
    prune = sub.add_parser("prune", help="remove entries no run has read or written for --older-than days")
    prune.add_argument("--older-than", type=count(0, 100_000), default=30, metavar="DAYS",
                       help="last used more than this many days ago (default: 30; 0: every entry)")
    prune.add_argument("--kind", nargs="+", choices=PRUNABLE, default=list(PRUNABLE), help="caches to prune (default: all)")
    prune.add_argument("--dry-run", action="store_true", help="say what would go, remove nothing")


def _cache_run(args: argparse.Namespace) -> int:
    from wamkit.core.cache import cache_root

    root = cache_root()
    if not root.is_dir():
        print(f"wamkit cache: {root} does not exist (nothing cached yet; $WAMKIT_CACHE moves it)", file=sys.stderr)
        return EXIT_USAGE
    if args.cache_command == "info":
        print(f"{root}  ($WAMKIT_CACHE, default ~/.cache/wamkit)")
        for sub in sorted(p for p in root.iterdir() if p.is_dir()):
            entries = _entries(sub) if sub.name in PRUNABLE or sub.name == "datasets" else {}
            size = sum(_size(v) for v in entries.values()) if entries else sum(
                f.stat().st_size for f in sub.rglob("*") if f.is_file() and not f.is_symlink())
            what = f"{len(entries)} entries" if sub.name in PRUNABLE else (
                "built datasets (kept by prune)" if sub.name == "datasets" else "the set-up's environment (kept by prune)")
            print(f"    {sub.name:<28} {_gib(size):>10}  {what}")
        return EXIT_OK
    cutoff = time.time() - args.older_than * 86400
    gone, freed = 0, 0
    for kind in args.kind:
        folder = root / kind
        if not folder.is_dir():
            continue
        for entry, files in _entries(folder).items():
            if _last_use(files) >= cutoff:
                continue
            gone, freed = gone + 1, freed + _size(files)
            if not args.dry_run:
                for f in files:
                    f.unlink(missing_ok=True)
    verb = "would remove" if args.dry_run else "removed"
    print(f"{verb} {gone} entries ({_gib(freed)}) last used more than {args.older_than} days ago from "
          f"{', '.join(args.kind)} in {root}")
    if not args.dry_run:  # emptied shard folders
        for kind in args.kind:
            for d in sorted((root / kind).glob("**/"), key=lambda p: len(p.parts), reverse=True):
                if d != root / kind and d.is_dir() and not any(d.iterdir()):
                    shutil.rmtree(d, ignore_errors=True)
    return EXIT_OK


@hookimpl
def register_commands(register):
    register(Command("cache", "what wamkit's caches hold ($WAMKIT_CACHE), and pruning old entries "
                              "(`wamkit cache info`, `wamkit cache prune --older-than DAYS`)", _cache_args, _cache_run))
