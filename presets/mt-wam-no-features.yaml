name: mt-wam-no-features
description: MT-WAM ablation — no visual-feature stream (motion stream only)
extends: mt-wam
model:
  targets:
    features: null
  teachers:
    features: null
