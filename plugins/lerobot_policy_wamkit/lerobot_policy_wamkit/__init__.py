"""wamkit checkpoints as a lerobot (0.6.1) policy plugin.

lerobot imports this package by its distribution name (``register_third_party_plugins``, called
by ``lerobot-eval``, ``lerobot-record``, the async policy server, ...). Importing it registers

* the policy type ``wamkit`` (:class:`WamkitConfig`; lerobot's factory finds
  :class:`~lerobot_policy_wamkit.modeling_wamkit.WamkitPolicy` and
  ``make_wamkit_pre_post_processors`` by its naming convention), and
* the processor steps ``wamkit_normalize_state`` / ``wamkit_unnormalize_action``, which carry the
  run's own normalisation statistics as processor state.

A pretrained folder is written by ``wamkit export --checkpoint RUN --out DIR``
(:func:`lerobot_policy_wamkit.export.export`); it is also a self-contained wamkit checkpoint
folder, so ``wamkit eval --checkpoint DIR`` and ``wamkit.load_policy(DIR)`` read it too.
"""

from lerobot_policy_wamkit.configuration_wamkit import WamkitConfig
from lerobot_policy_wamkit.processor_wamkit import (
    WamkitNormalizeState,
    WamkitUnnormalizeAction,
    make_wamkit_pre_post_processors,
)

__all__ = ["WamkitConfig", "WamkitNormalizeState", "WamkitUnnormalizeAction", "make_wamkit_pre_post_processors"]
