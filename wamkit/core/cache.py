"""Content-addressed caches for latents, text embeddings and teacher targets.

An entry's key is a sha256 over the *inputs* (a caller-given fingerprint: prompt text,
dataset path + episode + frame indices...) and over the *producer* (component name,
its config as canonical JSON, and a format version), so a changed input or a changed
component never reads a stale entry. Entries are safetensors files written atomically
(temp file + ``os.replace``); the metadata records the key, the producer, every tensor's
shape and a sha256 of the tensor bytes, all checked on read. A missing, corrupt or
mismatching entry is recomputed and rewritten — never trusted; the first damaged entry of a
cache is reported (which cache, which entry, what was wrong), the rest are counted.

    cache = TensorCache(root, producer=fingerprint("minilm", cfg, version=1))
    tensors = cache.get_or_compute({"prompt": text}, lambda: {"context": ..., "mask": ...})
"""

from __future__ import annotations

import collections
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from safetensors import safe_open

from wamkit.core.weights import save_atomic

FORMAT = "wamkit-cache-2"  # 2: a content digest per entry


def cache_root() -> Path:
    """Where wamkit keeps its caches: ``$WAMKIT_CACHE``, else ``~/.cache/wamkit``."""
    return Path(os.environ.get("WAMKIT_CACHE", Path.home() / ".cache" / "wamkit"))


def touch(path: Path) -> None:
    """Mark a cache entry used now (its access time, which ``wamkit cache prune`` reads; set
    explicitly so that a ``noatime`` mount does not make a daily-read entry look unused)."""
    try:
        os.utime(path, (time.time(), path.stat().st_mtime))
    except OSError:  # a read-only cache: pruning is not this reader's concern
        pass


def canonical(obj: Any) -> str:
    """Deterministic JSON of configs and input descriptions (pydantic models included)."""
    from pydantic import BaseModel

    if isinstance(obj, BaseModel):
        obj = obj.model_dump(mode="json")
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def fingerprint(name: str, config: Any = None, version: int | str = 1) -> str:
    """Identity of a producing component: name, config, format version."""
    return canonical({"name": name, "config": config, "version": version})


