"""Latent codecs: frozen maps between pixels ``[B, 3, T, H, W]`` in [-1, 1] and latents
``[B, C, 1 + (T - 1) // tf, H / s, W / s]``.

* ``space-to-depth`` (the CPU default): a lossless pixel rearrangement, no weights.
* ``wan22-vae``: the Wan2.2 VAE (48 channels, ×4 in time, ×16 in space) from a local
  diffusers folder, with Wan's per-channel latent normalisation.

Geometry: each codec declares its channels and factors as a function of its config
(:meth:`LatentCodec.declared`), which :func:`wamkit.core.plan.geometry` reads before any
weights exist; a built instance reports the same values.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch
from pydantic import Field

from wamkit.core.config.paths import LocalPath
from wamkit.core.interfaces import BuildContext, CodecGeometry, ComponentConfig, LatentCodec
from wamkit.core.io import missing_path, model_folder_problem

_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def _check_video(codec: LatentCodec, video: torch.Tensor) -> None:
    where = f"latent codec {codec.name!r}"
    if video.ndim != 5 or video.shape[1] != 3:
        raise ValueError(f"{where}: video must be [B, 3, T, H, W], got {tuple(video.shape)}")
    _, _, t, h, w = video.shape
    s, tf = codec.spatial_factor, codec.temporal_factor
    if h % s or w % s:
        raise ValueError(f"{where}: H x W = {h}x{w} is not divisible by the spatial factor {s}")
    if t < 1 or (t - 1) % tf:
        raise ValueError(f"{where}: T = {t} frames: need 1 + k*{tf} (the first frame alone, "
                         f"then whole groups of temporal_factor={tf})")


def _check_latents(codec: LatentCodec, latents: torch.Tensor) -> None:
    if latents.ndim != 5 or latents.shape[1] != codec.channels:
        raise ValueError(f"latent codec {codec.name!r}: latents must be [B, {codec.channels}, T', h, w], "
                         f"got {tuple(latents.shape)}")


# --------------------------------------------------------------------------- space-to-depth


class SpaceToDepth(LatentCodec):
    """Lossless space-to-depth rearrangement of pixels into latents (no weights, exact).

    Each latent frame gathers ``tf`` video frames and each latent pixel an ``s × s`` block,
    so ``C = 3 · tf · s²`` (768 at the defaults s = 8, tf = 4). The first frame is encoded
    alone, as in Wan's causal VAE: it is repeated ``tf`` times so that every latent frame
    has the same channel count; the following frames go in groups of ``tf``. Channel order
    is ``(rgb, frame in group, row in block, col in block)``. ``decode`` inverts exactly
    (bit-exact in float32 for ``scale`` 1 or a power of two); for the first latent frame it
    returns copy 0 of the ``tf`` repeats.

    Compression: none. It only moves pixels into channels (``3·T·H·W`` values become
    ``C·T'·h·w``, slightly more because of the repeated first frame). With the backbone's
    patch 1×2×2, one DiT token covers ``tf`` frames × ``2s × 2s`` pixels (4 frames × 16×16
    pixels at the defaults), against 4 frames × 32×32 pixels for the Wan2.2 VAE (s = 16).
    At 64×64 per camera with 2 cameras side by side (a 64×128 frame) that is a 8×16 latent
    grid, **32 tokens per latent frame** (4×8), where the Wan2.2 VAE gives 4×8 latents and 8
    tokens per frame; the input width of the patch embedding is ``C·4 = 3072`` (vs 192).

    """

    name = "space-to-depth"
    cache_latents = False  # a reshape: cheaper than reading a cache entry
    channels = 3 * 4 * 8 * 8
    spatial_factor = 8
    temporal_factor = 4

    class Config(ComponentConfig):
        type: Literal["space-to-depth"] = Field(
            default="space-to-depth", description="Lossless space-to-depth pixel rearrangement (no weights).")
        spatial_factor: int = Field(default=8, ge=1, le=64, description=(
            "s: each s×s pixel block becomes channels; latents are H/s × W/s."))
        temporal_factor: int = Field(default=4, ge=1, le=16, description=(
            "tf: frames per latent frame after the first, which is repeated tf times."))
        scale: float = Field(default=1.0, gt=0, description=(
            "Latents are the rearranged pixels multiplied by this (decode divides by it); pixels "
            "in [-1, 1] give latents in [-scale, scale]. Exact round trip for 1 or a power of two."))

    @classmethod
    def declared(cls, config: "SpaceToDepth.Config") -> CodecGeometry:
        s, tf = config.spatial_factor, config.temporal_factor
        return CodecGeometry(3 * tf * s * s, s, tf)

    def __init__(self, config: "SpaceToDepth.Config", ctx: BuildContext | None = None) -> None:
        super().__init__()
        self.config = config
        self.spatial_factor = config.spatial_factor
        self.temporal_factor = config.temporal_factor
        self.channels = 3 * config.temporal_factor * config.spatial_factor**2
        self.scale = float(config.scale)

    def encode(self, video: torch.Tensor) -> torch.Tensor:
        """``[B, 3, T, H, W]`` → ``[B, 3·tf·s², 1 + (T-1)/tf, H/s, W/s]``."""
        _check_video(self, video)
        b, _, t, h, w = video.shape
        s, tf = self.spatial_factor, self.temporal_factor
        n = 1 + (t - 1) // tf
        x = torch.cat([video[:, :, :1].expand(b, 3, tf, h, w), video[:, :, 1:]], dim=2)
        x = x.reshape(b, 3, n, tf, h // s, s, w // s, s)
        x = x.permute(0, 1, 3, 5, 7, 2, 4, 6).reshape(b, self.channels, n, h // s, w // s)
        return x * self.scale if self.scale != 1.0 else x.contiguous()

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """Exact inverse of :meth:`encode`: ``[B, C, T', h, w]`` → ``[B, 3, 1 + (T'-1)·tf, h·s, w·s]``."""
        _check_latents(self, latents)
        b, _, n, h, w = latents.shape
        s, tf = self.spatial_factor, self.temporal_factor
        x = latents / self.scale if self.scale != 1.0 else latents
        x = x.reshape(b, 3, tf, s, s, n, h, w).permute(0, 1, 5, 2, 6, 3, 7, 4)
        x = x.reshape(b, 3, n * tf, h * s, w * s)
        return torch.cat([x[:, :, :1], x[:, :, tf:]], dim=2).contiguous()


# --------------------------------------------------------------------------- Wan2.2 VAE


class Wan22VAE(LatentCodec):
    """The Wan2.2 VAE (diffusers ``AutoencoderKLWan``) from a local folder, frozen.

    ``encode`` takes the posterior mean and normalises it per channel as Wan does:
    ``(mu - latents_mean) / latents_std`` with the checkpoint config's statistics;
    ``decode`` undoes the normalisation and runs the decoder (output clamped to [-1, 1]).
    ``channels`` (``z_dim``), ``spatial_factor`` (``scale_factor_spatial``) and
    ``temporal_factor`` (``scale_factor_temporal``) come from the folder's ``config.json``
    (read without loading weights for the geometry; Wan2.2's 48 / 16 / 4 when it is absent).
    Latents are returned in float32 whatever the VAE's ``dtype``.
    """

    name = "wan22-vae"
    channels = 48
    spatial_factor = 16
    temporal_factor = 4

    class Config(ComponentConfig):
        type: Literal["wan22-vae"] = Field(default="wan22-vae", description="The Wan2.2 VAE (diffusers AutoencoderKLWan).")
        path: LocalPath = Field(description=(
            "Local folder of a diffusers AutoencoderKLWan (config.json + diffusion_pytorch_model.safetensors), "
            "e.g. the `vae/` folder of Wan2.2-TI2V-5B-Diffusers. Never downloaded."))
        dtype: Literal["float32", "bfloat16", "float16"] = Field(
            default="float32", description="Dtype of the VAE weights and its computation.")

    @classmethod
    def declared(cls, config: "Wan22VAE.Config") -> CodecGeometry:
        import inspect
        import json

        cfg_file = Path(config.path).expanduser() / "config.json"
        try:
            vc = json.loads(cfg_file.read_text())
        except (OSError, ValueError):  # a missing folder is reported by preflight / when the codec is built
            return CodecGeometry(cls.channels, cls.spatial_factor, cls.temporal_factor)
        from diffusers import AutoencoderKLWan  # keys a config.json leaves out take diffusers' defaults

        defaults = {k: p.default for k, p in inspect.signature(AutoencoderKLWan.__init__).parameters.items()}
        get = lambda k: int(vc.get(k, defaults[k]))  # noqa: E731
        return CodecGeometry(get("z_dim"), get("scale_factor_spatial"), get("scale_factor_temporal"))

    @classmethod
    def preflight(cls, config: "Wan22VAE.Config") -> list[str]:
        return missing_path("path", config.path)

    def __init__(self, config: "Wan22VAE.Config", ctx: BuildContext | None = None) -> None:
        super().__init__()
        from diffusers import AutoencoderKLWan

        self.config = config
        path = Path(config.path).expanduser()
        what = model_folder_problem(path)
        if what:
            raise FileNotFoundError(
                f"latent codec 'wan22-vae': `path` {str(path)!r} {what}; set it (model.latent_codec.path) "
                f"to a local diffusers AutoencoderKLWan folder (config.json + diffusion_pytorch_model.safetensors)")
        dtype = _DTYPES[config.dtype]
        self.vae = AutoencoderKLWan.from_pretrained(str(path), torch_dtype=dtype, local_files_only=True,
                                                    low_cpu_mem_usage=False)
        vc = self.vae.config
        self.channels = int(vc.z_dim)
        self.spatial_factor = int(vc.scale_factor_spatial)
        self.temporal_factor = int(vc.scale_factor_temporal)
        if len(vc.latents_mean) != self.channels or len(vc.latents_std) != self.channels:
            raise ValueError(f"latent codec 'wan22-vae': {path}/config.json has {len(vc.latents_mean)} latents_mean / "
                             f"{len(vc.latents_std)} latents_std entries for z_dim={self.channels}")
        shape = (1, self.channels, 1, 1, 1)
        self.register_buffer("latents_mean", torch.tensor(vc.latents_mean, dtype=torch.float32).view(shape),
                             persistent=False)
        self.register_buffer("latents_std", torch.tensor(vc.latents_std, dtype=torch.float32).view(shape),
                             persistent=False)
        self.vae_dtype = dtype
        if ctx is not None:
            self.to(ctx.device)
        self.freeze()

    @torch.no_grad()
    def encode(self, video: torch.Tensor) -> torch.Tensor:
        """``[B, 3, T, H, W]`` in [-1, 1] → normalised latents ``[B, z_dim, 1 + (T-1)/4, H/16, W/16]``."""
        _check_video(self, video)
        mu = self.vae.encode(video.to(self.vae_dtype)).latent_dist.mean.float()
        return (mu - self.latents_mean) / self.latents_std

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """Normalised latents → video ``[B, 3, 1 + (T'-1)·4, h·16, w·16]`` in [-1, 1] (float32)."""
        _check_latents(self, latents)
        z = latents.float() * self.latents_std + self.latents_mean
        return self.vae.decode(z.to(self.vae_dtype)).sample.float()

    @classmethod
    def contract_config(cls, workdir: Path) -> "Wan22VAE.Config":
        """A tiny random AutoencoderKLWan written under ``workdir`` (for the contract suite)."""
        from wamkit.components.tiny_checkpoints import write_tiny_wan_vae

        return cls.Config(path=str(write_tiny_wan_vae(Path(workdir) / "wan22-vae")))
