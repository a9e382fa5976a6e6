"""Mask patterns, inference modes and attention backends are registries: the built-ins and the test
plugin's (``frame_window``, ``cached-midpoint`` with ``uncond-midpoint``, ``chunked``) are listed,
validated where they are registered and where a config names them, checked by the contract suite,
and run in a real model without a core edit."""

import subprocess

import pytest
import torch

import wamkit
import wamkit.api
from model_helpers import tiny_batch, tiny_model
from test_simulators import PLAIN_ENV, WAMKIT
from wamkit.core.config.presets import resolve
from wamkit.core.errors import ConfigError, PluginError
from wamkit.core.masks import MaskRuleError
from wamkit.core.plan import build_mask
from wamkit.core.registry import load_registry, registry, using_registry
from wamkit.core.tokens import TokenGroup, TokenLayout
from wamkit.testing import contract_results


def test_the_registry_holds_builtin_and_plugin_extensions():
    reg = registry()
    assert set(reg.names("mask_pattern")) == {"full", "none", "frame_causal", "same_frame", "diagonal", "frame_window"}
    assert set(reg.names("inference_mode")) == {"cached", "joint", "two_stage", "cached-midpoint"}
    assert set(reg.names("attention_backend")) == {"sdpa", "math", "chunked"}
    assert {reg.entry(k, n).plugin for k, n in [("mask_pattern", "frame_window"), ("inference_mode", "cached-midpoint"),
                                                ("attention_backend", "chunked")]} == {"testplugin"}
    assert reg.entry("inference_mode", "cached").plugin == "wamkit.runtime.inference"


def test_a_plugin_pattern_is_what_a_rule_means():
    layout = TokenLayout.of([TokenGroup("v", "video", 6, frame_size=2), TokenGroup("a", "action", 3)])
    mask = build_mask(["v -> v: frame_window", "a -> a, v"], layout)
    frames = torch.tensor([0, 0, 1, 1, 2, 2])
    gap = frames[:, None] - frames[None, :]
    assert torch.equal(mask[:6, :6], (gap >= 0) & (gap <= 1))
    assert not mask[:6, 6:].any() and mask[6:].all()
    with pytest.raises(MaskRuleError, match=r"unknown mask pattern 'window'.*allowed: .*frame_window"):
        build_mask(["v -> v: window"], layout)


def _plugin(hook: str, cls):
    class Extra:
        pass

    def impl(register):
        register(cls)

    setattr(Extra, hook, staticmethod(wamkit.hookimpl(impl)))
    Extra.__name__ = f"Extra{cls.__name__}"
    return Extra


def test_a_pattern_that_returns_the_wrong_block_is_named_where_the_mask_is_built():
    from wamkit_testplugin.kernels import FrameWindow

    class Floats(FrameWindow):
        name = "floats"

        def block(self, query, key):
            return super().block(query, key).float()

    layout = TokenLayout.of([TokenGroup("v", "video", 4, frame_size=2)])
    with using_registry(load_registry(extra=(_plugin("register_mask_patterns", Floats),), entry_points=False)):
        with pytest.raises(MaskRuleError, match=r"mask pattern 'floats' \(plugin 'ExtraFloats'\) gave torch.float32 "
                                                r"\(4, 4\) for v -> v; expected torch.bool \(4, 4\)"):
            build_mask(["v -> v: floats"], layout)


@pytest.mark.parametrize("hook, base, message", [
    ("register_mask_patterns", "MaskPattern", "does not implement block"),
    ("register_inference_modes", "InferenceMode", "does not implement sample"),
    ("register_attention_backends", "AttentionBackend", "does not implement __call__"),
])
def test_an_extension_that_does_not_implement_its_interface_is_refused(hook, base, message):
    cls = type("Half", (getattr(wamkit.api, base),), {"name": "half"})
    with pytest.raises(PluginError, match=f"plugin 'ExtraHalf': .* 'Half' {message}"):
        load_registry(extra=(_plugin(hook, cls),), entry_points=False)


