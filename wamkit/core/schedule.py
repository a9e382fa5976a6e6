"""The learning-rate schedule every optimiser in wamkit uses (training, the codec fit): linear
warmup, then a half cosine down to a floor, as a ``torch.optim.lr_scheduler.LambdaLR`` factor."""

from __future__ import annotations

import math
from typing import Callable


def warmup_cosine(total: int, warmup: int, min_frac: float) -> Callable[[int], float]:
    """Factor of the peak lr at step ``step`` (0-based): ``(step + 1) / warmup`` for the first
    ``warmup`` steps, then ``min_frac + (1 − min_frac)·½(1 + cos(π·p))`` with ``p`` going 0 → 1 over
    the remaining steps (and held at ``min_frac`` after ``total``)."""
    def factor(step: int) -> float:
        if warmup and step < warmup:
            return (step + 1) / warmup
        progress = (step - warmup) / max(1, total - warmup)
        return min_frac + (1 - min_frac) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))

    return factor
