name: mt-wam-actions-read-features
description: MT-WAM ablation — actions also attend to the visual-feature stream (then it is cached at inference)
extends: mt-wam
model:
  targets:
    features:
      action_reads: true
