"""The CoTracker3 (offline) network and its checkpoint loading; the teacher is
:mod:`wamkit.components.teachers.cotracker`.

CoTracker3 (offline), the paper's point tracker, as the ``cotracker3`` motion teacher.

Karaev et al. 2024, "CoTracker3: Simpler and Better Point Tracking by Pseudo-Labelling Real
Videos". The network is written here (no installable package ships it beside wamkit's pins)
with the module and parameter names of the official ``CoTrackerThreeOffline``, so the
released ``scaled_offline.pth`` (facebook/cotracker3) loads strictly into
:class:`CoTracker3Offline`. Nothing is downloaded: the checkpoint is a local file.

The network (official sizes in brackets; ``s`` = stride 4, ``r`` = correlation radius 3,
``L`` = 4 pyramid levels, S = (2r+1)² = 49 neighbourhood points):

* ``fnet``: a CNN (7×7/2 stem, four stages of two residual blocks at strides 2, 4, 8, 16,
  instance norm without affine, each stage upsampled to H/s × W/s and fused by a 3×3 and a 1×1
  conv) giving ``[latent_dim]`` (128) features per pixel of the H/s × W/s map, L2-normalised per
  pixel, then average-pooled ×2 into L levels;
* per query point, the features of its (2r+1)² neighbourhood in frame 0 at every level
  (the "support"); per iteration and frame, the features of the neighbourhood around the
  current estimate; their S×S dot products (a 4-D correlation volume, unscaled) go through
  ``corr_mlp`` (2401 → ``corr_hidden`` 384 → ``corr_dim`` 256, exact GELU) per level;
* tokens per (point, frame): [visibility logit, confidence logit, L correlation embeddings,
  a 10-octave sin encoding of the forward and backward frame-to-frame displacement divided by
  the feature-map size] (2 + 1024 + 84 = 1110 dims) plus a sin/cos time embedding
  (``time_emb``, stored for ``window_len`` 60 frames and linearly resampled to T);
* ``updateformer``: ``depth`` (3) rounds of time attention over each track and space
  attention through ``virtual_tracks`` (64) learned tokens (virtual ← points cross-attention,
  virtual self-attention, points ← virtual cross-attention), ``hidden_size`` 384,
  ``num_heads`` 8, MLP ratio 4 with tanh-GELU; heads ``flow_head`` (Δx, Δy) and
  ``vis_conf_head`` (Δ visibility, Δ confidence logits);
* ``iterations`` (6 in the official predictor) refinements starting from the query position
  in every frame, zero logits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from wamkit.core.weights import CheckpointError, check_keys, read_tensors, read_torch_weights

POSENC_DEGREES = 10
"""Octaves of the displacement encoding (2⁰ … 2⁹), as the official model."""


# --------------------------------------------------------------------------- pure functions


def sample_points(fmap: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``fmap`` ``[N, C, H, W]`` at pixel points ``[N, M, 2]`` (x, y) → ``[N, M, C]``.

    Pixel centres sit at integers (x = 0 is the centre of column 0, x = W − 1 of the last one:
    ``align_corners=True``); a point outside the map takes the value at the nearest point of the
    border (``padding_mode="border"``), as CoTracker's ``bilinear_sampler``.
    """
    _, _, h, w = fmap.shape
    scale = points.new_tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)])
    grid = (points * scale - 1).unsqueeze(2).to(fmap.dtype)  # [N, M, 1, 2]
    out = F.grid_sample(fmap, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out[..., 0].transpose(1, 2)


def patch_offsets(radius: int) -> torch.Tensor:
    """``[(2r+1)², 2]`` (dx, dy) offsets of a (2r+1)×(2r+1) neighbourhood in CoTracker's order.

    Entry ``a·(2r+1) + b`` is ``(a − r, b − r)``: x varies along the *first* patch axis and y
    along the second (the transpose of an image patch). The checkpoint's ``corr_mlp`` was
    trained on this order.
    """
    d = torch.arange(-radius, radius + 1, dtype=torch.float32)
    dx, dy = torch.meshgrid(d, d, indexing="ij")
    return torch.stack([dx, dy], dim=-1).reshape(-1, 2)


def neighbourhood(fmap: torch.Tensor, centres: torch.Tensor, radius: int) -> torch.Tensor:
    """Features ``[N, M, S, C]`` of ``fmap`` ``[N, C, H, W]`` on the S = (2r+1)² points around
    each of the ``centres`` ``[N, M, 2]`` (pixels, :func:`patch_offsets` order)."""
    n, m = centres.shape[:2]
    off = patch_offsets(radius).to(centres)
    pts = (centres[:, :, None, :] + off).reshape(n, -1, 2)
    return sample_points(fmap, pts).reshape(n, m, off.shape[0], fmap.shape[1])


def correlation(feats: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
    """The 4-D correlation volume of CoTracker3, flattened: ``feats`` ``[B, T, N, S, C]`` (around
    the current estimates) and ``support`` ``[B, N, S, C]`` (around the queries in frame 0) →
    ``[B, T, N, S·S]`` with entry ``i·S + j`` = ⟨feats[..., i, :], support[..., j, :]⟩ (not scaled)."""
    return torch.matmul(feats, support[:, None].transpose(-1, -2)).flatten(-2)


def posenc(x: torch.Tensor, degrees: int = POSENC_DEGREES) -> torch.Tensor:
    """``[..., D]`` → ``[..., D·(1 + 2·degrees)]``: x, then sin(2^k·x_d) for k < degrees (index
    k·D + d), then the same with a quarter-period shift (cos), as the official ``posenc``."""
    scales = 2.0 ** torch.arange(degrees, dtype=x.dtype, device=x.device)
    xb = (x[..., None, :] * scales[:, None]).flatten(-2)
    return torch.cat([x, torch.sin(torch.cat([xb, xb + 0.5 * math.pi], dim=-1))], dim=-1)


def sincos_embedding(dim: int, positions: torch.Tensor) -> torch.Tensor:
    """``[M]`` positions → ``[M, dim]`` float32: sin(p·ω_i) for i < dim/2, then cos(p·ω_i),
    ω_i = 10000^(−2i/dim) (computed in float64)."""
    omega = 1.0 / 10000 ** (torch.arange(dim // 2, dtype=torch.float64) / (dim / 2.0))
    out = positions.double()[:, None] * omega
    return torch.cat([torch.sin(out), torch.cos(out)], dim=1).float()


def points_on_grid(size: int, extent: tuple[int, int]) -> torch.Tensor:
    """The official predictor's support grid: ``[size², 2]`` (x, y) points, row-major, evenly
    from a margin of W/64 to the opposite margin of an H×W image (one point: the centre)."""
    h, w = extent
    if size == 1:
        return torch.tensor([[w / 2, h / 2]])
    margin = w / 64
    ys = torch.linspace(margin, h - margin, size)
    xs = torch.linspace(margin, w - margin, size)
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xx, yy], dim=-1).reshape(-1, 2)


# --------------------------------------------------------------------------- the network


@dataclass(frozen=True)
class CoTracker3Dims:
    """Sizes of :class:`CoTracker3Offline`; the defaults are the official ``scaled_offline.pth``."""

    latent_dim: int = 128
    hidden_size: int = 384
    num_heads: int = 8
    depth: int = 3
    virtual_tracks: int = 64
    corr_hidden: int = 384
    corr_dim: int = 256
    window_len: int = 60
    stride: int = 4
    corr_radius: int = 3
    corr_levels: int = 4

    @property
    def input_dim(self) -> int:
        """Width of the update transformer's input tokens (1110 at the official sizes)."""
        return 2 + self.corr_levels * self.corr_dim + 4 * (1 + 2 * POSENC_DEGREES)


class _Mlp(nn.Module):
    """Linear ``fc1`` → GELU (tanh-approximated or exact) → Linear ``fc2``."""

    def __init__(self, dim_in: int, hidden: int, dim_out: int, tanh: bool) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim_in, hidden)
        self.act = nn.GELU(approximate="tanh" if tanh else "none")
        self.fc2 = nn.Linear(hidden, dim_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class _Attention(nn.Module):
    """Multi-head attention with ``to_q``, a fused ``to_kv`` and ``to_out``: ``[B, L, C]`` queries
    over ``[B, M, C]`` context (itself when None) → ``[B, L, C]``; head width C / heads."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.to_q = nn.Linear(dim, dim)
        self.to_kv = nn.Linear(dim, 2 * dim)
        self.to_out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        b, n, c = x.shape
        ctx = x if context is None else context
        split = lambda t: t.reshape(b, t.shape[1], self.heads, c // self.heads).transpose(1, 2)  # noqa: E731
        k, v = self.to_kv(ctx).chunk(2, dim=-1)
        out = F.scaled_dot_product_attention(split(self.to_q(x)), split(k), split(v))
        return self.to_out(out.transpose(1, 2).reshape(b, n, c))


class _AttnBlock(nn.Module):
    """Pre-norm self-attention block (LayerNorms without affine, eps 1e-6; MLP ratio 4)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = _Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = _Mlp(dim, 4 * dim, dim, tanh=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class _CrossAttnBlock(nn.Module):
    """Pre-norm cross-attention block; the context has its own affine LayerNorm (``norm_context``)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.norm_context = nn.LayerNorm(dim)
        self.cross_attn = _Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = _Mlp(dim, 4 * dim, dim, tanh=True)

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        x = x + self.cross_attn(self.norm1(x), self.norm_context(context))
        return x + self.mlp(self.norm2(x))


class _UpdateFormer(nn.Module):
    """Tokens ``[B, N, T, input_dim]`` → updates ``[B, N, T, 4]`` (Δx, Δy, Δvis, Δconf)."""

    def __init__(self, d: CoTracker3Dims) -> None:
        super().__init__()
        h = d.hidden_size
        self.input_transform = nn.Linear(d.input_dim, h)
        self.flow_head = nn.Linear(h, 2)
        self.vis_conf_head = nn.Linear(h, 2)
        self.virual_tracks = nn.Parameter(torch.randn(1, d.virtual_tracks, 1, h))  # sic: the checkpoint's name
        blocks = lambda cls: nn.ModuleList(cls(h, d.num_heads) for _ in range(d.depth))  # noqa: E731
        self.time_blocks = blocks(_AttnBlock)
        self.space_virtual_blocks = blocks(_AttnBlock)
        self.space_point2virtual_blocks = blocks(_CrossAttnBlock)
        self.space_virtual2point_blocks = blocks(_CrossAttnBlock)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.trunc_normal_(self.flow_head.weight, std=0.001)
        nn.init.trunc_normal_(self.vis_conf_head.weight, std=0.001)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        tokens = self.input_transform(x)
        b, n, t, c = tokens.shape
        tokens = torch.cat([tokens, self.virual_tracks.expand(b, -1, t, -1)], dim=1)
        for i in range(len(self.time_blocks)):
            tokens = self.time_blocks[i](tokens.reshape(-1, t, c)).reshape(b, -1, t, c)
            space = tokens.transpose(1, 2).reshape(b * t, -1, c)  # [(B T), N + V, C]
            points, virtual = space[:, :n], space[:, n:]
            virtual = self.space_virtual2point_blocks[i](virtual, points)
            virtual = self.space_virtual_blocks[i](virtual)
            points = self.space_point2virtual_blocks[i](points, virtual)
            tokens = torch.cat([points, virtual], dim=1).reshape(b, t, -1, c).transpose(1, 2)
        points = tokens[:, :n]
        return torch.cat([self.flow_head(points), self.vis_conf_head(points)], dim=-1)


class _ResidualBlock(nn.Module):
    """Two 3×3 convs with instance norm and ReLU, plus a 1×1 strided shortcut when ``stride`` > 1."""

    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1)
        self.norm1, self.norm2 = nn.InstanceNorm2d(c_out), nn.InstanceNorm2d(c_out)
        self.downsample = (None if stride == 1 else
                           nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride=stride), nn.InstanceNorm2d(c_out)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        return F.relu((x if self.downsample is None else self.downsample(x)) + y)


class _BasicEncoder(nn.Module):
    """Images ``[N, 3, H, W]`` in [−1, 1] → features ``[N, C, H/s, W/s]`` (C = ``latent_dim``)."""

    def __init__(self, c: int, stride: int) -> None:
        super().__init__()
        self.stride = stride
        self.conv1 = nn.Conv2d(3, c // 2, 7, stride=2, padding=3)
        self.norm1 = nn.InstanceNorm2d(c // 2)
        widths, strides, c_in = (c // 2, c // 4 * 3, c, c), (1, 2, 2, 2), c // 2
        for i, (w, s) in enumerate(zip(widths, strides)):
            setattr(self, f"layer{i + 1}", nn.Sequential(_ResidualBlock(c_in, w, s), _ResidualBlock(w, w, 1)))
            c_in = w
        self.conv2 = nn.Conv2d(sum(widths), 2 * c, 3, padding=1)
        self.norm2 = nn.InstanceNorm2d(2 * c)
        self.conv3 = nn.Conv2d(2 * c, c, 1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = (x.shape[-2] // self.stride, x.shape[-1] // self.stride)
        x = F.relu(self.norm1(self.conv1(x)))
        maps = []
        for layer in (self.layer1, self.layer2, self.layer3, self.layer4):
            x = layer(x)
            maps.append(F.interpolate(x, size, mode="bilinear", align_corners=True))
        return self.conv3(F.relu(self.norm2(self.conv2(torch.cat(maps, dim=1)))))


class CoTracker3Offline(nn.Module):
    """CoTracker3 offline network with the official parameter names (see the module doc).

    ``forward(video, queries, iters)``: ``video`` ``[B, T, 3, H, W]`` in [0, 1] (H, W multiples
    of the stride), ``queries`` ``[B, N, 2]`` (x, y) pixels in frame 0 → ``coords``
    ``[B, T, N, 2]`` pixels, ``vis`` and ``conf`` ``[B, T, N]`` probabilities (after the sigmoid).
    """

    def __init__(self, dims: CoTracker3Dims = CoTracker3Dims()) -> None:
        super().__init__()
        self.dims = d = dims
        self.fnet = _BasicEncoder(d.latent_dim, d.stride)
        self.updateformer = _UpdateFormer(d)
        s = (2 * d.corr_radius + 1) ** 2
        self.corr_mlp = _Mlp(s * s, d.corr_hidden, d.corr_dim, tanh=False)
        self.register_buffer("time_emb", sincos_embedding(d.input_dim, torch.arange(d.window_len))[None])

    def pyramid(self, video: torch.Tensor) -> list[torch.Tensor]:
        """``[B, T, 3, H, W]`` in [0, 1] → L levels ``[B, T, C, H/(s·2^l), W/(s·2^l)]`` of unit-norm features."""
        b, t = video.shape[:2]
        f = self.fnet(video.flatten(0, 1) * 2 - 1)
        f = f / torch.sqrt(torch.clamp(f.square().sum(1, keepdim=True), min=1e-12))
        levels = [f]
        for _ in range(self.dims.corr_levels - 1):
            levels.append(F.avg_pool2d(levels[-1], 2, stride=2))
        return [lv.reshape(b, t, *lv.shape[1:]) for lv in levels]

    def time_embedding(self, t: int) -> torch.Tensor:
        """``[1, t, input_dim]``: ``time_emb`` itself, or linearly resampled to t frames."""
        if t == self.time_emb.shape[1]:
            return self.time_emb
        return F.interpolate(self.time_emb.transpose(1, 2), size=t, mode="linear").transpose(1, 2)

    def forward(self, video: torch.Tensor, queries: torch.Tensor, iters: int = 6
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        d = self.dims
        b, t, _, h, w = video.shape
        if h % d.stride or w % d.stride:
            raise ValueError(f"CoTracker3: video {h}x{w} is not a multiple of the stride {d.stride}")
        r, n = d.corr_radius, queries.shape[1]
        levels = self.pyramid(video)
        q = queries.to(video.dtype) / d.stride  # feature-map pixels
        support = [neighbourhood(lv[:, 0], q / 2 ** i, r) for i, lv in enumerate(levels)]  # [B, N, S, C]
        coords = q[:, None].expand(b, t, n, 2)
        vis = video.new_zeros(b, t, n)
        conf = video.new_zeros(b, t, n)
        scale = video.new_tensor([w / d.stride, h / d.stride] * 2)
        temb = self.time_embedding(t)[:, None]  # [1, 1, T, D]
        for _ in range(iters):
            flat = coords.reshape(b * t, n, 2)
            corr = [self.corr_mlp(correlation(neighbourhood(lv.flatten(0, 1), flat / 2 ** i, r)
                                              .reshape(b, t, n, -1, lv.shape[2]), support[i]))
                    for i, lv in enumerate(levels)]
            fwd = F.pad(coords[:, :-1] - coords[:, 1:], (0, 0, 0, 0, 0, 1))
            bwd = F.pad(coords[:, 1:] - coords[:, :-1], (0, 0, 0, 0, 1, 0))
            motion = posenc(torch.cat([fwd, bwd], dim=-1) / scale)
            x = torch.cat([vis[..., None], conf[..., None], *corr, motion], dim=-1)  # [B, T, N, D]
            delta = self.updateformer(x.transpose(1, 2) + temb).transpose(1, 2)  # [B, T, N, 4]
            coords = coords + delta[..., :2]
            vis = vis + delta[..., 2]
            conf = conf + delta[..., 3]
        return coords * d.stride, torch.sigmoid(vis), torch.sigmoid(conf)


# --------------------------------------------------------------------------- checkpoints


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """A CoTracker3 state dict from a ``.safetensors`` file or a torch pickle (``torch.load``
    with ``weights_only=True``; a dict nested under ``"model"`` is unwrapped)."""
    path = Path(path)
    if path.suffix == ".safetensors":
        return read_tensors(path)
    obj = read_torch_weights(path)
    if isinstance(obj, Mapping) and isinstance(obj.get("model"), Mapping):
        obj = obj["model"]
    if not isinstance(obj, Mapping):
        raise CheckpointError(f"{path}: holds a {type(obj).__name__}, not a state dict")
    bad = [str(k) for k, v in obj.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(f"{path}: entries that are not tensors: {', '.join(bad[:20])}")
    return dict(obj)


def load_cotracker3(model: CoTracker3Offline, path: str | Path) -> None:
    """Load a checkpoint into ``model`` strictly: every missing, unexpected or mis-shaped key is
    named (:class:`~wamkit.core.weights.CheckpointError`) before any weight changes."""
    state = read_state_dict(path)
    check_keys(model.state_dict(), {k: tuple(v.shape) for k, v in state.items()}, f"CoTracker3 checkpoint {path}")
    model.load_state_dict(state, strict=True)


def checkpoint_problem(path: Path) -> str | None:
    """Why ``path`` is not a checkpoint file (``"does not exist"`` / ``"is a folder, not a file"``), or None."""
    if path.is_file():
        return None
    return "is a folder, not a checkpoint file" if path.is_dir() else "does not exist"
