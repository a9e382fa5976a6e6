"""Weights in and out: strict safetensors loading, Wan2.2 DiT and Fast-WAM imports, and
the action-expert initialisation from the video expert.

Every loader first checks the complete key set and every shape against the model and
reports *all* problems by name (:class:`CheckpointError`) before a single weight changes.

Key layouts understood by :func:`convert_fastwam_state_dict` (prefixes ``model.``,
``mot.``, ``dit.`` are stripped):

* official Fast-WAM release: ``mixtures.<video|action>.blocks.<i>.<rest>``;
* lerobot ``fastwam`` policy: ``layers.<i>.blocks.<video|action>.<rest>``;
* both: ``mixtures.<video|action>.<rest>`` and ``proprio_encoder.<rest>``.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Iterable, Mapping

import torch
import torch.nn.functional as F
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from wamkit.core.errors import CheckpointError

# --------------------------------------------------------------------------- files


def safetensors_files(path: str | os.PathLike) -> list[Path]:
    """The ``.safetensors`` shards of ``path`` (a file, or a folder with or without an index)."""
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise CheckpointError(f"{p}: no such file or folder")
    index = sorted(p.glob("*.safetensors.index.json"))
    if index:
        shards = sorted(set(json.loads(index[0].read_text())["weight_map"].values()))
        return [p / s for s in shards]
    if (p / "model.safetensors").is_file():  # a lerobot / transformers folder: its processors' states lie beside
        return [p / "model.safetensors"]
    files = sorted(f for f in p.glob("*.safetensors") if "processor" not in f.name)
    if not files:
        raise CheckpointError(f"{p}: no .safetensors weight files")
    return files


def read_shapes(files: Iterable[Path]) -> dict[str, tuple[tuple[int, ...], Path]]:
    """Key → (shape, file) from the headers only (no tensor is read)."""
    out: dict[str, tuple[tuple[int, ...], Path]] = {}
    for f in files:
        try:
            with safe_open(str(f), framework="pt") as h:
                for k in h.keys():
                    out[k] = (tuple(h.get_slice(k).get_shape()), f)
        except Exception as exc:  # corrupt header, truncated file...
            raise CheckpointError(f"{f}: not a readable safetensors file ({exc})") from exc
    return out


def read_tensors(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Every tensor of one safetensors file; a damaged or truncated file is a
    :class:`CheckpointError` that names it."""
    from safetensors.torch import load_file

    try:
        return load_file(str(path))
    except Exception as exc:
        raise CheckpointError(f"{path}: not a readable safetensors file ({type(exc).__name__}: {exc})") from None


