"""Training windows from LeRobot datasets (v3.0, read through ``LeRobotDataset``).

One sample is the current frame and what follows it inside its episode:

* ``video`` ``[3, n, H, C·W]`` in [−1, 1]: the current frame and every ``video_stride``-th
  future frame up to ``num_frames − 1`` (n = 1 + (num_frames − 1)/video_stride), each
  camera resized to ``image_size`` and laid side by side (the reference layout);
* ``video_is_pad`` ``[n]``: frames past the episode end (clamped by LeRobot);
* ``actions`` ``[Ha, A]`` (normalised) with ``actions_is_pad`` ``[Ha]``, Ha = num_frames − 1;
* ``proprio`` ``[P]`` (normalised state at the current frame); ``task`` and ``prompt``;
* ``dataset_index``, ``episode_index``, ``frame_index`` (for caches and teachers).

Several datasets are concatenated; they must share fps, cameras and dims. Every mismatch is
a :class:`DatasetError` naming the dataset, the key and the expected value.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from wamkit.core.config.sections import DataConfig
from wamkit.runtime.data.layout import check_layout
from wamkit.runtime.data.normalize import Normalizer, compute_stats


class DatasetError(ValueError):
    """A dataset that cannot serve the configured windows."""


@dataclass(frozen=True)
class Source:
    root: Path
    repo_id: str


def _open(src: Source, delta: dict[str, list[float]] | None, check: bool = False):
    """The LeRobot dataset of ``src``; ``check``: first check its folder (once per source)."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    where = f"dataset {src.repo_id!r} at {src.root}"
    if not (src.root / "meta" / "info.json").is_file():
        raise DatasetError(f"{where}: no LeRobot dataset there (meta/info.json missing)")
    if check:
        try:
            check_layout(src.root, where)
        except ValueError as exc:
            raise DatasetError(str(exc)) from None
    try:
        return LeRobotDataset(src.repo_id, root=src.root, delta_timestamps=delta)
    except DatasetError:
        raise
    except Exception as exc:
        raise DatasetError(f"dataset {src.repo_id!r} at {src.root}: cannot be opened ({type(exc).__name__}: {exc})") from exc


def fit_view(x: torch.Tensor, image_size, mode: str = "rgb", resize: str = "pad") -> torch.Tensor:
    """One camera's frames ``[n, ch, h0, w0]`` → ``[n, ch, H, W]`` (``image_size``):

    * ``pad``: scaled to fit inside, keeping the aspect ratio, centred on black (zero) borders;
    * ``crop``: scaled to cover, keeping the aspect ratio, centre-cropped;
    * ``stretch``: scaled to ``(H, W)`` whatever the aspect ratio.

    Bilinear with antialiasing for RGB, nearest for depth; a view already ``(H, W)`` is unchanged."""
    h, w = image_size
    h0, w0 = x.shape[-2:]
    if (h0, w0) == (h, w):
        return x
    if resize == "stretch":
        th, tw = h, w
    else:
        s = (min if resize == "pad" else max)(h / h0, w / w0)
        th, tw = max(1, round(h0 * s)), max(1, round(w0 * s))
        if resize == "pad":
            th, tw = min(th, h), min(tw, w)
        else:
            th, tw = max(th, h), max(tw, w)
    if (th, tw) != (h0, w0):
        x = (F.interpolate(x, size=(th, tw), mode="bilinear", antialias=True, align_corners=False)
             if mode == "rgb" else F.interpolate(x, size=(th, tw), mode="nearest"))
    if (th, tw) == (h, w):
        return x
    if resize == "pad":
        top, left = (h - th) // 2, (w - tw) // 2
        return F.pad(x, (left, w - tw - left, top, h - th - top))
    top, left = (th - h) // 2, (tw - w) // 2
    return x[..., top:top + h, left:left + w]


def resize_key(data_cfg: Any, roots) -> dict[str, str]:
    """The resize mode as a cache-key entry for windows of the datasets at ``roots``: none when
    every configured camera already has ``image_size`` (no mode changes a pixel, so entries
    written before ``data.resize`` existed stay valid), else ``{"resize": mode}`` (entries of
    another mode, or of the stretch-only past, are never reused)."""
    from wamkit.core.datasets import DatasetInfoError, read_info

    size = tuple(data_cfg.image_size)
    for root in roots:
        try:
            cams = read_info(root).cameras
        except DatasetInfoError:
            return {"resize": data_cfg.resize}
        if any(tuple(cams.get(c, ())) != size for c in data_cfg.cameras):
            return {"resize": data_cfg.resize}
    return {}


