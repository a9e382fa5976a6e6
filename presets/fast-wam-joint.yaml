name: fast-wam-joint
description: Fast-WAM-Joint — actions also attend to the noisy future video (joint denoising)
extends: fast-wam
model:
  mask_policy:
    type: joint
