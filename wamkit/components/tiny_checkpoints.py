"""Tiny random checkpoints in the real on-disk layouts, for tests and the contract suite.

Nothing is downloaded: each writer builds a small random model with the same library
class as the real checkpoint and saves it with ``save_pretrained``, so the loaders see
the real file names and key layout (diffusers ``AutoencoderKLWan``: ``config.json`` +
``diffusion_pytorch_model.safetensors``; transformers ``UMT5EncoderModel``:
``config.json`` + ``model.safetensors`` + a fast tokenizer's ``tokenizer.json``; transformers
``Dinov2Model``: ``config.json`` + ``model.safetensors``).
A writer returns the folder; a folder already holding the checkpoint is reused.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

TINY_WAN_VAE = dict(
    base_dim=8, decoder_base_dim=12, dim_mult=[1, 2, 2, 2], num_res_blocks=1, attn_scales=[],
    temperal_downsample=[False, True, True], is_residual=True,
    in_channels=12, out_channels=12, patch_size=2,
    scale_factor_spatial=16, scale_factor_temporal=4,
)
"""Wan2.2's VAE layout (residual blocks, patch 2, ×16 spatial / ×4 temporal) at base width 8."""

TINY_VOCAB = ("push the puck open close drawer door pick place put a an to of on in and red blue green "
              "block button window robot arm move reach press lift").split()
"""Words of the tiny umT5 tokenizer (anything else is ``<unk>``)."""


def _done(path: Path, *files: str) -> bool:
    return all((path / f).is_file() for f in files)


def write_tiny_wan_vae(path: str | os.PathLike, z_dim: int = 48, seed: int = 0) -> Path:
    """A tiny random diffusers ``AutoencoderKLWan`` (Wan2.2 layout) with ``z_dim`` channels.

    Its ``latents_mean`` / ``latents_std`` are non-trivial (``0.1·i`` and ``1 + 0.05·i``) so
    that a missing normalisation shows in tests.
    """
    from diffusers import AutoencoderKLWan

    path = Path(path)
    if _done(path, "config.json", "diffusion_pytorch_model.safetensors"):
        return path
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        vae = AutoencoderKLWan(**TINY_WAN_VAE, z_dim=z_dim,
                               latents_mean=[round(0.1 * i - 1.0, 4) for i in range(z_dim)],
                               latents_std=[round(1.0 + 0.05 * i, 4) for i in range(z_dim)])
    vae.save_pretrained(str(path), safe_serialization=True)
    return path


def tiny_tokenizer(vocab: tuple[str, ...] | list[str] = TINY_VOCAB):
    """A word-level ``PreTrainedTokenizerFast`` with umT5's specials (``<pad>`` 0, ``</s>`` 1, ``<unk>`` 2);
    it lowercases, splits on whitespace/punctuation and appends ``</s>``."""
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, processors
    from transformers import PreTrainedTokenizerFast

    ids = {"<pad>": 0, "</s>": 1, "<unk>": 2}
    for w in vocab:
        ids.setdefault(w, len(ids))
    tok = Tokenizer(models.WordLevel(vocab=ids, unk_token="<unk>"))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.post_processor = processors.TemplateProcessing(single="$A </s>", special_tokens=[("</s>", 1)])
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="</s>", unk_token="<unk>")


def write_tiny_umt5(path: str | os.PathLike, d_model: int = 32, num_layers: int = 2, seed: int = 0) -> Path:
    """A tiny random transformers ``UMT5EncoderModel`` plus its tokenizer, in one folder."""
    from transformers import UMT5Config, UMT5EncoderModel

    path = Path(path)
    if _done(path, "config.json", "model.safetensors", "tokenizer.json"):
        return path
    tok = tiny_tokenizer()
    cfg = UMT5Config(vocab_size=64, d_model=d_model, d_kv=8, d_ff=2 * d_model, num_layers=num_layers,
                     num_heads=d_model // 8, relative_attention_num_buckets=8, relative_attention_max_distance=32,
                     pad_token_id=0, eos_token_id=1, decoder_start_token_id=0)
    assert len(tok) <= cfg.vocab_size
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = UMT5EncoderModel(cfg)
    model.save_pretrained(str(path))
    tok.save_pretrained(str(path))
    return path


def write_tiny_dinov2(path: str | os.PathLike, hidden_size: int = 32, num_layers: int = 2, patch_size: int = 14,
                      image_size: int = 56, seed: int = 0) -> Path:
    """A tiny random transformers ``Dinov2Model`` (``config.json`` + ``model.safetensors``).

    ``image_size`` (the position-embedding grid, 4×4 patches at the defaults) differs from
    the teacher's default 224 on purpose, as the real checkpoints' 518 does, so loading it
    exercises the position-embedding interpolation.
    """
    from transformers import Dinov2Config, Dinov2Model

    path = Path(path)
    if _done(path, "config.json", "model.safetensors"):
        return path
    cfg = Dinov2Config(hidden_size=hidden_size, num_hidden_layers=num_layers,
                       num_attention_heads=max(1, hidden_size // 16), mlp_ratio=2, patch_size=patch_size,
                       image_size=image_size, layerscale_value=0.5)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = Dinov2Model(cfg)
    model.save_pretrained(str(path))
    return path


TINY_COTRACKER3 = dict(latent_dim=16, hidden_size=32, num_heads=2, depth=1, virtual_tracks=4, corr_hidden=16,
                       corr_dim=8, window_len=8)
"""Sizes of the tiny CoTracker3 (the ``cotracker3`` teacher's size fields; official: 128, 384, 8, 3, 64,
384, 256, 60)."""


def write_tiny_cotracker3(path: str | os.PathLike, seed: int = 0, nested: bool = False, **sizes) -> Path:
    """A tiny random CoTracker3 offline checkpoint in the official key layout, as one **file**.

    ``path`` ending in ``.safetensors`` gives a safetensors file, anything else a torch pickle
    like ``scaled_offline.pth`` (``nested``: the state dict under ``"model"``, as training
    checkpoints hold it). ``sizes`` override :data:`TINY_COTRACKER3`. A file already there is
    reused.
    """
    from wamkit.components.teachers.cotracker_net import CoTracker3Dims, CoTracker3Offline
    from wamkit.core.weights import save_atomic

    path = Path(path)
    if path.is_file():
        return path
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = CoTracker3Offline(CoTracker3Dims(**{**TINY_COTRACKER3, **sizes}))
    state = {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}
    if path.suffix == ".safetensors":
        save_atomic(state, path)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        torch.save({"model": state} if nested else state, str(tmp))
        os.replace(tmp, path)
    return path
