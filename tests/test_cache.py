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


def test_the_memo_serves_entries_once_checked_within_its_byte_bound(tmp_path):
    """With ``memo_bytes`` an entry read or written once is served from memory (its file is not
    opened again: here it is gone), the least recently used go first past the bound, and an
    ``expect`` the remembered entry does not meet falls back to the file's checks."""
    entry = 4 * 16  # bytes of one entry: 16 float32
    cache = TensorCache(tmp_path, fingerprint("codec", {"s": 8}), memo_bytes=3 * entry)
    for i in range(4):
        cache.write({"i": i}, {"z": torch.full((16,), float(i))})
    assert cache._memo_size == 3 * entry and cache.read({"i": 0}) is not None  # 0 was dropped: read from disk
    assert cache._memo_size <= 3 * entry
    for i in range(4):
        cache.path({"i": i}).unlink()
    assert [cache.read({"i": i}) is not None for i in range(4)] == [True, False, True, True]  # 1 was dropped for 0
    assert torch.equal(cache.read({"i": 3})["z"], torch.full((16,), 3.0))
    assert cache.read({"i": 3}, expect={"z": (8,)}) is None  # not served from the memo against its shape
    batch = torch.arange(64.0).reshape(4, 16)  # rows of a batch's output: views of one storage
    cache.write({"row": 0}, {"z": batch[0]})
    kept = cache._memo[cache.key({"row": 0})]["z"]
    assert kept.untyped_storage().nbytes() == entry and torch.equal(kept, batch[0])  # a compact copy
    plain = TensorCache(tmp_path, fingerprint("codec", {"s": 8}))
    plain.write({"i": 9}, {"z": torch.ones(16)})
    plain.path({"i": 9}).unlink()
    assert plain.read({"i": 9}) is None and not plain._memo  # no memo unless asked for


def test_writes_are_atomic(tmp_path):
    cache = _cache(tmp_path)
    cache.get_or_compute({"i": 1}, lambda: {"z": torch.ones(2)})
    files = [p.name for p in tmp_path.rglob("*") if p.is_file()]
    assert len(files) == 1 and files[0].endswith(".safetensors") and not files[0].startswith(".")


def test_flipped_tensor_bytes_are_caught_reported_once_and_recomputed(tmp_path):
    said = []
    cache = TensorCache(tmp_path, fingerprint("teacher", {"g": 8}), say=said.append)
    for i in range(2):
        cache.get_or_compute({"i": i}, lambda: {"z": torch.arange(64.0)})
    for i in range(2):  # flip bytes inside the tensor data (the file's tail), keep the header valid
        path = cache.path({"i": i})
        data = bytearray(path.read_bytes())
        data[-8:] = b"\xff" * 8  # a NaN where 62-63 were
        path.write_bytes(bytes(data))
    calls = []
    for i in range(2):
        out = cache.get_or_compute({"i": i}, lambda: calls.append(1) or {"z": torch.arange(64.0)})
        assert torch.equal(out["z"], torch.arange(64.0))
    assert len(calls) == 2 and cache.rejected == 2
    assert said == [f"cache {tmp_path}: entry {cache.path({'i': 0}).name} is damaged or stale (its content does not "
                    f"match its digest); recomputing it (later bad entries of this cache are recomputed silently)"]
    assert cache.read({"i": 1}) is not None  # rewritten


def test_a_dataset_regenerated_at_the_same_path_gets_new_cache_keys(tmp_path):
    """Cache keys name a dataset by content, so regenerated frames never hit the old entries."""
    from wamkit.runtime.data.fingerprint import dataset_fingerprint
    from wamkit.testing.datasets import write_tiny_dataset

    root = tmp_path / "ds"
    write_tiny_dataset(root, episodes=1, frames=6, cameras=("c",))
    first = dataset_fingerprint(root)
    assert dataset_fingerprint(root) == first  # stable
    import shutil

    shutil.rmtree(root)
    write_tiny_dataset(root, episodes=1, frames=7, cameras=("c",))  # other content, same path
    assert dataset_fingerprint(root) != first


def test_new_weights_at_the_same_path_change_a_frozen_components_cache_identity(tmp_path):
    from wamkit.components.teachers.classic import EfficientNetLite0Teacher
    from wamkit.runtime.train.pipeline import producer_identity

    weights = tmp_path / "w.pth"
    weights.write_bytes(b"a" * 10)
    cfg = EfficientNetLite0Teacher.Config(weights=str(weights))
    before = producer_identity(cfg)
    weights.write_bytes(b"b" * 11)
    assert producer_identity(cfg) != before


