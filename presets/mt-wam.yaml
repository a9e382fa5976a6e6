# MT-WAM: Fast-WAM plus two reference copies, a dual-stream dynamic branch copied from the
# backbone's last third, future point-trajectory (motion) and visual-feature targets, and
# the structured mask (method-notes A.4): lambda_vid = lambda_act = 1, lambda_motion = 0.5,
# lambda_feat = 0.25. Offline teachers by default: OpenCV Lucas-Kanade for the tracks and an
# ImageNet EfficientNet-Lite0 feature map for the features (DINOv2 / CoTracker3 need local
# weights: see docs). The teachers' horizon follows the data geometry (its future latent frames).
name: mt-wam
description: MT-WAM — dual-stream branch with motion and visual-feature targets, motion KV cache
extends: fast-wam
model:
  mask_policy:
    type: mt-wam
  branch:
    type: dual-stream
  teachers:
    tracker:
      type: lk-tracker
      grid: [8, 8]
    features:
      type: efficientnet-lite0
      image_size: [64, 64]   # the demo camera size: a 4x4 grid of 112-d features (stage 5, stride 16)
  targets:
    motion:
      type: motion
      teacher: tracker
      weight: 0.5
      grid: [8, 8]
    features:
      type: visual-features
      teacher: features
      weight: 0.25
      grid: [4, 4]
      dim: 112
