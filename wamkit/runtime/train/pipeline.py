"""From a config to model-ready batches: sources, windows, a resumable data order,
workers, and the frozen encoders (latent codec, text encoder) with their caches.

Data order: epoch ``e`` is a permutation drawn from ``seed + e``; global micro-batch ``m``
takes the next ``batch_size · world`` indices of it, and rank ``r`` its contiguous
``batch_size`` slice — a pure function of (seed, m), so a resumed run continues exactly
where it stopped and N processes see what one process with the same global batch sees.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, Iterator

import torch
from torch.utils.data import DataLoader, Sampler

from wamkit.core.cache import TensorCache, cache_root, fingerprint  # noqa: F401  (cache_root: used here and re-exported)
from wamkit.core.flow import SampleNoise
from wamkit.core.interfaces import FittedCodecConfig
from wamkit.core.registry import registry
from wamkit.runtime.data.augment import ClipAugment
from wamkit.runtime.data.fingerprint import dataset_fingerprint, file_stamps
from wamkit.runtime.data.normalize import Normalizer
from wamkit.runtime.data.windows import Source, WindowDataset, resize_key
from wamkit.runtime.procs import loader_worker_init


def data_sources(config: Any, log=print) -> list[Source]:
    """The configured datasets, or the embedded demo dataset (built once, then reused)."""
    d = config.data
    if d.datasets:
        return [Source(Path(s.root).expanduser(), s.repo_id) for s in d.datasets]
    from wamkit.runtime.data.demo import REPO_ID as DEMO_REPO_ID
    from wamkit.runtime.data.demo import ensure_demo_dataset

    root = ensure_demo_dataset(tasks=tuple(d.demo.tasks), episodes=d.demo.episodes, seed=d.demo.seed,
                               image_size=tuple(d.demo.image_size), depth=d.demo.depth or d.depth)
    return [Source(Path(root), DEMO_REPO_ID)]


class MicroBatches(Sampler[list[int]]):
    """Index lists of this rank's micro-batches ``start, start+1, ...`` (see module doc)."""

    def __init__(self, n: int, batch_size: int, seed: int, start: int = 0, total: int | None = None,
                 rank: int = 0, world: int = 1) -> None:
        self.n, self.b, self.seed, self.start, self.total = n, batch_size, seed, start, total
        self.rank, self.world = rank, world
        self.per_epoch = n // (batch_size * world)
        if self.per_epoch == 0:
            raise ValueError(f"dataset of {n} windows is smaller than one global batch ({batch_size} x {world})")

    def indices(self, m: int) -> list[int]:
        epoch, pos = divmod(m, self.per_epoch)
        perm = torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed + epoch))
        g = self.b * self.world
        chunk = perm[pos * g:(pos + 1) * g]
        return chunk[self.rank * self.b:(self.rank + 1) * self.b].tolist()

    def __iter__(self) -> Iterator[list[int]]:
        m = self.start
        while self.total is None or m < self.total:
            yield self.indices(m)
            m += 1

    def __len__(self) -> int:
        if self.total is None:
            raise TypeError("an endless sampler has no length")
        return self.total - self.start


MEMO_BYTES = 512 * 2**20
"""Per latent or teacher cache: entries kept in memory once read or written (the demo dataset's
3 641 windows hold ~60 MB of latents and ~55 MB per teacher); a disk read and its checks cost
~0.6 ms, five of them per window at every step."""

AUGMENT_SALT = 0x5EED_A06
"""Added to the run's seed for the augmentation streams (distinct from the flow-noise streams)."""


def sample_noise(seed: int, micro: int, global_batch: int, rank: int, batch_size: int) -> SampleNoise:
    """One noise stream per sample, keyed by its place in the global micro-batch."""
    base = (seed * 1_000_003 + micro * global_batch) % (2**62)
    return SampleNoise([base + rank * batch_size + i for i in range(batch_size)])


def augment_streams(seed: int, micro: int, global_batch: int, rank: int, batch_size: int) -> SampleNoise:
    """The ``data.augment`` draws: per-sample streams like :func:`sample_noise`'s, apart from them."""
    return sample_noise(seed + AUGMENT_SALT, micro, global_batch, rank, batch_size)


