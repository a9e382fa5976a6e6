"""Fitting latent codecs on the training data, content-addressed in the cache.

A :class:`~wamkit.core.interfaces.FittedCodec` (``conv-vae``) is trained on the dataset's
own windows the first time a config needs it with ``weights: null``. Its weights are keyed
by the **content** of the datasets (:func:`dataset_fingerprint`), the data geometry
(cameras, image size, window) and the codec config, so a regenerated dataset or a changed
recipe never reuses stale weights, and every later run with the same inputs loads them.

    config = ensure_codec(config, dataset, log)      # weights filled in, fitted if needed
    wamkit codec train --preset mt-wam               # the same, explicitly, with a report
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from wamkit.core.cache import TensorCache, fingerprint
from wamkit.core.interfaces import FittedCodec
from wamkit.core.io import write_text_atomic
from wamkit.core.progress import Progress
from wamkit.core.registry import registry
from wamkit.runtime.data.fingerprint import dataset_fingerprint

FIT_VERSION = 1


def window_indices(dataset: Any, fit: Any) -> tuple[list[int], list[int]]:
    """Indices of ``fit.windows`` training windows spread evenly over the episodes that are not
    held out, and of up to 64 windows of the held-out episodes (every ``fit.holdout_every``-th)."""
    episodes = dataset.window_episodes()                                    # [N] episode of each window
    uniq = np.unique(episodes)
    held = set(uniq[fit.holdout_every - 1::fit.holdout_every].tolist()) if len(uniq) >= fit.holdout_every else set()
    is_held = np.isin(episodes, list(held))
    train_idx, hold_idx = np.flatnonzero(~is_held), np.flatnonzero(is_held)

    def spread(idx: np.ndarray, k: int) -> list[int]:
        if len(idx) <= k:
            return idx.tolist()
        return idx[np.linspace(0, len(idx) - 1, k).round().astype(int)].tolist()

    return spread(train_idx, fit.windows), spread(hold_idx, 64)


def collect_windows(dataset: Any, fit: Any, progress: Progress | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The windows of :func:`window_indices` as ``[N, 3, T, H, W]`` (training, held out);
    ``progress`` is told of each window read."""
    progress = progress or Progress()

    def load(idx: list[int]) -> torch.Tensor:
        if not idx:
            return torch.zeros(0)
        out = []
        for i in idx:
            out.append(dataset[i]["video"])
            progress.update(1)
        return torch.stack(out)

    train, held = window_indices(dataset, fit)
    return load(train), load(held)


def ensure_codec(config: Any, dataset: Any, log: Callable[[str], None] = print) -> Any:
    """``config`` with ``model.latent_codec.weights`` filled in when its codec fits on data
    and names no weights: the cached fit for this data and recipe, fitted now on a miss."""
    path, _ = fitted_codec(config, dataset, log)
    if path is None:
        return config
    data = config.model_dump(mode="json")
    data["model"]["latent_codec"]["weights"] = str(path)
    return type(config).model_validate(data)


def fitted_codec(config: Any, dataset: Any, log: Callable[[str], None] = print,
                 force: bool = False) -> tuple[Path | None, dict[str, Any]]:
    """``(weights path, fit report)`` of the config's data-fitted codec (None when the codec
    does not fit on data or already names its weights)."""
    lc = config.model.latent_codec
    cls = registry().get("latent_codec", lc.type)
    if not issubclass(cls, FittedCodec) or lc.weights is not None:
        return None, {}
    from wamkit.runtime.data.windows import resize_key
    from wamkit.runtime.train.pipeline import cache_root

    d = config.data
    inputs = {"datasets": [dataset_fingerprint(s.root) for s in dataset.sources], "cameras": list(d.cameras),
              "image_size": list(d.image_size), **resize_key(d, [s.root for s in dataset.sources]), "num_frames": d.num_frames, "video_stride": d.video_stride}
    cache = TensorCache(cache_root() / "codecs", fingerprint(lc.type, lc.model_dump(mode="json", exclude={"weights"}),
                                                             version=FIT_VERSION))
    path, report_path = cache.path(inputs), cache.path(inputs).with_suffix(".json")
    if not force and cache.read(inputs) is not None:
        report = json.loads(report_path.read_text()) if report_path.is_file() else {}
        log(f"latent codec {lc.type!r}: fitted weights from the cache ({path})")
        return path, report
    log(f"latent codec {lc.type!r}: fitting on the training data ({lc.fit.steps} steps; cached afterwards)")
    from wamkit.runtime.progress import PhaseProgress

    with PhaseProgress("codec windows", sum(map(len, window_indices(dataset, lc.fit))), unit="window", log=log) as bar:
        train, held = collect_windows(dataset, lc.fit, bar)
    with PhaseProgress("codec fit", lc.fit.steps, log=log) as bar:
        codec, report = cls.fit(lc, train, log, held, progress=bar)
    state = {k: v.detach().cpu().contiguous() for k, v in codec.state_dict().items()}
    cache.write(inputs, state)
    write_text_atomic(report_path, json.dumps(report, indent=1))
    held_txt = f", held-out PSNR {report['psnr_holdout']:.2f} dB" if "psnr_holdout" in report else ""
    log(f"latent codec {lc.type!r}: fitted in {report['fit_seconds']:.0f} s, train PSNR {report['psnr_train']:.2f} dB"
        f"{held_txt} → {path}")
    return path, report
