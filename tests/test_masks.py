"""Mask rules and the truth table of every built-in policy (method-notes A.3, A.4)."""

import pytest
import torch

from wamkit.core.masks import MaskRule, MaskRuleError, check_mask, groups_seen_by, render_text
from wamkit.core.plan import build_mask
from wamkit.core.registry import registry
from wamkit.core.tokens import TokenGroup, TokenLayout
from wamkit.testing import tiny_context


def _policy(name, **cfg):
    cls = registry().get("mask_policy", name)
    return cls.build(cls.Config(**cfg), tiny_context())


def _table(name, extra_target_rules=(), extra_groups=(), **cfg):
    """{query group: set of key groups it sees}, and each block is all-or-nothing."""
    p = _policy(name, **cfg)
    layout = TokenLayout.of([*p.trunk_groups(tiny_context().geometry), *extra_groups])
    mask = build_mask(p.all_rules(tuple(extra_target_rules)), layout)
    check_mask(mask, layout)
    for q in layout:
        for k in layout:
            block = mask[layout.span(q.name), layout.span(k.name)]
            assert bool(block.all()) or not bool(block.any()), f"{q.name}->{k.name} is partial"
    return {q.name: set(groups_seen_by(mask, layout, q.name)) for q in layout}


def test_uncond_truth_table():
    assert _table("uncond") == {
        "ref": {"ref"},
        "video": {"ref", "video"},
        "action": {"ref", "action"},
    }


def test_joint_truth_table():
    t = _table("joint")
    assert t["action"] == {"ref", "video", "action"}
    assert t["ref"] == {"ref"} and t["video"] == {"ref", "video"}
    assert _policy("joint").inference() == "joint"


def test_idm_truth_table():
    assert _table("idm") == {
        "ref": {"ref"},
        "video": {"ref", "video"},
        "cond_ref": {"cond_ref"},
        "cond_video": {"cond_ref", "cond_video"},
        "action": {"cond_ref", "cond_video", "action"},
    }
    p = _policy("idm")
    groups = {g.name: g for g in p.trunk_groups(tiny_context().geometry)}
    # both video copies share RoPE positions
    assert groups["cond_video"].frame_ids() == groups["video"].frame_ids()
    assert p.inference() == "two_stage"


def _streams(geom):
    n = geom.frame_tokens
    return [TokenGroup("motion", "motion", n, frame_size=n, source="stream", layers=(2, 4)),
            TokenGroup("feature", "feature", n, frame_size=n, source="stream", layers=(2, 4))]


MT_STREAM_RULES = ("motion -> ref_branch, motion", "action -> motion", "feature -> ref_branch, feature")


def test_mt_wam_truth_table_every_cell():
    geom = tiny_context().geometry
    t = _table("mt-wam", MT_STREAM_RULES, _streams(geom))
    assert t == {
        "ref_branch": {"ref_branch", "ref_action"},
        "ref_action": {"ref_branch", "ref_action"},
        "video": {"ref_branch", "ref_action", "video"},
        "action": {"ref_action", "action", "motion"},
        "motion": {"ref_branch", "motion"},
        "feature": {"ref_branch", "feature"},
    }


def test_mt_wam_reference_copies_have_distinct_positions():
    groups = {g.name: g for g in _policy("mt-wam").trunk_groups(tiny_context().geometry)}
    assert groups["ref_branch"].frame_ids()[0] == 0
    assert groups["ref_action"].frame_ids()[0] == 1
    assert groups["video"].frame_ids()[0] == 2


def test_ablation_actions_read_feature_stream_by_extra_rule():
    geom = tiny_context().geometry
    t = _table("mt-wam", MT_STREAM_RULES, _streams(geom), extra_rules=["action -> feature"])
    assert t["action"] == {"ref_action", "action", "motion", "feature"}


def test_later_rule_wins_and_none_removes():
    t = _table("uncond", extra_rules=["action -> ref: none", "action -> video"])
    assert t["action"] == {"action", "video"}


def _g(name, n, frame_size=0, first=0):
    return TokenGroup(name, "video", n, frame_size=frame_size, first_frame=first)


def test_patterns():
    layout = TokenLayout.of([_g("a", 6, frame_size=2), _g("b", 6, frame_size=2)])
    causal = build_mask(["a -> a: frame_causal"], layout)[:6, :6]
    frames = torch.tensor([0, 0, 1, 1, 2, 2])
    assert torch.equal(causal, frames[:, None] >= frames[None, :])
    same = build_mask(["a -> b: same_frame"], layout)[:6, 6:]
    assert torch.equal(same, frames[:, None] == frames[None, :])
    diag = build_mask(["b -> a: diagonal"], layout)[6:, :6]
    assert torch.equal(diag, torch.eye(6, dtype=torch.bool))
    assert not build_mask(["a -> b: diagonal", "a -> b: none"], layout).any()


