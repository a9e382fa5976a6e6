"""The public plugin API: everything a plugin needs, from one module.

    from wamkit.api import PredictionTarget, TargetOutput, ComponentConfig, hookimpl

What is here keeps its name and meaning across releases; everything else in the package
(``wamkit.core.*``, ``wamkit.components.*``, ``wamkit.runtime.*``) may move. Groups:

* **hooks**: :data:`hookimpl` (mark a hook implementation), :data:`hookspec`;
* **interfaces** (subclass one, set ``name`` and a pydantic ``Config``): :class:`Backbone`,
  :class:`ActionExpert`, :class:`Branch`, :class:`PredictionTarget`, :class:`MaskPolicy`,
  :class:`LatentCodec`, :class:`TextEncoder`, :class:`Teacher`, :class:`FieldProducer`, with :class:`ComponentConfig`,
  :class:`BuildContext`, :class:`Geometry`, :class:`CodecGeometry`, :class:`TargetOutput`,
  :class:`ExpertState` (what an expert's ``embed`` returns), :class:`ModelDims`; the config bases
  the registry requires: :class:`TargetConfig` (``weight``) / :class:`TaughtTargetConfig` (``+
  teacher``) for targets, :class:`MaskPolicyConfig` (``extra_rules``) for mask policies; the protocols
  the core runs a component by: :class:`FlowTarget` / :class:`FlowConfig` (a flow-matching
  target), :class:`FittedCodec` / :class:`FittedCodecConfig` / :class:`FitRecipe` (a codec
  trained on the data first);
* **building blocks**: :class:`StreamTarget` / :class:`StreamConfig` (a target decoded from a
  branch stream, as motion and visual features are), :class:`MaskTokenHead`,
  :func:`per_pair_mean`; the built-in mask policies to extend (:class:`UncondMask`,
  :class:`JointMask`, :class:`IdmMask`, :class:`MtWamMask`, with :class:`RulesConfig`,
  :func:`video_group`, :func:`action_group`); tokens and mask rules (:class:`TokenGroup`,
  :class:`TokenLayout`, :class:`MaskRule`, :func:`parse_rules`, :func:`build_mask`);
* **errors**: :class:`ConfigError` (one ``path: message`` line per problem),
  :class:`PluginError`, :class:`CheckpointError`, :class:`MaskRuleError`;
* **extension kinds** (registered classes without a config): :class:`MaskPattern` with
  :func:`frame_ids` (``register_mask_patterns``: what a rule's ``: pattern`` means),
  :class:`InferenceMode` (``register_inference_modes``: how actions are sampled; a mask policy
  names one), :class:`AttentionBackend` (``register_attention_backends``: the kernel
  ``model.attention`` picks);
* **simulators** (``register_simulators``, ``wamkit eval --env``): :class:`Simulator`,
  :class:`SimEnv`, and :class:`FrameClock` (observations whose images render when read);
* **commands** (``register_commands``): :class:`Command`, :func:`add_config_args`,
  :func:`config_from_args`, :data:`EXIT_OK`, :data:`EXIT_FAIL`, :data:`EXIT_USAGE`;
* **the registry and the plan**: :func:`registry`, :func:`load_registry`, :func:`plan` (:class:`Plan`).

Contract tests for a plugin's components: :mod:`wamkit.testing` (``parametrize_with_contracts``).
"""

from __future__ import annotations

from wamkit.cli import EXIT_FAIL, EXIT_OK, EXIT_USAGE, Command, add_config_args, config_from_args
from wamkit.components.masks import IdmMask, JointMask, MtWamMask, RulesConfig, UncondMask, action_group, video_group
from wamkit.components.mtwam.heads import MaskTokenHead, per_pair_mean
from wamkit.components.mtwam.streams import StreamConfig, StreamTarget
from wamkit.core.attention import AttentionBackend
from wamkit.core.config.dims import ModelDims
from wamkit.core.config.paths import LocalPath
from wamkit.core.errors import CheckpointError, ConfigError, PluginError
from wamkit.core.hookspecs import hookimpl, hookspec
from wamkit.core.interfaces import (ActionExpert, Backbone, Branch, BuildContext, CodecGeometry, CompileRegion, Component,
                                    ComponentConfig, ExpertState, FieldProducer, FitRecipe, FittedCodec,
                                    FittedCodecConfig, FlowConfig, FlowTarget, Geometry, LatentCodec, MaskPolicy,
                                    MaskPolicyConfig, PredictionTarget, TargetConfig, TargetOutput, TaughtTargetConfig,
                                    Teacher, TextEncoder)
from wamkit.core.inference import InferenceMode
from wamkit.core.masks import MaskPattern, MaskRule, MaskRuleError, frame_ids, parse_rules
from wamkit.core.plan import Plan, build_mask, plan
from wamkit.core.registry import load_registry, registry
from wamkit.core.simulators import SimEnv, Simulator
from wamkit.core.tokens import TokenGroup, TokenLayout
from wamkit.core.observation import FrameClock

__all__ = [
    "EXIT_FAIL", "EXIT_OK", "EXIT_USAGE", "ActionExpert", "Backbone", "Branch", "BuildContext", "CheckpointError",
    "CodecGeometry", "Command", "CompileRegion", "Component", "ComponentConfig", "ConfigError", "FieldProducer", "Geometry", "IdmMask", "JointMask",
    "LatentCodec", "MaskPolicy", "MaskRule", "MaskRuleError", "MaskTokenHead", "ModelDims", "MtWamMask",
    "PluginError", "PredictionTarget", "RulesConfig", "StreamConfig", "StreamTarget", "TargetOutput", "Teacher",
    "TextEncoder", "TokenGroup", "TokenLayout", "UncondMask", "action_group", "add_config_args", "plan", "Plan",
    "build_mask", "config_from_args", "hookimpl", "hookspec", "load_registry", "parse_rules", "per_pair_mean",
    "registry", "video_group", "Simulator", "SimEnv", "FrameClock", "ExpertState", "FlowTarget", "FlowConfig",
    "FittedCodec", "FittedCodecConfig", "FitRecipe", "MaskPattern", "frame_ids", "TargetConfig", "TaughtTargetConfig", "MaskPolicyConfig", "InferenceMode", "AttentionBackend",
    "LocalPath",
    ]
