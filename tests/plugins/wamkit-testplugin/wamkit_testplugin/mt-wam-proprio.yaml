name: mt-wam-proprio
description: MT-WAM plus a future-proprio target (from the test plugin)
extends: mt-wam
model:
  targets:
    proprio:
      type: future-proprio
      weight: 0.1
