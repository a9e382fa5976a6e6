# mt-wam with training-time image augmentation (issue 30): a random shift of up to 4 px (DrQ's
# pad-and-crop; Diffusion Policy's peer recipe crops 56 of 64 px) and colour jitter, one draw per
# clip and camera so the future frames move with the reference. Latents are then encoded every step.
# No hue jitter: it is the one costly op (29 of 65 ms per 16-window batch, batched), and the
# lighting shift the perturbation suite applies is mainly one of brightness.
name: mt-wam-augment
description: MT-WAM with random shift (4 px) and colour jitter during training
extends: mt-wam
data:
  augment:
    shift: 4
    brightness: 0.4
    contrast: 0.4
    saturation: 0.4
