"""Exclusive run and results folders: an OS lock (``flock`` on ``<folder>/.lock``) held for the
writer's life. The kernel drops it when the holder dies, however it dies, so a lock is never
stale; the file names the last holder (pid, command, start time) for the refusal message and
for the note when a new writer takes over from a holder that is gone."""

from __future__ import annotations

import fcntl
import json
import os
import sys
import time
from pathlib import Path

LOCK_FILE = ".lock"


class FolderInUse(RuntimeError):
    """Another live process writes this folder."""


class FolderLock:
    """Hold ``folder``'s lock until :meth:`release` (or process exit); ``what`` names the writer."""

    def __init__(self, folder: str | os.PathLike, what: str, say=None) -> None:
        self.folder = Path(folder)
        self.what = what
        self._say = say or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self._fd: int | None = None

    def acquire(self) -> "FolderLock":
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / LOCK_FILE
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read(fd)
            os.close(fd)
            who = (f"process {holder.get('pid')} ({holder.get('what', '?')}, since {holder.get('since', '?')})"
                   if holder else "another process")
            raise FolderInUse(f"{self.folder} is in use by {who}; wait for it to finish or write elsewhere") from None
        before = _read(fd)
        if before.get("pid") and before.get("pid") != os.getpid():
            self._say(f"{self.folder}: taking over from {before.get('what', 'a writer')} (process {before['pid']}, "
                      f"no longer running)")
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps({"pid": os.getpid(), "what": self.what,
                                   "since": time.strftime("%Y-%m-%d %H:%M:%S")}) + "\n").encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Unlock, leaving the file empty: a file that names a holder means it died holding it."""
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "FolderLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read(fd: int) -> dict:
    try:
        return json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (ValueError, OSError):
        return {}