def test_a_plugin_inference_mode_samples_in_a_real_model():
    """``uncond-midpoint``: the Fast-WAM model, its actions integrated by the plugin's midpoint rule
    — a second-order integrator, so at 4 steps it is nearer the 64-step solution than Euler is."""
    euler = tiny_model("fast-wam")
    mid = tiny_model("fast-wam", "model.mask_policy.type=uncond-midpoint")
    mid.load_state_dict(euler.state_dict())
    assert type(mid.inference_mode()).__name__ == "CachedMidpoint"
    b = tiny_batch(euler)
    g = euler.asm.geometry
    ref = b["latents"][:, :, :g.ref_frames]
    noise = torch.randn(b["actions"].shape, generator=torch.Generator().manual_seed(1))

    def sample(model, steps):
        return model.sample_actions(ref, b["text"], b["proprio"], steps=steps, noise=noise)

    fine = sample(euler, 64)
    err_euler, err_mid = (sample(euler, 4) - fine).abs().mean(), (sample(mid, 4) - fine).abs().mean()
    assert err_mid < 0.5 * err_euler, (err_mid, err_euler)
    assert torch.equal(sample(mid, 4), sample(mid, 4))


def test_a_policy_naming_an_unregistered_mode_is_a_config_error():
    from wamkit_testplugin.kernels import UncondMidpoint

    reg = load_registry(extra=(_plugin("register_mask_policies", UncondMidpoint),), entry_points=False)
    with pytest.raises(ConfigError, match=r"model.mask_policy: mask policy 'uncond-midpoint' names inference mode "
                                          r"'cached-midpoint', which is not registered \(registered: cached, joint, "
                                          r"two_stage\)"):
        from wamkit.core.plan import plan

        plan(resolve("fast-wam", sets=["model.size=tiny", "model.mask_policy.type=uncond-midpoint"], reg=reg), reg,
             encoders=False)


def test_a_plugin_attention_backend_gives_the_same_model_outputs():
    sdpa = tiny_model("fast-wam")
    batch = tiny_batch(sdpa)
    torch.manual_seed(0)
    want, _ = sdpa.losses(batch, torch.Generator().manual_seed(0))
    chunked = tiny_model("fast-wam", "model.attention=chunked")
    chunked.load_state_dict(sdpa.state_dict())
    from wamkit.core.attention import current_backend

    assert current_backend().name == "chunked"
    got, _ = chunked.losses(batch, torch.Generator().manual_seed(0))
    assert abs(got.item() - want.item()) < 1e-5


def test_an_unknown_attention_backend_names_the_field_and_the_registered_ones():
    r = subprocess.run([WAMKIT, "check", "--preset", "fast-wam", "--set", "model.attention=flash3"],
                       capture_output=True, text=True, env=PLAIN_ENV, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "model.attention" in r.stderr and "'sdpa'" in r.stderr and "'chunked'" in r.stderr, r.stderr


def _failures(cls, extra_plugin) -> dict[str, str]:
    return contract_results(cls, load_registry(extra=(extra_plugin,), entry_points=False))


def test_the_contract_suite_catches_broken_extensions():
    from wamkit_testplugin.kernels import Chunked, FrameWindow, UncondMidpoint

    class IgnoresMask(Chunked):
        name = "ignores-mask"

        def __call__(self, q, k, v, mask):
            return super().__call__(q, k, v, None)

    class Raises(FrameWindow):
        name = "raises"

        def block(self, query, key):
            return torch.ones(query.length, key.length, dtype=torch.bool) if query is key else query.length / 0

    class Unused(wamkit.api.InferenceMode):
        name = "unused"

        def sample(self, model, ref, ctx, noise, steps, generator=None):
            return noise

    assert "differs from the math reference" in _failures(
        IgnoresMask, _plugin("register_attention_backends", IgnoresMask))["check_attention_matches_math"]
    assert "raised ZeroDivisionError" in _failures(
        Raises, _plugin("register_mask_patterns", Raises))["check_mask_pattern_blocks"]
    assert "no registered mask policy's inference() names it" in _failures(
        Unused, _plugin("register_inference_modes", Unused))["check_inference_mode_runs"]