def side_by_side(views: list[torch.Tensor], image_size, mode: str = "rgb", resize: str = "pad") -> torch.Tensor:
    """Camera views ``[n, ch, h0, w0]`` (float) → ``[ch, n, H, C·W]``: each fitted to
    ``image_size`` (:func:`fit_view`: ``pad``, ``crop`` or ``stretch``), then laid side by side in
    the given camera order. Training windows and live evaluation observations both go through
    this function, so the model sees the same pixels in both."""
    out = [fit_view(x, image_size, mode, resize) for x in views]
    return torch.cat(out, dim=-1).permute(1, 0, 2, 3).contiguous()


def to_model_range(video: torch.Tensor) -> torch.Tensor:
    """RGB in [0, 1] → the model's [−1, 1]."""
    return video.clamp(0, 1) * 2 - 1


class WindowDataset(Dataset):
    """Fixed-shape training windows over one or more LeRobot datasets."""

    def __init__(self, data_cfg: Any, sources: list[Source], normalizer: Normalizer | None = None,
                 producers: Any = (), log=None) -> None:
        if not sources:
            raise DatasetError("no datasets given")
        # the static section (the schema's subclass adds `data.fields`, which the producers carry; it is
        # built at run time, so it cannot be pickled into loader workers)
        self.cfg = data_cfg = DataConfig.model_validate(data_cfg.model_dump(exclude={"fields"}))
        self.cameras = list(data_cfg.cameras)
        self.image_keys = [f"observation.images.{c}" for c in self.cameras]
        self.n_video = 1 + (data_cfg.num_frames - 1) // data_cfg.video_stride
        self.horizon = data_cfg.num_frames - 1
        plain = [_open(s, None, check=True) for s in sources]
        fps = {s.repo_id: d.fps for s, d in zip(sources, plain)}
        if len(set(fps.values())) > 1:
            raise DatasetError(f"datasets must share one fps, got {fps}")
        self.fps = next(iter(fps.values()))
        for src, ds in zip(sources, plain):
            self._validate(src, ds)
        self.depth_keys = [f"observation.depth.{c}" for c in self.cameras] if data_cfg.depth else []
        delta = {k: [i * data_cfg.video_stride / self.fps for i in range(self.n_video)]
                 for k in self.image_keys + self.depth_keys}
        delta[data_cfg.action_key] = [i / self.fps for i in range(self.horizon)]
        # field producers (data.fields) read more columns at their own frame offsets
        self.producers = dict(producers)
        self.columns: dict[str, list[int]] = {}
        for p in self.producers.values():
            for key, offsets in p.columns().items():
                self.columns[key] = sorted(set(self.columns.get(key, [])) | set(offsets) | (
                    {0} if key == data_cfg.state_key else set()))
        for key, offsets in self.columns.items():
            for src, ds in zip(sources, plain):
                if key not in ds.meta.features:
                    raise DatasetError(f"dataset {src.repo_id!r} at {src.root}: no column {key!r} "
                                       f"(read by data.fields)")
            delta[key] = [o / self.fps for o in offsets]
        self.sources = sources
        self.datasets = [_open(s, delta) for s in sources]
        self.offsets = np.cumsum([0] + [len(d) for d in self.datasets])
        self.fast = [self._fast_reader(s, ds, delta, log) for s, ds in zip(sources, self.datasets)]
        self.normalizer = normalizer or self.compute_normalizer()
        self.normalizer.check_dims({data_cfg.action_key: data_cfg.action_dim, data_cfg.state_key: data_cfg.proprio_dim},
                                   where="data normalisation stats")

    def _fast_reader(self, src: Source, ds, delta: dict[str, list[float]], log) -> Any:
        """A :class:`~wamkit.runtime.data.frames.FastWindows` of ``ds`` (``data.frame_cache``), or None."""
        from wamkit.runtime.data import frames

        mode = self.cfg.frame_cache
        if mode == "never" or not ds.meta.video_keys or self.depth_keys:  # depth decodes otherwise: LeRobot's path
            return None
        videos = [k for k in delta if k in ds.meta.video_keys]
        if mode == "auto" and frames.decoded_bytes(ds, videos) > frames.AUTO_LIMIT_BYTES:
            return None
        numeric = [k for k, f in ds.meta.features.items() if f["dtype"] in frames.NUMERIC
                   and k not in ("index", "episode_index", "frame_index", "task_index", "timestamp")]
        if any(k not in videos and k not in numeric for k in delta):  # e.g. an image (not video) camera
            return None
        table = frames.TableColumns(ds, numeric)
        if not table.contiguous:
            return None
        from lerobot.datasets.feature_utils import get_delta_indices

        from wamkit.runtime.data.fingerprint import dataset_fingerprint
        from wamkit.runtime.progress import PhaseProgress
        from wamkit.core.cache import cache_root

        dataset_id = dataset_fingerprint(src.root)
        root = cache_root() / "frames"
        stores = {}
        say = log or (lambda m: None)
        with PhaseProgress(f"decode {src.repo_id}", len(ds) * len(videos), unit="frame", log=log,
                           show=log is not None) as bar:
            for key in videos:
                try:
                    stores[key] = frames.FrameStore.open_or_build(ds, key, dataset_id, root, bar.update)
                except frames.FrameDecodeError as exc:
                    raise DatasetError(f"dataset {src.repo_id!r} at {src.root}: {exc}") from exc
                except frames.NotContiguous:
                    return None
                except OSError as exc:  # a full or read-only disk: slower reads, nothing lost
                    say(f"data.frame_cache: cannot write {root} ({exc.strerror or exc}); reading {src.repo_id} "
                        f"through LeRobotDataset")
                    return None
        return frames.FastWindows(table, stores, get_delta_indices(delta, ds.fps))

    def _validate(self, src: Source, ds) -> None:
        feats = ds.meta.features
        where = f"dataset {src.repo_id!r} at {src.root}"
        for key in self.image_keys:
            if key not in feats:
                have = sorted(k for k in feats if k.startswith("observation.images."))
                raise DatasetError(f"{where}: no camera {key!r} (data.cameras; the dataset has: {', '.join(have)})")
        if self.cfg.depth:
            for c in self.cameras:
                if f"observation.depth.{c}" not in feats:
                    raise DatasetError(f"{where}: data.depth is set but there is no 'observation.depth.{c}' "
                                       f"(build the demo with depth, or turn data.depth off)")
        for key, want, field in ((self.cfg.action_key, self.cfg.action_dim, "data.action_dim"),
                                 (self.cfg.state_key, self.cfg.proprio_dim, "data.proprio_dim")):
            if key not in feats:
                raise DatasetError(f"{where}: no feature {key!r}")
            got = tuple(feats[key]["shape"])
            if got != (want,):
                raise DatasetError(f"{where}: {key!r} has shape {got}, expected ({want},) ({field})")

    def compute_normalizer(self) -> Normalizer:
        """Exact statistics of actions and state over every frame of every dataset."""
        from wamkit.runtime.data.frames import column

        stats = {}
        for key in (self.cfg.action_key, self.cfg.state_key):
            cols = [column(d.hf_dataset.data, key) for d in self.datasets]
            stats[key] = compute_stats(cols)
        return Normalizer(stats, self.cfg.normalization)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def window_episodes(self) -> np.ndarray:
        """``[N]`` a global episode id of every window (dataset ``d``'s episodes offset by ``d·10⁶``),
        read from the tables without decoding any video."""
        from wamkit.runtime.data.frames import column

        return np.concatenate([column(ds.hf_dataset.data, "episode_index").astype(np.int64)
                               + d * 1_000_000 for d, ds in enumerate(self.datasets)])

    def window_ids(self) -> list[tuple[int, int, int]]:
        """``(dataset, episode_index, frame_index)`` of every window, in index order, read from the
        tables without decoding any video."""
        from wamkit.runtime.data.frames import column

        return [(d, int(e), int(f)) for d, ds in enumerate(self.datasets)
                for e, f in zip(column(ds.hf_dataset.data, "episode_index"), column(ds.hf_dataset.data, "frame_index"))]

    def locate(self, index: int) -> tuple[int, int]:
        if not 0 <= index < len(self):
            raise IndexError(f"window {index} out of range [0, {len(self)})")
        d = int(np.searchsorted(self.offsets, index, side="right") - 1)
        return d, index - int(self.offsets[d])

    def _side_by_side(self, item: dict, keys: list[str], mode: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Frames ``[ch, n, H, C·W]`` of ``keys`` resized and laid side by side, and their pads."""
        video = side_by_side([item[key].float() for key in keys], self.cfg.image_size, mode, self.cfg.resize)
        return video, torch.stack([item[f"{key}_is_pad"] for key in keys]).any(0)

    def _frames(self, item: dict) -> tuple[torch.Tensor, torch.Tensor]:
        video, pad = self._side_by_side(item, self.image_keys, "rgb")
        return to_model_range(video), pad

    def __getitem__(self, index: int) -> dict[str, Any]:
        d, local = self.locate(index)
        item = self._read(d, local)
        video, video_pad = self._frames(item)
        state = item[self.cfg.state_key]
        if self.cfg.state_key in self.columns:  # read at several offsets: the current frame's
            state = state[self.columns[self.cfg.state_key].index(0)]
        state = state[0] if state.ndim == 2 else state
        task = item.get("task", "")
        extra = {}
        if self.depth_keys:  # LeRobot decodes depth video to millimetres
            extra["depth"] = self._side_by_side(item, self.depth_keys, "depth")[0] / 1000.0
        for name, p in self.producers.items():
            extra.update(self._produce(name, p, item))
        return {
            **extra,
            "video": video, "video_is_pad": video_pad,
            "actions": self.normalizer.normalize(self.cfg.action_key, item[self.cfg.action_key].float()),
            "actions_is_pad": item[f"{self.cfg.action_key}_is_pad"],
            "proprio": self.normalizer.normalize(self.cfg.state_key, state.float()),
            "task": task, "prompt": self.cfg.prompt_template.format(task=task),
            "dataset_index": d, "episode_index": int(item["episode_index"]), "frame_index": int(item["frame_index"]),
        }

    def _read(self, d: int, local: int) -> dict[str, Any]:
        """Row ``local`` of dataset ``d`` with its windows decoded; a failure names the episode,
        the frame and the video files it reads."""
        ds = self.datasets[d]
        try:
            return self.fast[d][local] if self.fast[d] is not None else ds[local]
        except Exception as exc:
            src = self.sources[d]
            try:
                row = ds.hf_dataset[local]
                ep, frame = int(row["episode_index"]), int(row["frame_index"])
                files = ", ".join(str(ds.meta.get_video_file_path(ep, k)) for k in _broken_videos(ds, row))
                what = f"episode {ep} frame {frame} (videos {files})"
            except Exception:  # the table itself is what failed
                what = f"row {local}"
            first = (str(exc).strip().splitlines() or [""])[0]
            raise DatasetError(f"dataset {src.repo_id!r} at {src.root}: {what} cannot be read "
                               f"({type(exc).__name__}: {first})") from exc

    def _produce(self, name: str, p: Any, item: dict) -> dict[str, torch.Tensor]:
        window = {}
        for key, offsets in p.columns().items():
            idx = [self.columns[key].index(o) for o in offsets]  # LeRobot stacks every delta column: [n, ...]
            window[key] = item[key][idx]
            window[f"{key}_is_pad"] = item[f"{key}_is_pad"][idx]
        return check_produced(name, p, p.produce(window, self.normalizer.normalize))

    def tasks(self) -> list[str]:
        """Every task string of every dataset."""
        out: list[str] = []
        for ds in self.datasets:
            out += [t for t in ds.meta.tasks.index if t not in out]
        return out


def check_produced(name: str, producer: Any, out: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``out`` of field producer ``data.fields.<name>`` when it is exactly its declared fields."""
    want = producer.fields()
    if set(out) != set(want) or any(tuple(out[k].shape) != tuple(want[k]) for k in want):
        got = {k: tuple(v.shape) for k, v in out.items()}
        raise DatasetError(f"data.fields.{name} ({producer.name}): produced {got}, declared {dict(want)}")
    dtypes = producer.dtypes()
    bad = {k: (str(out[k].dtype), str(dtypes[k])) for k in want if out[k].dtype != dtypes[k]}
    if bad:
        raise DatasetError(f"data.fields.{name} ({producer.name}): produced " + ", ".join(
            f"{k} as {got}, declared {d}" for k, (got, d) in bad.items()))
    return out


def _broken_videos(ds: Any, row: dict[str, Any]) -> list[str]:
    """The cameras whose video cannot be decoded at ``row``'s frame (each tried alone), or every
    camera when none fails alone (the failure lies elsewhere)."""
    from lerobot.datasets.video_utils import decode_video_frames

    from wamkit.runtime.data.frames import _backend

    ep, keys, broken = int(row["episode_index"]), list(ds.meta.video_keys), []
    for key in keys:
        start = float(ds.meta.episodes[ep][f"videos/{key}/from_timestamp"])
        try:
            decode_video_frames(ds.root / ds.meta.get_video_file_path(ep, key), [start + float(row["timestamp"])],
                                ds.tolerance_s, _backend(ds), return_uint8=True)
        except Exception:  # noqa: BLE001 — what is probed is whether it fails
            broken.append(key)
    return broken or keys
