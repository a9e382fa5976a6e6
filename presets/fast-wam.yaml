# Fast-WAM (Yuan et al. 2026): video DiT + action expert trained jointly; actions are
# denoised from a one-pass KV cache of the current observation (the `uncond` mask).
# The size profile (model.size) picks the latent codec and text encoder: at `cpu` a conv VAE
# fitted on the dataset's frames and MiniLM; at `paper` the Wan2.2 VAE and umT5 (local paths).
name: fast-wam
description: Fast-WAM — video co-training, actions from the one-pass video KV cache
model:
  size: cpu
  backbone:
    type: wan22-dit
  action_expert:
    type: action-dit
  mask_policy:
    type: uncond
  targets:
    video:
      type: video-flow
      weight: 1.0
      predict: residual   # the head predicts future - reference (chosen by measurement: benchmarks/README.md)
    action:
      type: action-flow
      weight: 1.0
train:
  # Chosen by measurement at the CPU default (from scratch, benchmarks/README.md, issue 11): lr 3e-4
  # halves the held-out video error's distance to copying and raised clean success 30 % -> 50 %
  # over 1e-4. The paper fine-tunes pretrained Wan2.2 weights at 1e-4: set train.lr=1e-4 there.
  lr: 3.0e-4
