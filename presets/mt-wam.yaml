# MT-WAM: Fast-WAM plus two reference copies and a structured mask; the dual-stream
# dynamic branch and the motion / visual-feature targets plug in as targets
# (lambda_vid = lambda_act = 1, lambda_motion = 0.5, lambda_feat = 0.25).
name: mt-wam
description: MT-WAM — Fast-WAM with reference copies and a structured mask for branch targets
extends: fast-wam
model:
  mask_policy:
    type: mt-wam