def digest(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(canonical(p).encode())
        h.update(b"\0")
    return h.hexdigest()


def content_digest(tensors: Mapping[str, torch.Tensor]) -> str:
    """sha256 over the tensors' names, dtypes, shapes and bytes (in name order)."""
    h = hashlib.sha256()
    for k in sorted(tensors):
        t = tensors[k].detach().cpu().contiguous()
        h.update(f"{k}|{t.dtype}|{list(t.shape)}".encode() + b"\0")
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


class TensorCache:
    """A folder of content-addressed safetensors entries for one producer."""

    def __init__(self, root: str | os.PathLike, producer: str, say: Callable[[str], None] | None = None,
                 memo_bytes: int = 0) -> None:
        """``memo_bytes``: keep up to this many bytes of entries read or written in memory (least
        recently used dropped first), so a training run that reads every window several times opens
        and checks each file once; the tensors a memo hit returns are shared: read, do not modify."""
        self.root = Path(root)
        self.producer = producer
        self.hits = self.misses = self.rejected = 0
        self._say = say or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.memo_bytes = int(memo_bytes)
        self._memo: collections.OrderedDict[str, dict[str, torch.Tensor]] = collections.OrderedDict()
        self._memo_size = 0

    def key(self, inputs: Any) -> str:
        return digest(FORMAT, self.producer, inputs)

    def path(self, inputs: Any) -> Path:
        return self._path(self.key(inputs))

    def _path(self, k: str) -> Path:
        return self.root / k[:2] / f"{k}.safetensors"

    @staticmethod
    def _nbytes(tensors: Mapping[str, torch.Tensor]) -> int:
        return sum(t.numel() * t.element_size() for t in tensors.values())

    def _remember(self, k: str, tensors: Mapping[str, torch.Tensor]) -> None:
        size = self._nbytes(tensors)
        if size > self.memo_bytes or k in self._memo:
            return
        # a view (a row of a batch's output) would keep its whole storage alive: keep compact copies
        self._memo[k] = {n: t if t.untyped_storage().nbytes() == t.numel() * t.element_size() else t.clone()
                         for n, t in tensors.items()}
        self._memo_size += size
        while self._memo_size > self.memo_bytes:
            self._forget(next(iter(self._memo)))

    def _forget(self, k: str) -> None:
        old = self._memo.pop(k, None)
        if old is not None:
            self._memo_size -= self._nbytes(old)

    @staticmethod
    def _mismatch(tensors: Mapping[str, torch.Tensor], expect: Mapping[str, tuple[int, ...]] | None) -> str:
        if expect is not None and (set(expect) != set(tensors)
                                   or any(tuple(tensors[k].shape) != tuple(s) for k, s in expect.items())):
            return f"holds {({k: tuple(v.shape) for k, v in tensors.items()})}, expected {dict(expect)}"
        return ""

    def read(self, inputs: Any, expect: Mapping[str, tuple[int, ...]] | None = None) -> dict[str, torch.Tensor] | None:
        """The entry's tensors, or None when missing or invalid (invalid entries are counted)."""
        k = self.key(inputs)
        hit = self._memo.get(k)
        if hit is not None and not self._mismatch(hit, expect):
            self._memo.move_to_end(k)
            return dict(hit)  # (the access time, for `cache prune`, is this process's first read)
        path = self._path(k)
        if not path.exists():
            return None
        why = ""
        try:
            with safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
                tensors = {k: f.get_tensor(k) for k in f.keys()}
            if meta.get("format") != FORMAT:
                why = f"format {meta.get('format')!r}, not {FORMAT!r}"
            elif meta.get("key") != k or meta.get("producer") != self.producer:
                why = "written for other inputs"
            elif json.loads(meta.get("shapes", "{}")) != {n: list(v.shape) for n, v in tensors.items()}:
                why = "shapes differ from its record"
            elif meta.get("sha256") != content_digest(tensors):
                why = "its content does not match its digest"
            else:
                why = self._mismatch(tensors, expect)
        except Exception as exc:  # unreadable: truncated, not safetensors...
            why = f"unreadable ({type(exc).__name__}: {exc})"
        if why:
            if self.rejected == 0:
                self._say(f"cache {self.root}: entry {path.name} is damaged or stale ({why}); recomputing it "
                          f"(later bad entries of this cache are recomputed silently)")
            self.rejected += 1
            return None
        touch(path)
        if self.memo_bytes:
            self._remember(k, tensors)
        return tensors

    def write(self, inputs: Any, tensors: Mapping[str, torch.Tensor]) -> Path:
        k = self.key(inputs)
        path = self._path(k)
        meta = {"format": FORMAT, "key": k, "producer": self.producer,
                "shapes": json.dumps({n: list(v.shape) for n, v in tensors.items()}),
                "sha256": content_digest(tensors)}
        save_atomic(tensors, path, meta)
        if self.memo_bytes:
            self._forget(k)  # (a rewrite of a damaged entry)
            self._remember(k, {n: v.detach().cpu().contiguous() for n, v in tensors.items()})
        return path

    def get_or_compute(self, inputs: Any, compute: Callable[[], Mapping[str, torch.Tensor]],
                       expect: Mapping[str, tuple[int, ...]] | None = None) -> dict[str, torch.Tensor]:
        """Cached tensors for ``inputs``; computed (and stored) on a miss or a bad entry."""
        hit = self.read(inputs, expect)
        if hit is not None:
            self.hits += 1
            return hit
        self.misses += 1
        tensors = {k: v.detach().cpu().contiguous() for k, v in compute().items()}
        self.write(inputs, tensors)
        return tensors
