name: mt-wam-branch-m10
description: MT-WAM ablation — branch depth M = 10 of 30 blocks at paper size (the same fraction at other sizes)
extends: mt-wam
model:
  branch:
    type: dual-stream
    fraction: 0.333333
