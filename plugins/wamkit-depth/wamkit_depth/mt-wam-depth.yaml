# MT-WAM plus a third branch stream: future per-cell depth (the paper's suggested extension).
# Depth frames come from the dataset (`data.depth`; the demo dataset renders them with
# MuJoCo). The teacher's horizon follows the data geometry (its future latent frames).
name: mt-wam-depth
description: MT-WAM plus a future-depth branch stream (from wamkit-depth)
extends: mt-wam
data:
  depth: true
model:
  teachers:
    depth:
      type: rendered-depth
      grid: [8, 8]
  targets:
    depth:
      type: future-depth
      teacher: depth
      weight: 0.1
      grid: [8, 8]
