# The no-world-model control (issue 30: do world models pay for themselves?): Fast-WAM's trunk and
# action expert, trained on actions alone. The `no-future` mask lays out the reference frame and the
# actions only, so no future video is embedded or predicted and a step is cheaper; the replan is
# Fast-WAM's (actions read the reference frame's one-pass K/V). Compared with `fast-wam` at equal
# wall-clock, it measures what co-training on future video gives the policy.
name: fast-wam-no-video
description: Fast-WAM without the world model — actions only, no future video (the control)
extends: fast-wam
model:
  mask_policy:
    type: no-future
  targets:
    video: null
