"""Built-in mask policies: Fast-WAM ``uncond`` (default), ``joint``, ``idm``, MT-WAM's
structured ``mt-wam`` trunk (method-notes A.3, A.4), and ``no-future``, the no-world-model control. Each is a layout plus a few rules;
branch streams add their own rules through the targets that declare them.

To extend one, subclass it (``rules = MtWamMask.rules + ("video -> action",)``, a new ``name``
and a ``Config`` deriving from :class:`RulesConfig` with its own ``type``), as :class:`JointMask`
extends :class:`UncondMask`; :func:`video_group` and :func:`action_group` build trunk groups.
"""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import Field, ValidationInfo, field_validator

from wamkit.core.hookspecs import hookimpl
from wamkit.core.interfaces import Geometry, MaskPolicy, MaskPolicyConfig
from wamkit.core.masks import MaskPattern, MaskRuleError, check_pattern_names, frame_ids, parse_rules
from wamkit.core.registry import registry
from wamkit.core.tokens import TokenGroup


class RulesConfig(MaskPolicyConfig):
    """The config base of a mask policy: ``extra_rules`` applied after the policy's and the targets',
    parsed and their pattern names checked against the registry that validates the config."""

    @field_validator("extra_rules")
    @classmethod
    def _parse(cls, rules: list[str], info: ValidationInfo) -> list[str]:
        reg = (info.context or {}).get("registry") or registry()
        # parse errors and unknown patterns raise MaskRuleError (a ValueError) naming the rule
        check_pattern_names(parse_rules(rules), reg.names("mask_pattern"))
        return rules


def video_group(geom: Geometry, name: str, frames: int, first: int, source: str, noisy: bool,
                inference: bool) -> TokenGroup:
    """A trunk video group of ``frames`` latent frames starting at latent frame ``first``."""
    return TokenGroup(name, "video", frames * geom.frame_tokens, frame_size=geom.frame_tokens,
                      first_frame=first, source=source, noisy=noisy, inference=inference)


def action_group(geom: Geometry) -> TokenGroup:
    """The noisy action chunk."""
    return TokenGroup("action", "action", geom.action_horizon, source="action", noisy=True)


class UncondMask(MaskPolicy):
    """Fast-WAM: actions see only the clean reference frame; the reference frame sees only
    itself, the future video sees all video (Wan's first-frame-causal video mask)."""

    name = "uncond"

    class Config(RulesConfig):
        type: Literal["uncond"] = Field(default="uncond", description="Fast-WAM uncond mask (the released variant).")

    rules = (
        "ref -> ref",
        "video -> ref, video",
        "action -> ref, action",
    )

    def trunk_groups(self, geom: Geometry) -> list[TokenGroup]:
        return [
            video_group(geom, "ref", geom.ref_frames, 0, "ref", noisy=False, inference=True),
            video_group(geom, "video", geom.future_frames, geom.ref_frames, "future", noisy=True, inference=False),
            action_group(geom),
        ]


class JointMask(UncondMask):
    """Fast-WAM-Joint: actions also see the noisy future video (denoised together)."""

    name = "joint"

    class Config(RulesConfig):
        type: Literal["joint"] = Field(default="joint", description="Fast-WAM joint video-action denoising.")

    rules = UncondMask.rules + ("action -> video",)

    def trunk_groups(self, geom: Geometry) -> list[TokenGroup]:
        groups = super().trunk_groups(geom)
        video = groups[1]
        groups[1] = TokenGroup(video.name, video.expert, video.length, video.frame_size,
                               video.first_frame, video.source, noisy=True, inference=True)
        return groups

    def inference(self) -> str:
        return "joint"


class NoFutureMask(UncondMask):
    """The no-world-model control: Fast-WAM's trunk without the future video. The reference frame
    and the actions are laid out as ``uncond`` lays them out (the same inference: actions read the
    reference frame's one-pass K/V), but no future frame is embedded, attended to or predicted, so
    the model's pass holds the reference and action tokens only (the data path still reads the
    window's future frames). With it the ``video`` target has no carrier
    (``check`` refuses the pair); what co-training on future video buys is the difference to
    ``uncond``."""

    name = "no-future"

    class Config(RulesConfig):
        type: Literal["no-future"] = Field(
            default="no-future",
            description="No future video: the reference frame and the actions only (the no-world-model control).")

    rules = (
        "ref -> ref",
        "action -> ref, action",
    )

    def trunk_groups(self, geom: Geometry) -> list[TokenGroup]:
        ref, _, action = super().trunk_groups(geom)
        return [ref, action]


