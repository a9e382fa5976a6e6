# Video pretraining, the WAM premise at small scale: the world model (video expert) alone, with
# no action loss, on scripted-expert video of ten Meta-World tasks (the five policy tasks of the
# demo and five more). Start a WAM from it with `--set model.init_from=runs/video-pretrain`:
# the video expert and proprio encoder load strictly, the branch and the data-fitted codec follow.
name: video-pretrain
description: Video pretraining — the video expert alone on 10 Meta-World tasks; start a WAM with model.init_from
extends: fast-wam
model:
  targets:
    action: null
data:
  demo:
    tasks: [reach-v3, push-v3, button-press-topdown-v3, drawer-open-v3, door-open-v3,
            window-open-v3, drawer-close-v3, button-press-v3, plate-slide-v3, coffee-button-v3]
