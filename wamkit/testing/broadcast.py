"""Catching silent broadcasting: which elementwise op stretched a prediction to a larger shape
(what ``check_target_no_broadcast`` runs a target's loss under)."""

from __future__ import annotations

import torch
from torch.overrides import TorchFunctionMode

_ELEMENTWISE = {"add", "sub", "mul", "div", "rsub", "true_divide", "__add__", "__radd__", "__sub__", "__rsub__",
                "__mul__", "__rmul__", "__truediv__", "__rtruediv__", "pow", "__pow__", "mse_loss", "l1_loss",
                "smooth_l1_loss", "huber_loss", "binary_cross_entropy", "binary_cross_entropy_with_logits",
                "where", "lerp", "maximum", "minimum"}


class Broadcasts(TorchFunctionMode):
    """Records the first elementwise op that stretches a tensor derived from the prediction to more
    elements than it has (a ``[B, 1, D]`` prediction silently compared with a ``[B, H, D]`` target)."""

    def __init__(self, prediction: torch.Tensor) -> None:
        super().__init__()
        self.numel = {id(prediction): prediction.numel()}
        self.keep = [prediction]  # ids stay unique while the tensors live
        self.found: str | None = None

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        inputs = [a for a in (*args, *kwargs.values()) if isinstance(a, torch.Tensor)]
        derived = [a for a in inputs if id(a) in self.numel]
        if derived and isinstance(out, torch.Tensor):
            n = max(self.numel[id(a)] for a in derived)
            name = getattr(func, "__name__", str(func))
            if self.found is None and name in _ELEMENTWISE and out.numel() > n:
                shapes = " and ".join(str(tuple(a.shape)) for a in inputs)
                self.found = f"{name}({shapes}) stretches the prediction to {tuple(out.shape)}"
            self.numel[id(out)] = max(n, out.numel()) if name in _ELEMENTWISE else out.numel()
            self.keep.append(out)
        return out
