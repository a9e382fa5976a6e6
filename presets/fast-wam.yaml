# Fast-WAM (Yuan et al. 2026): video DiT + action expert trained jointly; actions are
# denoised from a one-pass KV cache of the current observation (the `uncond` mask).
name: fast-wam
description: Fast-WAM — video co-training, actions from the one-pass video KV cache
model:
  size: cpu
  backbone:
    type: wan22-dit
  action_expert:
    type: action-dit
  latent_codec:
    type: space-to-depth
  text_encoder:
    type: minilm
  mask_policy:
    type: uncond
  targets:
    video:
      type: video-flow
      weight: 1.0
    action:
      type: action-flow
      weight: 1.0
