"""lerobot's Fast-WAM port (``lerobot.policies.fastwam.wan``) at wamkit's dimensions: the
independent implementation that parity tests and benchmarks compare against."""

from __future__ import annotations

import torch


def lerobot_fastwam(dims, geometry, std: float | None = 0.05, seed: int = 0, wrap: bool = True):
    """``(video, action, mot)`` reference experts for ``dims`` / ``geometry``.

    With ``std``, every parameter is redrawn from N(0, std) (the reference zero-inits the
    video head, which would hide differences). ``wrap=False`` leaves the experts outside a
    MoT (``mot`` is None): building the MoT moves their blocks out of their state dicts."""
    from lerobot.policies.fastwam import wan

    torch.manual_seed(seed)
    video = wan.WanVideoDiT(hidden_dim=dims.hidden_dim, in_dim=geometry.latent_channels, ffn_dim=dims.ffn_dim,
                            out_dim=geometry.latent_channels, text_dim=dims.text_dim, freq_dim=dims.freq_dim,
                            eps=1e-6, patch_size=(1, 2, 2), num_heads=dims.num_heads, attn_head_dim=dims.head_dim,
                            num_layers=dims.num_layers, seperated_timestep=True, fuse_vae_embedding_in_latents=True,
                            video_attention_mask_mode="first_frame_causal")
    action = wan.ActionDiT(hidden_dim=dims.action_hidden_dim, action_dim=geometry.action_dim,
                           ffn_dim=dims.action_ffn_dim, text_dim=dims.text_dim, freq_dim=dims.freq_dim, eps=1e-6,
                           num_heads=dims.num_heads, attn_head_dim=dims.head_dim, num_layers=dims.num_layers)
    if std is not None:
        for p in [*video.parameters(), *action.parameters()]:
            torch.nn.init.normal_(p, std=std)
    mot = wan.MoT({"video": video, "action": action}, mot_checkpoint_mixed_attn=False) if wrap else None
    return video, action, mot


def joint_mask_rows(video, pre_video: dict, action_len: int) -> torch.Tensor:
    """uncond mask ``[Sv+Sa, Sv+Sa]`` for the reference's pre_dit output ``pre_video``."""
    sv, tpf = pre_video["tokens"].shape[1], pre_video["meta"]["tokens_per_frame"]
    return _mask(video, sv, action_len, tpf)


def _mask(video, sv: int, sa: int, tpf: int) -> torch.Tensor:
    mask = torch.zeros(sv + sa, sv + sa, dtype=torch.bool)
    mask[:sv, :sv] = video.build_video_to_video_mask(sv, tpf, "cpu")
    mask[sv:, :tpf] = True
    mask[sv:, sv:] = True
    return mask