def read_torch_weights(path: str | os.PathLike) -> Any:
    """A torch-pickled weights file, loaded with ``weights_only=True`` (tensors and plain
    containers only); a damaged file, or one that needs arbitrary unpickling, is a
    :class:`CheckpointError` that names it (never advice to load it unsafely)."""
    try:
        return torch.load(str(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such file") from None
    except Exception as exc:
        import pickle

        why = ("holds objects other than tensors, which wamkit does not unpickle"
               if isinstance(exc, pickle.UnpicklingError) and "Weights only load failed" in str(exc)
               else f"damaged or not a torch weights file ({type(exc).__name__}: "
                    f"{(str(exc).strip().splitlines() or [''])[0].split('. ')[0]})")
        raise CheckpointError(f"{path}: {why}") from None


def check_keys(expected: Mapping[str, torch.Tensor], found: Mapping[str, tuple[int, ...]], where: str,
               rename: Mapping[str, str] | None = None) -> None:
    """Raise :class:`CheckpointError` listing missing, unexpected and mis-shaped keys."""
    rename = rename or {}
    problems = []
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    bad = sorted(k for k in set(expected) & set(found) if tuple(expected[k].shape) != tuple(found[k]))
    show = lambda k: rename.get(k, k)  # noqa: E731
    if missing:
        problems.append(f"missing {len(missing)} key(s): " + ", ".join(map(show, missing[:20]))
                        + (" ..." if len(missing) > 20 else ""))
    if unexpected:
        problems.append(f"unexpected {len(unexpected)} key(s): " + ", ".join(map(show, unexpected[:20]))
                        + (" ..." if len(unexpected) > 20 else ""))
    for k in bad[:20]:
        problems.append(f"shape of {show(k)}: checkpoint {tuple(found[k])}, model {tuple(expected[k].shape)}")
    if problems:
        hint = size_hint(found) if bad or missing else ""
        raise CheckpointError(f"{where} does not match the model:\n  " + "\n  ".join(problems) + hint)


def size_hint(found: Mapping[str, tuple[int, ...]]) -> str:
    """What the checkpoint's experts are (width, depth) and the size profile that builds them,
    from the shapes of its attention projections; empty when it holds no backbone blocks."""
    from wamkit.core.config.dims import SIZES

    def expert(prefix: str) -> tuple[int, int] | None:
        blocks = {int(k.split(".")[2]) for k in found if k.startswith(f"{prefix}.blocks.") and k.split(".")[2].isdigit()}
        q = found.get(f"{prefix}.blocks.0.self_attn.q.weight")
        return (int(q[1]), max(blocks) + 1) if q and blocks else None  # q: [heads·head_dim, width]

    video, action = expert("backbone"), expert("action_expert")
    if video is None:
        return ""
    said = f"video expert {video[0]} wide x {video[1]} blocks" + (f", action expert {action[0]} wide" if action else "")
    match = [name for name, d in SIZES.items() if (d["hidden_dim"], d["num_layers"]) == video
             and (action is None or d["action_hidden_dim"] == action[0])]
    fix = (f"model.size={match[0]}" if match else f"model.dims.hidden_dim={video[0]}, model.dims.num_layers={video[1]}"
           + (f", model.dims.action_hidden_dim={action[0]}" if action else ""))
    return f"\n  the checkpoint holds a {said}: set {fix}"


def load_strict(module: nn.Module, path: str | os.PathLike,
                key_map: Mapping[str, str] | None = None) -> None:
    """Load safetensors weights into ``module``; all keys and shapes are checked first.

    ``key_map`` maps checkpoint keys to module keys (identity when omitted).
    """
    files = safetensors_files(path)
    shapes = read_shapes(files)
    key_map = key_map or {k: k for k in shapes}
    found = {key_map[k]: s for k, (s, _) in shapes.items() if k in key_map}
    unmapped = [k for k in shapes if k not in key_map]
    expected = module.state_dict()
    inverse = {v: k for k, v in key_map.items()}
    check_keys(expected, {**found, **{k: shapes[k][0] for k in unmapped}}, str(path), rename=inverse)
    tensors: dict[str, torch.Tensor] = {}
    for f in files:
        with safe_open(str(f), framework="pt") as h:
            for k in h.keys():
                tensors[key_map[k]] = h.get_tensor(k)
    with torch.no_grad():
        for k, v in module.state_dict().items():
            v.copy_(tensors[k].to(v.dtype))


def save_atomic(tensors: Mapping[str, torch.Tensor], path: str | os.PathLike,
                metadata: Mapping[str, str] | None = None) -> None:
    """Write a safetensors file through a temp file + rename (never a half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        try:
            save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, tmp,
                      metadata=dict(metadata or {}))
        except Exception as exc:  # safetensors reports a failed write as its own error type
            io = re.search(r"I/O error: (.*) \(os error (\d+)\)", str(exc))
            if io is None:
                raise
            raise OSError(int(io[2]), io[1], str(path)) from exc
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# --------------------------------------------------------------------------- Fast-WAM


_EXPERT = {"video": "backbone", "action": "action_expert"}
_PREFIXES = ("model.", "mot.", "dit.")
_LEGACY = re.compile(r"^mixtures\.(video|action)\.blocks\.(\d+)\.(.+)$")
_LEROBOT = re.compile(r"^layers\.(\d+)\.blocks\.(video|action)\.(.+)$")
_MIXTURE = re.compile(r"^mixtures\.(video|action)\.(.+)$")


def _strip_prefixes(key: str) -> str:
    """``key`` without the wrapper prefixes (``model.``, ``mot.``, ``dit.``) in any order."""
    changed = True
    while changed:
        changed = False
        for p in _PREFIXES:
            if key.startswith(p):
                key, changed = key[len(p):], True
    return key


def fastwam_key(key: str) -> str | None:
    """wamkit key of a Fast-WAM checkpoint key (None when it is not a model weight)."""
    key = _strip_prefixes(key)
    if key.startswith("proprio_encoder."):
        return key
    if m := _LEGACY.match(key):
        return f"{_EXPERT[m[1]]}.blocks.{m[2]}.{m[3]}"
    if m := _LEROBOT.match(key):
        return f"{_EXPERT[m[2]]}.blocks.{m[1]}.{m[3]}"
    if m := _MIXTURE.match(key):
        return f"{_EXPERT[m[1]]}.{m[2]}"
    return None


def convert_fastwam_state_dict(sd: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename a Fast-WAM state dict (either layout) to wamkit keys; unknown keys are an error."""
    out, unknown = {}, []
    for k, v in sd.items():
        new = fastwam_key(k)
        (unknown.append(k) if new is None else out.__setitem__(new, v))
    if unknown:
        raise CheckpointError(f"keys of no known Fast-WAM layout: {', '.join(unknown[:20])}")
    return out


def _fastwam_key_map(path: str | os.PathLike) -> dict[str, str | None]:
    """Checkpoint key → wamkit key (None: no known layout), from the safetensors headers of ``path``."""
    return {k: fastwam_key(k) for k in read_shapes(safetensors_files(path))}


def _all_known(path: str | os.PathLike, key_map: dict[str, str | None]) -> dict[str, str | None]:
    """``key_map``, or ``CheckpointError`` naming the keys of no known Fast-WAM layout."""
    unknown = [k for k, v in key_map.items() if v is None]
    if unknown:
        raise CheckpointError(f"{path}: keys of no known Fast-WAM layout: {', '.join(unknown[:20])}")
    return key_map


def fastwam_layout(path: str | os.PathLike) -> str | None:
    """What ``path`` is, from its safetensors headers alone: None when it is no Fast-WAM
    checkpoint (a file or shard folder whose every key maps to wamkit, :func:`fastwam_key`);
    ``CheckpointError`` naming the keys when some map and others do not."""
    p = Path(path).expanduser()
    if p.is_dir() and not any(p.glob("*.safetensors")):
        return None
    if not (p.is_dir() or p.suffix == ".safetensors"):
        return None
    key_map = _fastwam_key_map(p)
    if not any(key_map.values()):
        return None
    _all_known(p, key_map)  # some keys map: every one must
    return "lerobot" if any(_LEROBOT.match(_strip_prefixes(k)) for k in key_map) else "official"


def import_fastwam(model: nn.Module, path: str | os.PathLike) -> None:
    """Load a Fast-WAM checkpoint (official or lerobot layout, safetensors) into a
    :class:`wamkit.runtime.wam.WorldActionModel`, strictly."""
    key_map = _all_known(path, _fastwam_key_map(path))
    expected = {k for k in model.state_dict() if k.split(".")[0] in ("backbone", "action_expert", "proprio_encoder")}
    sub = _Subset(model, expected)
    load_strict(sub, path, key_map=key_map)


class _Subset(nn.Module):
    """A view of some of ``model``'s state-dict entries, for strict partial loads."""

    def __init__(self, model: nn.Module, keys: set[str]) -> None:
        super().__init__()
        object.__setattr__(self, "_sd", {k: v for k, v in model.state_dict().items() if k in keys})

    def state_dict(self, *a, **kw):  # type: ignore[override]
        return self._sd


# --------------------------------------------------------------------------- action expert init


def resize_linear(t: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """Resize each mismatched dimension in turn by 1-D linear interpolation (align_corners)."""
    out = t.double()
    for dim, size in enumerate(shape):
        if out.shape[dim] == size:
            continue
        moved = out.movedim(dim, -1)
        flat = moved.reshape(-1, 1, moved.shape[-1])
        flat = F.interpolate(flat, size=size, mode="linear", align_corners=True)
        out = flat.reshape(*moved.shape[:-1], size).movedim(-1, dim)
    return out


def init_action_expert_from_backbone(action_expert: nn.Module, backbone_state: Mapping[str, torch.Tensor],
                                     skip_prefixes: tuple[str, ...] = ("action_encoder.", "head."),
                                     alpha_scaling: bool = True) -> list[str]:
    """Initialise the action expert from same-named video-expert tensors (method-notes C.4).

    Each mismatched dimension is linearly interpolated; when the last (input) dimension
    shrank and the tensor has ≥ 2 dims, it is multiplied by ``sqrt(d_src / d_tgt)`` to keep
    a Linear's output variance. Returns the keys that were initialised.
    """
    target = action_expert.state_dict()
    missing = [k for k in target if not k.startswith(skip_prefixes) and k not in backbone_state]
    if missing:
        raise CheckpointError(f"video expert lacks action-expert keys: {', '.join(missing[:20])}")
    done = []
    with torch.no_grad():
        for k, v in target.items():
            if k.startswith(skip_prefixes):
                continue
            src = backbone_state[k]
            if src.ndim != v.ndim:
                raise CheckpointError(f"{k}: video expert has {src.ndim} dims, action expert {v.ndim}")
            new = resize_linear(src, tuple(v.shape))
            if alpha_scaling and v.ndim >= 2 and src.shape[-1] != v.shape[-1]:
                new = new * math.sqrt(src.shape[-1] / v.shape[-1])
            v.copy_(new.to(v.dtype))
            done.append(k)
    return done
