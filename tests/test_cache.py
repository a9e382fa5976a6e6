"""Content-addressed caches: keys follow inputs and producer, writes are atomic, bad
entries are recomputed."""

import os

import torch

from wamkit.core.cache import TensorCache, fingerprint


def _cache(tmp_path, **cfg):
    return TensorCache(tmp_path, fingerprint("codec", cfg or {"s": 8}, version=1))


def test_hit_miss_and_key_sensitivity(tmp_path):
    cache, calls = _cache(tmp_path), []

    def compute():
        calls.append(1)
        return {"z": torch.arange(6.0).reshape(2, 3)}

    a = cache.get_or_compute({"episode": 0, "frame": 3}, compute)
    b = cache.get_or_compute({"episode": 0, "frame": 3}, compute)
    assert torch.equal(a["z"], b["z"]) and len(calls) == 1 and (cache.hits, cache.misses) == (1, 1)
    cache.get_or_compute({"episode": 0, "frame": 4}, compute)            # other inputs
    _cache(tmp_path, s=16).get_or_compute({"episode": 0, "frame": 3}, compute)  # other producer config
    assert len(calls) == 3
    assert TensorCache(tmp_path, fingerprint("codec", {"s": 8}, version=2)).key({"e": 0}) != cache.key({"e": 0})


def test_corrupt_and_mismatching_entries_are_recomputed(tmp_path):
    cache = _cache(tmp_path)
    inputs = {"prompt": "push"}
    cache.get_or_compute(inputs, lambda: {"z": torch.ones(4)})
    path = cache.path(inputs)
    path.write_bytes(path.read_bytes()[:10])                      # truncated file
    out = cache.get_or_compute(inputs, lambda: {"z": torch.full((4,), 2.0)})
    assert torch.equal(out["z"], torch.full((4,), 2.0)) and cache.rejected == 1
    # a valid file with the wrong shape for what the reader expects
    out = cache.get_or_compute(inputs, lambda: {"z": torch.zeros(5)}, expect={"z": (5,)})
    assert out["z"].shape == (5,) and cache.rejected == 2
    # a file written for another key (copied over) is not trusted
    other = {"prompt": "pull"}
    cache.get_or_compute(other, lambda: {"z": torch.full((5,), 7.0)})
    os.replace(cache.path(other), path)
    assert cache.read(inputs) is None


def test_writes_are_atomic(tmp_path):
    cache = _cache(tmp_path)
    cache.get_or_compute({"i": 1}, lambda: {"z": torch.ones(2)})
    files = [p.name for p in tmp_path.rglob("*") if p.is_file()]
    assert len(files) == 1 and files[0].endswith(".safetensors") and not files[0].startswith(".")
