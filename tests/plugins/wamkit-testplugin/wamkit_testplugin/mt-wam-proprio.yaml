name: mt-wam-proprio
description: MT-WAM plus a future-proprio target (from the test plugin)
extends: mt-wam
model:
  targets:
    proprio:
      type: future-proprio
      weight: 0.1
data:
  fields:
    proprio:
      type: future-state   # proprio.future + proprio.future_valid: the state after the action chunk