def test_cache_prune_removes_whole_old_entries_and_keeps_the_environment_and_datasets(tmp_path, monkeypatch, capsys):
    import os
    import time

    from wamkit.cli import main

    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path))
    old = time.time() - 40 * 86400
    files = {"frames/aa.json": old, "frames/aa.u8": old, "frames/bb.json": time.time(), "frames/bb.u8": old,
             "latents/00/cc.safetensors": old, "latents/01/dd.safetensors": time.time(),
             "deps-123/lib/x.py": old, "datasets/demo/meta/info.json": old}
    for rel, t in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"x" * 1000)
        os.utime(tmp_path / rel, (t, t))
    assert main(["cache", "prune", "--older-than", "30", "--dry-run"]) == 0
    assert capsys.readouterr().out.startswith("would remove 2 entries (0.0 MiB) last used more than 30 days ago")
    assert all((tmp_path / rel).exists() for rel in files)
    assert main(["cache", "prune", "--older-than", "30"]) == 0
    assert capsys.readouterr().out.startswith("removed 2 entries")
    left = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert left == ["datasets/demo/meta/info.json", "deps-123/lib/x.py", "frames/bb.json", "frames/bb.u8",
                    "latents/01/dd.safetensors"]  # bb was used recently through its .json: the pair stays
    assert not (tmp_path / "latents" / "00").exists()
    assert main(["cache", "info"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"{tmp_path}  ($WAMKIT_CACHE") and any("frames" in line and "1 entries" in line
                                                                     for line in out)


def test_a_run_that_reads_every_window_fills_its_caches_first_in_batches(tmp_path, monkeypatch):
    """``BatchEncoder.fill_caches`` (the trainer calls it before a run that reads every window):
    every window's latents and teacher targets cached, equal to computing them directly; skipped
    for a shorter run; a full cache is recognised from the tables alone (no window decoded)."""
    from model_helpers import run_overlay

    from wamkit.core.config.presets import resolve
    from wamkit.core.plan import plan
    from wamkit.runtime.train.pipeline import BatchEncoder, collate, open_dataset
    from wamkit.testing.datasets import write_tiny_dataset

    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path / "cache"))
    root = write_tiny_dataset(tmp_path / "tiny", episodes=2, frames=12)
    cfg = resolve("mt-wam", [run_overlay(tmp_path, root)], ["data.cache_latents=true"])
    p = plan(cfg)
    ds, sources = open_dataset(cfg, log=lambda m: None, producers=p.producers)
    enc = BatchEncoder(cfg, torch.device("cpu"), p)
    assert enc.latent_cache is not None and set(enc.teacher_caches) == {"tracker", "features"}
    assert ds.window_ids() == [(it["dataset_index"], it["episode_index"], it["frame_index"])
                               for it in (ds[i] for i in range(len(ds)))]
    said = []
    assert enc.fill_caches(ds, sources, said.append, reads=len(ds) - 1) == 0  # a shorter run: as it goes
    assert len(enc.uncached_windows(ds, sources)) == len(ds) == 24
    assert enc.fill_caches(ds, sources, said.append, reads=len(ds), batch_size=10) == 24
    assert enc.uncached_windows(ds, sources) == []
    # the thread governor may add a "threads: ..." line under load
    assert [m for m in said if not m.startswith("threads:")] == ["cached the latents and teachers of 24 windows"]

    batch = collate([ds[i] for i in (3, 17, 9)])
    misses = {n: c.misses for n, c in enc.teacher_caches.items()}, enc.latent_cache.misses
    got = enc(batch, sources)
    assert ({n: c.misses for n, c in enc.teacher_caches.items()}, enc.latent_cache.misses) == misses  # all hits
    torch.testing.assert_close(got["latents"], enc.latents(batch, None), rtol=0, atol=1e-6)
    for k, v in enc.teacher_targets(batch, None).items():  # computed now, for these three alone
        torch.testing.assert_close(got[k].float(), v.float(), rtol=0, atol=1e-5)
    fresh = BatchEncoder(cfg, torch.device("cpu"), p)  # no memo yet: from the files; no teacher frames made
    monkeypatch.setattr(fresh, "teacher_frames", lambda *a: (_ for _ in ()).throw(AssertionError("frames made")))
    again = fresh(batch, sources)
    assert all(torch.equal(again[k], v) for k, v in got.items() if k in again and isinstance(v, torch.Tensor))

    monkeypatch.setattr(type(ds), "__getitem__", lambda self, i: (_ for _ in ()).throw(AssertionError("decoded")))
    assert enc.fill_caches(ds, sources, reads=10_000) == 0