class IdmMask(MaskPolicy):
    """Fast-WAM-IDM: a noisy video copy for the video loss, a conditioning copy that the
    actions read (an inverse-dynamics model on imagined video)."""

    name = "idm"

    class Config(RulesConfig):
        type: Literal["idm"] = Field(default="idm", description="Fast-WAM IDM (video first, then actions).")
        cond_noise_prob: float = Field(
            default=0.5, ge=0, le=1,
            description="Probability per sample that the conditioning copy is noised at its own flow time.")

    def cond_noise_prob(self) -> float:
        return self.config.cond_noise_prob

    rules = (
        "ref -> ref",
        "video -> ref, video",
        "cond_ref -> cond_ref",
        "cond_video -> cond_ref, cond_video",
        "action -> cond_ref, cond_video, action",
    )

    def trunk_groups(self, geom: Geometry) -> list[TokenGroup]:
        f = geom.ref_frames
        return [
            video_group(geom, "ref", f, 0, "ref", noisy=False, inference=False),
            video_group(geom, "video", geom.future_frames, f, "future", noisy=True, inference=False),
            # the conditioning copy shares the noisy copy's positions
            video_group(geom, "cond_ref", f, 0, "ref", noisy=False, inference=True),
            video_group(geom, "cond_video", geom.future_frames, f, "future", noisy=False, inference=True),
            action_group(geom),
        ]

    def inference(self) -> str:
        return "two_stage"


class MtWamMask(MaskPolicy):
    """MT-WAM trunk: two reference copies (``ref_branch`` feeds the branch streams,
    ``ref_action`` is read by the actions); future video reads both. Branch streams
    (motion, feature...) add their rules through their targets."""

    name = "mt-wam"

    class Config(RulesConfig):
        type: Literal["mt-wam"] = Field(default="mt-wam", description="MT-WAM structured mask with two reference copies.")

    rules = (
        "ref_branch, ref_action -> ref_branch, ref_action",
        "video -> ref_branch, ref_action, video",
        "action -> ref_action, action",
    )

    def trunk_groups(self, geom: Geometry) -> list[TokenGroup]:
        f = geom.ref_frames
        return [
            video_group(geom, "ref_branch", f, 0, "ref", noisy=False, inference=True),
            video_group(geom, "ref_action", f, f, "ref", noisy=False, inference=True),
            video_group(geom, "video", geom.future_frames, 2 * f, "future", noisy=True, inference=False),
            action_group(geom),
        ]


# --------------------------------------------------------------------------- patterns


def _filled(q: TokenGroup, k: TokenGroup, value: bool) -> torch.Tensor:
    return torch.full((q.length, k.length), value, dtype=torch.bool, device="cpu")


class FullPattern(MaskPattern):
    """Every query token sees every key token."""

    name = "full"

    def block(self, query: TokenGroup, key: TokenGroup) -> torch.Tensor:
        return _filled(query, key, True)


class NonePattern(MaskPattern):
    """Nothing (overrides an inherited cell)."""

    name = "none"

    def block(self, query: TokenGroup, key: TokenGroup) -> torch.Tensor:
        return _filled(query, key, False)


class FrameCausalPattern(MaskPattern):
    """A query token sees key tokens of its own and earlier frames."""

    name = "frame_causal"

    def block(self, query: TokenGroup, key: TokenGroup) -> torch.Tensor:
        return frame_ids(query)[:, None] >= frame_ids(key)[None, :]


class SameFramePattern(MaskPattern):
    """A query token sees the key tokens of its own frame."""

    name = "same_frame"

    def block(self, query: TokenGroup, key: TokenGroup) -> torch.Tensor:
        return frame_ids(query)[:, None] == frame_ids(key)[None, :]


class DiagonalPattern(MaskPattern):
    """Token i sees token i only (groups of equal length)."""

    name = "diagonal"

    def block(self, query: TokenGroup, key: TokenGroup) -> torch.Tensor:
        if query.length != key.length:
            raise MaskRuleError(f"pattern 'diagonal' needs groups of equal length: {query.name} has "
                                f"{query.length}, {key.name} has {key.length}")
        return torch.eye(query.length, dtype=torch.bool, device="cpu")


@hookimpl
def register_mask_patterns(register):
    for cls in (FullPattern, NonePattern, FrameCausalPattern, SameFramePattern, DiagonalPattern):
        register(cls)


@hookimpl
def register_mask_policies(register):
    for cls in (UncondMask, JointMask, NoFutureMask, IdmMask, MtWamMask):
        register(cls)