def test_rule_parsing_and_errors():
    assert MaskRule.parse("x, y -> z: none") == [MaskRule("x", "z", "none"), MaskRule("y", "z", "none")]
    assert MaskRule.parse("x->y") == [MaskRule("x", "y", "full")]
    with pytest.raises(MaskRuleError, match="cannot parse"):
        MaskRule.parse("x y z")
    layout = TokenLayout.of([_g("a", 2)])
    with pytest.raises(MaskRuleError, match=r"unknown mask pattern 'zig' in rule 'a -> a: zig' \(allowed: diagonal, "
                                            r"frame_causal, .*full, none, same_frame\)"):
        build_mask(["a -> a: zig"], layout)
    with pytest.raises(MaskRuleError, match="names group 'b', which is not in the layout"):
        build_mask(["a -> b"], layout)
    with pytest.raises(MaskRuleError, match="pattern 'diagonal' needs groups of equal length"):
        build_mask(["a -> c: diagonal"], TokenLayout.of([_g("a", 2), _g("c", 3)]))


def test_check_mask_reports_empty_rows_by_group():
    layout = TokenLayout.of([_g("a", 2), _g("b", 2)])
    with pytest.raises(MaskRuleError, match=r"query rows that see nothing: 2 \(b\), 3 \(b\)"):
        check_mask(build_mask(["a -> a"], layout), layout)
    with pytest.raises(MaskRuleError, match="dtype must be torch.bool"):
        check_mask(torch.ones(4, 4), layout)


def test_layer_spans_restrict_layout():
    geom = tiny_context().geometry
    layout = TokenLayout.of([*_policy("mt-wam").trunk_groups(geom), *_streams(geom)])
    assert layout.at_layer(0).names == ["ref_branch", "ref_action", "video", "action"]
    assert layout.at_layer(3).names == layout.names
    assert "video" not in layout.for_inference()


def test_render_text_labels_blocks():
    layout = TokenLayout.of([_g("a", 2), _g("b", 2)])
    text = render_text(build_mask(["a -> a", "b -> a, b"], layout), layout)
    lines = text.splitlines()
    assert "a[2]" in lines[0] and "b[2]" in lines[0]
    assert lines[1].split()[1:] == ["✓", "·"] and lines[2].split()[1:] == ["✓", "✓"]


def test_no_future_is_uncond_without_the_future_video():
    """The no-world-model control lays out the reference frame and the actions only, with
    ``uncond``'s rules for them: the same action loss and the same sampled actions as Fast-WAM with
    the same weights (under ``uncond`` the future video reaches neither), and no video target."""
    from wamkit.core.config.presets import ConfigError, resolve
    from wamkit.core.flow import SampleNoise
    from wamkit.core.plan import plan
    from wamkit.testing.models import TINY, model_batch, tiny_model

    assert _table("no-future") == {"ref": {"ref"}, "action": {"ref", "action"}}
    control, fast = tiny_model("fast-wam-no-video"), tiny_model("fast-wam")
    assert [g.name for g in control.layout] == ["ref", "action"] and list(control.targets) == ["action"]
    assert set(control.state_dict()) == set(fast.state_dict())
    fast.load_state_dict(control.state_dict())
    batch = model_batch(fast)
    with torch.no_grad():
        _, a = control.losses(batch, SampleNoise([0, 1]))
        _, b = fast.losses(batch, SampleNoise([0, 1]))
        assert a["action"].loss.item() == pytest.approx(b["action"].loss.item(), rel=1e-5)
        assert "video" in b and "video" not in a
        ref = batch["latents"][:, :, :1]
        noise = torch.randn(2, *batch["actions"].shape[1:], generator=torch.Generator().manual_seed(3))
        x = control.sample_actions(ref, batch["text"], batch["proprio"], steps=3, noise=noise)
        y = fast.sample_actions(ref, batch["text"], batch["proprio"], steps=3, noise=noise)
    torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
    with pytest.raises(ConfigError, match=r"model.targets.video: target 'video-flow' reads the token group "
                                          r"'video', which the layout lacks .*lay out: ref, action"):
        plan(resolve("fast-wam", sets=[*TINY, "model.mask_policy.type=no-future"]), encoders=False)
