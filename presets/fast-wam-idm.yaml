name: fast-wam-idm
description: Fast-WAM-IDM — denoise the video first, then actions from its cache
extends: fast-wam
model:
  mask_policy:
    type: idm