def producer_identity(cfg: Any) -> str:
    """Cache identity of a frozen component: its config, and the size and mtime of every local
    file it names (new weights at the same path must not serve old entries)."""
    return fingerprint(cfg.type, {**cfg.model_dump(mode="json"), "files": file_stamps(cfg)})


def codec_producer(lc: Any) -> str:
    """Cache identity of a latent codec: its config, with a named weights file by content (a refit
    written to the same path must not serve stale latents)."""
    weights = lc.weights if isinstance(lc, FittedCodecConfig) else None
    if not weights:
        return fingerprint(lc.type, lc)
    import hashlib

    h = hashlib.sha256()
    with open(Path(weights).expanduser(), "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return fingerprint(lc.type, {**lc.model_dump(mode="json", exclude={"weights"}), "weights_sha256": h.hexdigest()})


def caches_latents(config: Any, reg: Any = None) -> bool:
    """``data.cache_latents``, or when unset, the codec's own choice (``LatentCodec.cache_latents``);
    never with ``data.augment`` (each step encodes another view)."""
    if config.data.augment.active:
        return False
    if config.data.cache_latents is not None:
        return bool(config.data.cache_latents)
    return bool((reg or registry()).get("latent_codec", config.model.latent_codec.type).cache_latents)


def collate(items: list[dict]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in items[0]:
        vals = [it[k] for it in items]
        out[k] = torch.stack(vals) if isinstance(vals[0], torch.Tensor) else vals
    return out


class FrozenEncoders:
    """The config's frozen latent codec and text encoder, with the prompt cache.

    Shared by training (:class:`BatchEncoder`) and evaluation (``wamkit.runtime.eval.policy``), so both
    encode observations and prompts with the same components and cache entries."""

    def __init__(self, config: Any, device: torch.device, plan: Any, reg: Any = None) -> None:
        reg = reg or registry()
        m = config.model
        from wamkit.core.interfaces import BuildContext
        from wamkit.core.plan import check_encoders, codec_geometry

        ctx = BuildContext(dims=m.dims, geometry=plan.geometry)
        if m.latent_codec is None or m.text_encoder is None:
            raise ValueError("model.latent_codec and model.text_encoder are needed to encode observations and prompts")
        if not plan.encoders_checked:
            check_encoders(config, reg)
        self.codec = reg.get("latent_codec", m.latent_codec.type).build(m.latent_codec, ctx).freeze().to(device)
        built = (self.codec.channels, self.codec.spatial_factor, self.codec.temporal_factor)
        declared = codec_geometry(config, reg)
        if built != (declared.channels, declared.spatial_factor, declared.temporal_factor):
            raise ValueError(f"latent codec {m.latent_codec.type!r} declared {declared} for its config but built "
                             f"channels/spatial/temporal {built} (a plugin bug: declared() must follow the config)")
        self._reg, self._ctx, self._text_cfg, self._codec_name = reg, ctx, m.text_encoder, m.latent_codec.type
        self._text_dim = m.dims.text_dim
        self._text: Any = None
        self.device = device
        self.text_cache = TensorCache(cache_root() / "text", producer_identity(m.text_encoder))
        self._prompts: dict[str, torch.Tensor] = {}

    @property
    def text(self) -> Any:
        """The text encoder, built at its first use: a prompt the disk cache lacks. A policy whose
        prompts were cached in training never loads it (for the CPU default that is transformers'
        import and MiniLM's weights, ~5 s of every evaluation worker's start-up)."""
        if self._text is None:
            te, width = self._text_cfg, self._text_dim
            text = self._reg.get("text_encoder", te.type).build(te, self._ctx).freeze().to(self.device)
            if text.dim != width:
                raise ValueError(f"model.dims.text_dim is {width} but text encoder {te.type!r} "
                                 f"gives {text.dim}-d states; set model.dims.text_dim={text.dim}")
            self._text = text
        return self._text

    def to(self, device: torch.device) -> None:
        """Move the codec, a built text encoder and the prompts in memory to ``device``."""
        self.device = torch.device(device)
        self.codec.to(self.device)
        if self._text is not None:
            self._text.to(self.device)
        self._prompts = {k: v.to(self.device) for k, v in self._prompts.items()}

    def prompt(self, text: str) -> torch.Tensor:
        """Context ``[max_len, dim]`` of one prompt (memory, then disk cache, then the encoder)."""
        if text not in self._prompts:
            def compute():
                ctx, mask = self.text.encode([text])
                self._check_text(ctx, mask)
                return {"context": ctx[0], "mask": mask[0]}

            self._prompts[text] = self.text_cache.get_or_compute({"prompt": text}, compute)["context"]
        return self._prompts[text]

    def encode_video(self, video: torch.Tensor) -> torch.Tensor:
        """``codec.encode`` of ``[B, 3, T, H, W]`` in [-1, 1], checked against the codec's declared
        geometry: latents ``[B, C, latent_frames(T), H/s, W/s]``, else a ``PluginError`` naming it."""
        z = self.codec.encode(video)
        c = self.codec
        b, _, t, h, w = video.shape
        want = (b, c.channels, c.latent_frames(t), h // c.spatial_factor, w // c.spatial_factor)
        if not isinstance(z, torch.Tensor) or tuple(z.shape) != want or not z.is_floating_point():
            from wamkit.core.errors import PluginError

            name = self._codec_name
            got = f"{z.dtype} {tuple(z.shape)}" if isinstance(z, torch.Tensor) else type(z).__name__
            raise PluginError(f"plugin {self._reg.plugin_of('latent_codec', name)!r}: latent_codec "
                              f"{name!r} at model.latent_codec: encode() of video {tuple(video.shape)} gave {got}; "
                              f"expected floating {want} (channels, latent_frames(T), H and W / spatial_factor)")
        return z

    def _check_text(self, ctx: Any, mask: Any) -> None:
        """What ``encode([prompt])`` gave, against the text encoder's declared width (the model's
        ``model.dims.text_dim``): a context of another shape or a mask that is not a boolean
        ``[1, L]`` would be cached and fed to the model. A ``PluginError`` names the component."""
        from wamkit.core.errors import PluginError

        te, dim = self._text_cfg, self._text_dim

        def described(x: Any) -> str:
            return f"a {x.dtype} tensor of shape {tuple(x.shape)}" if isinstance(x, torch.Tensor) else type(x).__name__

        problem = None
        if not (isinstance(ctx, torch.Tensor) and ctx.ndim == 3 and ctx.shape[0] == 1 and ctx.shape[2] == dim
                and ctx.is_floating_point()):
            problem = f"a context of {described(ctx)}, expected a floating [1, L, {dim}] tensor"
        elif not (isinstance(mask, torch.Tensor) and mask.dtype == torch.bool and mask.shape == ctx.shape[:2]):
            problem = f"a mask of {described(mask)}, expected a bool {tuple(ctx.shape[:2])} tensor"
        if problem:
            plugin = self._reg.plugin_of("text_encoder", te.type)
            raise PluginError(f"plugin {plugin!r}: text_encoder {te.type!r} at model.text_encoder: encode([prompt]) "
                              f"gave {problem}")


class BatchEncoder(FrozenEncoders):
    """Raw windows → the model's training batch, with the frozen encoders.

    ``latents`` from the codec (cached per window when ``cache_latents``; from the augmented
    frames under ``data.augment``), ``text`` from the text encoder (each prompt encoded once, cached
    on disk), validity masks from the pads.
    """

    def __init__(self, config: Any, device: torch.device, plan: Any, reg: Any = None) -> None:
        from wamkit.core.interfaces import BuildContext
        from wamkit.core.plan import follow_geometry

        config = follow_geometry(config, plan.geometry)  # unset teacher horizons: the geometry's
        super().__init__(config, device, plan, reg)
        reg = reg or registry()
        m = config.model

        ctx = BuildContext(dims=m.dims, geometry=plan.geometry)
        self.tf = self.codec.temporal_factor
        self.latent_cache = (TensorCache(cache_root() / "latents", codec_producer(m.latent_codec), memo_bytes=MEMO_BYTES)
                             if caches_latents(config) else None)
        self.data_cfg = config.data
        self.cameras = len(config.data.cameras)
        self.augment = (ClipAugment(config.data.augment, config.data.image_size)
                        if config.data.augment.active else None)
        self.teachers = {n: reg.get("teacher", t.type).build(t, ctx).freeze().to(device)
                         for n, t in m.teachers.items()}
        self.teacher_caches = {n: TensorCache(cache_root() / "teachers", producer_identity(t), memo_bytes=MEMO_BYTES)
                               for n, t in m.teachers.items()} if config.data.cache_teachers else {}
        self.targets = {}  # target name -> (target, teacher name) for targets fed by a teacher
        self.field_keys = sorted(k for p in plan.producers.values() for k in p.fields())
        self._dataset_ids: dict[Any, str] = {}
        self._view_keys: dict[Any, dict[str, str]] = {}

        for name, target in plan.targets.items():
            teacher = target.teacher_key
            if teacher is not None:
                target.check_teacher(name, self.teachers[teacher].outputs)
                self.targets[name] = (target, teacher)

    def cache_progress(self, windows: int) -> dict[str, str]:
        """While the first epoch fills the teachers' cache: how much of it is filled, for the
        progress bar (those steps run the teachers and are slower; the bar says why, and how long)."""
        caches = list(self.teacher_caches.values())
        want = windows * self.cameras
        if not caches or min(c.misses for c in caches) == 0 or min(c.hits + c.misses for c in caches) >= want:
            return {}
        return {"teachers": f"{100 * min(1.0, min(c.misses for c in caches) / want):.0f}% cached"}

    def view_key(self, src: Source) -> dict[str, str]:
        """:func:`~wamkit.runtime.data.windows.resize_key` of one dataset (once per encoder)."""
        if src.root not in self._view_keys:
            self._view_keys[src.root] = resize_key(self.data_cfg, [src.root])
        return self._view_keys[src.root]

    def dataset_id(self, src: Source) -> str:
        """The dataset's content fingerprint (once per encoder): what cache keys name it by, so a
        dataset regenerated at the same path never hits the old entries."""
        if src.root not in self._dataset_ids:
            self._dataset_ids[src.root] = dataset_fingerprint(src.root)
        return self._dataset_ids[src.root]

    def _window_key(self, src: Source, episode: int, frame: int) -> dict[str, Any]:
        """What names one window's cached entries (the teachers' add camera and tf)."""
        return {"dataset": self.dataset_id(src), "repo_id": src.repo_id, "episode": int(episode),
                "frame": int(frame), "size": list(self.data_cfg.image_size), **self.view_key(src),
                "num_frames": self.data_cfg.num_frames, "stride": self.data_cfg.video_stride}

    def _latent_key(self, src: Source, episode: int, frame: int) -> dict[str, Any]:
        return {**self._window_key(src, episode, frame), "cameras": list(self.data_cfg.cameras)}

    def _teacher_key(self, src: Source, episode: int, frame: int, camera: int) -> dict[str, Any]:
        return {**self._window_key(src, episode, frame), "camera": self.data_cfg.cameras[camera], "tf": self.tf}

    def _batch_keys(self, batch: dict[str, Any], sources: list[Source], key, *args) -> list[dict[str, Any]]:
        return [key(sources[d], e, f, *args) for d, e, f in
                zip(batch["dataset_index"], batch["episode_index"], batch["frame_index"])]

    @staticmethod
    def _through_cache(cache: TensorCache, keys: list[dict], compute, expect=None) -> dict[str, torch.Tensor]:
        """The entries of ``keys`` stacked ``[B, ...]``: hits read from ``cache``, every miss of the
        batch computed in one ``compute(indices)`` call (batched tensors) and written."""
        rows = [cache.read(k, expect) for k in keys]
        missing = [i for i, r in enumerate(rows) if r is None]
        if missing:
            out = compute(missing)
            for j, i in enumerate(missing):
                rows[i] = {k: v[j].detach().cpu().contiguous() for k, v in out.items()}
                cache.write(keys[i], rows[i])
        cache.hits += len(rows) - len(missing)
        cache.misses += len(missing)
        return {k: torch.stack([r[k] for r in rows]) for k in rows[0]}

    @torch.no_grad()
    def latents(self, batch: dict[str, Any], sources: list[Source] | None = None) -> torch.Tensor:
        video = batch["video"].to(self.device)
        if self.latent_cache is None or sources is None:
            return self.encode_video(video)
        keys = self._batch_keys(batch, sources, self._latent_key)
        out = self._through_cache(self.latent_cache, keys, lambda idx: {"latents": self.encode_video(video[idx])})
        return out["latents"].to(self.device)

    def uncached_windows(self, dataset: WindowDataset, sources: list[Source]) -> list[int]:
        """Indices of the windows some cache (latents, a teacher) has no entry for, from the
        dataset's tables and the cache folders alone (no video decoded)."""
        caches = ([(self.latent_cache, lambda s, e, f: [self._latent_key(s, e, f)])] if self.latent_cache else []) + [
            (c, lambda s, e, f: [self._teacher_key(s, e, f, cam) for cam in range(self.cameras)])
            for c in self.teacher_caches.values()]
        if not caches:
            return []
        return [i for i, (d, e, f) in enumerate(dataset.window_ids())
                if any(not c.path(k).exists() for c, keys in caches for k in keys(sources[d], e, f))]

    def fill_caches(self, dataset: WindowDataset, sources: list[Source], log=None, reads: int | None = None,
                    batch_size: int = 32) -> int:
        """Encode and run the teachers on every window the caches lack, in index order and in
        batches of ``batch_size``, with a progress bar (rate, ETA) — before training, whose first
        epoch would otherwise compute them a training batch at a time between its steps. Skipped
        when the run ``reads`` fewer windows than the dataset holds (it computes what it reads).
        Returns how many windows were computed."""
        if reads is not None and reads < len(dataset):
            return 0
        todo = self.uncached_windows(dataset, sources)
        if not todo:
            return 0
        from wamkit.runtime.progress import PhaseProgress

        what = " and ".join((["latents"] if self.latent_cache else []) + (["teachers"] if self.teacher_caches else []))
        with PhaseProgress(f"caching {what}", len(todo), unit="window", log=log) as bar:
            for start in range(0, len(todo), batch_size):
                chunk = todo[start:start + batch_size]
                batch = collate([dataset[i] for i in chunk])
                if self.latent_cache is not None:
                    self.latents(batch, sources)
                if self.teacher_caches:
                    self.teacher_targets(batch, sources)
                bar.update(len(chunk))
        if log is not None:
            log(f"cached the {what} of {len(todo)} windows")
        return len(todo)

    def _augmented(self, batch: dict[str, Any], augment: SampleNoise | None) -> dict[str, Any]:
        if self.augment is None or augment is None:
            return batch
        return {**batch, "video": self.augment(batch["video"], augment.gens)}

    def teacher_frames(self, batch: dict[str, Any], kind: str = "rgb") -> list[torch.Tensor]:
        """Per camera ``[B, 1+P, ch, H, W]``: the current frame and the last frame of each
        future latent frame (sampled indices tf, 2·tf, ...); RGB in [0, 1] or depth in metres."""
        frames = batch["depth" if kind == "depth" else "video"]  # (teacher_targets checked depth is there)
        idx = [0] + list(range(self.tf, frames.shape[2], self.tf))
        frames = frames[:, :, idx].to(self.device)  # the sampled frames only, then scaled
        if kind != "depth":
            frames = ((frames + 1) / 2).clamp(0, 1)
        frames = frames.permute(0, 2, 1, 3, 4)  # [B, 1+P, ch, H, C*W]
        w = frames.shape[-1] // self.cameras
        return [frames[..., c * w:(c + 1) * w] for c in range(self.cameras)]

    @torch.no_grad()
    def teacher_targets(self, batch: dict[str, Any], sources: list[Source] | None) -> dict[str, torch.Tensor]:
        """Batch entries of every teacher-fed target (teachers run per camera; cached per window)."""
        if not self.targets:
            return {}
        outs: dict[str, dict[str, torch.Tensor]] = {}
        for name, teacher in self.teachers.items():
            if teacher.inputs == "depth" and "depth" not in batch:  # (said even when every entry is cached)
                raise ValueError("a depth teacher needs data.depth: true (and depth in the dataset)")
            # the frames are made only if some entry is missing (a cached run reads them from memory)
            cams = functools.cache(functools.partial(self.teacher_frames, batch, teacher.inputs))
            per_cam = [self._teacher_run(name, teacher, lambda c=c: cams()[c], batch, c, sources)
                       for c in range(self.cameras)]
            outs[name] = {k: torch.stack([o[k] for o in per_cam], dim=1) for k in per_cam[0]}  # [B, C, ...]
        entries: dict[str, torch.Tensor] = {}
        for target, teacher in self.targets.values():
            entries.update(target.from_teacher(outs[teacher], self.codec.spatial_factor))
        return {k: v.to(self.device) for k, v in entries.items()}

    def _teacher_run(self, name, teacher, frames, batch, camera, sources) -> dict[str, torch.Tensor]:
        """``frames()``: this camera's teacher frames (made on first call)."""
        cache = self.teacher_caches.get(name)
        if cache is None or sources is None:
            return teacher.extract(frames())
        keys = self._batch_keys(batch, sources, self._teacher_key, camera)
        out = self._through_cache(cache, keys, lambda idx: teacher.extract(frames()[idx]), teacher.outputs)
        return {k: v.to(self.device) for k, v in out.items()}

    def __call__(self, batch: dict[str, Any], sources: list[Source] | None = None,
                 augment: SampleNoise | None = None) -> dict[str, torch.Tensor]:
        """The model's batch of a raw window batch. ``augment`` (one stream per sample): the
        ``data.augment`` draws; the teachers read the frames before augmentation."""
        b = batch["video"].shape[0]
        pad = batch["video_is_pad"][:, 1:]
        future_valid = ~pad.reshape(b, -1, self.tf).all(dim=2)  # a latent frame is padded if all its frames are
        dev = self.device
        return {
            **self.teacher_targets(batch, sources),
            **{k: batch[k].to(dev) for k in self.field_keys},
            "latents": self.latents(self._augmented(batch, augment), sources),
            "latents_valid": future_valid.to(dev),
            "actions": batch["actions"].to(dev), "actions_valid": (~batch["actions_is_pad"]).to(dev),
            "proprio": batch["proprio"].to(dev),
            "text": torch.stack([self.prompt(p) for p in batch["prompt"]]).to(dev),
        }


def loader_workers(train_cfg: Any, device: str = "cpu", cores: int | None = None) -> int:
    """``train.num_workers``, or when unset, what fits the machine: none where the cores are taken by
    the model's own threads (≤ 2 cores) or the run is too short to repay the workers' start-up
    (< 100 micro-batches); otherwise a quarter of the cores, at most 4 — or, when a GPU computes,
    every core but one, at most 8."""
    if train_cfg.num_workers is not None:
        return int(train_cfg.num_workers)
    from wamkit.runtime.threads import available_cores

    cores = cores or available_cores()
    if cores <= 2 or train_cfg.steps * train_cfg.grad_accum < 100:
        return 0
    return min(8, cores - 1) if device == "cuda" else min(4, max(1, cores // 4))


def make_loader(dataset: WindowDataset, train_cfg: Any, start: int, total: int, rank: int = 0,
                world: int = 1, workers: int | None = None) -> DataLoader:
    sampler = MicroBatches(len(dataset), train_cfg.batch_size, train_cfg.seed, start, total, rank, world)
    workers = loader_workers(train_cfg) if workers is None else workers
    # Workers start from a fresh forkserver process: a plain fork would inherit open video
    # decoders (FFmpeg state is not fork-safe) whenever the parent has read a sample first.
    # Workers ignore SIGINT (the trainer stops them after its checkpoint) and exit as soon as the
    # trainer is gone, however it died (wamkit.runtime.procs).
    return DataLoader(dataset, batch_sampler=sampler, num_workers=workers, collate_fn=collate,
                      pin_memory=torch.cuda.is_available(), persistent_workers=False,
                      prefetch_factor=4 if workers else None,
                      multiprocessing_context="forkserver" if workers else None,
                      worker_init_fn=functools.partial(loader_worker_init, os.getpid()) if workers else None)


def open_dataset(config: Any, normalizer: Normalizer | None = None, log=print,
                 producers: dict | None = None) -> tuple[WindowDataset, list[Source]]:
    """The windows of the configured data; ``producers`` (the plan's) add ``data.fields``."""
    sources = data_sources(config, log)
    return WindowDataset(config.data, sources, normalizer, producers or {}, log=log), sources
