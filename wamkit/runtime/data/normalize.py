"""Normalisation of actions and proprio state, with statistics that travel with the run.

* ``minmax``: ``[min, max] → [−1, 1]``; dimensions whose range is below 1e-4 map to 0
  (the midpoint), as the reference does;
* ``zscore``: ``(x − mean) / std`` (std below 1e-4 treated as 1).

Outputs are clamped to ±5. Statistics are computed once from the training episodes
(:func:`compute_stats`, exact, from the numeric parquet columns — no video is decoded),
written as JSON into the run directory and every checkpoint, and validated against the
model's dimensions when loaded (:meth:`Normalizer.check_dims`): a missing key or a width
that does not match is an error, never silently skipped.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np
import torch

EPS = 1e-4
CLAMP = 5.0


class StatsError(ValueError):
    """Normalisation statistics that are missing, malformed or of the wrong width."""


def compute_stats(columns: Iterable[np.ndarray]) -> dict[str, list[float]]:
    """Pooled min / max / mean / std over several ``[N, D]`` arrays (several datasets)."""
    arrays = [np.asarray(c, dtype=np.float64).reshape(len(c), -1) for c in columns]
    if not arrays or sum(len(a) for a in arrays) == 0:
        raise StatsError("no frames to compute statistics from")
    x = np.concatenate(arrays)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": int(len(x))}


class Normalizer:
    """Per-key affine normalisation; ``stats[key]`` holds min/max/mean/std lists."""

    def __init__(self, stats: Mapping[str, Mapping[str, list[float]]], mode: str = "minmax") -> None:
        if mode not in ("minmax", "zscore"):
            raise StatsError(f"unknown normalisation mode {mode!r} (allowed: minmax, zscore)")
        self.mode = mode
        self.stats = {k: {s: list(map(float, v[s])) if s != "count" else int(v[s]) for s in v} for k, v in stats.items()}
        self._affine: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        for key, st in self.stats.items():
            need = ("min", "max") if mode == "minmax" else ("mean", "std")
            missing = [n for n in need if n not in st]
            if missing:
                raise StatsError(f"statistics for {key!r} lack {', '.join(missing)} (needed by {mode})")
            if mode == "minmax":
                lo, hi = torch.tensor(st["min"]), torch.tensor(st["max"])
                rng = hi - lo
                flat = rng < EPS
                scale = torch.where(flat, torch.zeros_like(rng), 2.0 / rng.clamp_min(EPS))
                shift = torch.where(flat, torch.zeros_like(rng), -1.0 - lo * scale)
            else:
                mean, std = torch.tensor(st["mean"]), torch.tensor(st["std"])
                std = torch.where(std < EPS, torch.ones_like(std), std)
                scale, shift = 1.0 / std, -mean / std
            self._affine[key] = (scale.float(), shift.float())

    def dim(self, key: str) -> int:
        return len(self.stats[key]["min" if self.mode == "minmax" else "mean"])

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        scale, shift = self._get(key, x)
        return (x * scale + shift).clamp(-CLAMP, CLAMP)

    def unnormalize(self, key: str, y: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize` (flat dimensions return the recorded value)."""
        scale, shift = self._get(key, y)
        st = self.stats[key]
        flat_value = torch.tensor(st["min"] if self.mode == "minmax" else st["mean"], dtype=y.dtype, device=y.device)
        safe = torch.where(scale == 0, torch.ones_like(scale), scale)
        return torch.where(scale == 0, flat_value, (y - shift) / safe)

    def _get(self, key: str, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if key not in self._affine:
            raise StatsError(f"no normalisation statistics for {key!r} (have: {', '.join(self._affine) or 'none'})")
        scale, shift = self._affine[key]
        if x.shape[-1] != scale.shape[0]:
            raise StatsError(f"{key!r} has width {x.shape[-1]}, its statistics have {scale.shape[0]}")
        return scale.to(x.device, x.dtype), shift.to(x.device, x.dtype)

    def check_dims(self, dims: Mapping[str, int], where: str = "normalisation stats") -> None:
        """Every key of ``dims`` has statistics of that width."""
        for key, want in dims.items():
            if key not in self.stats:
                raise StatsError(f"{where}: no statistics for {key!r}")
            if self.dim(key) != want:
                raise StatsError(f"{where}: {key!r} statistics have width {self.dim(key)}, the model expects {want}")

    # -- persistence
    def to_json(self) -> str:
        return json.dumps({"mode": self.mode, "stats": self.stats}, indent=1, sort_keys=True)

    def save(self, path: str | Path) -> None:
        from wamkit.core.io import write_text_atomic

        write_text_atomic(Path(path), self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> "Normalizer":
        try:
            data = json.loads(Path(path).read_text())
            return cls(data["stats"], data["mode"])
        except FileNotFoundError:
            raise StatsError(f"{path}: normalisation statistics not found") from None
        except (KeyError, TypeError, json.JSONDecodeError) as exc:
            raise StatsError(f"{path}: malformed normalisation statistics ({exc!r})") from None
