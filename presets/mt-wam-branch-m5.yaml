name: mt-wam-branch-m5
description: MT-WAM ablation — branch depth M = 5 of 30 blocks at paper size (the same fraction at other sizes)
extends: mt-wam
model:
  branch:
    type: dual-stream
    fraction: 0.166667
