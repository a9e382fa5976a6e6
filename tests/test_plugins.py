"""Plugin loading: built-ins and entry points through one path, errors name plugins."""

from typing import Literal

import pytest
from pydantic import Field

import wamkit
from wamkit.components.masks import UncondMask
from wamkit.core.interfaces import ComponentConfig, MaskPolicy
from wamkit.core.registry import DEFAULT_PLUGINS, PluginError, load_registry, registry


def test_builtins_register_through_the_hooks():
    reg = registry()
    for mod in DEFAULT_PLUGINS:
        assert reg.plugins[mod].builtin
        assert reg.plugins[mod].hooks, f"{mod} implemented no hook"
    assert reg.entry("mask_policy", "uncond").plugin == "wamkit.components.masks"
    assert set(reg.names("mask_policy")) >= {"uncond", "joint", "idm", "mt-wam"}


def test_entry_point_plugin_is_discovered():
    reg = registry()
    info = reg.plugins["testplugin"]
    assert not info.builtin and info.version == "0.0.1"
    assert reg.entry("target", "future-proprio").plugin == "testplugin"
    assert reg.contributed_by("testplugin") == {"target": ["future-proprio"], "preset": ["mt-wam-proprio"],
                                                "command": ["tokens"], "simulator": ["point-reach"],
                                                "mask_policy": ["uncond-midpoint"], "mask_pattern": ["frame_window"],
                                                "inference_mode": ["cached-midpoint"], "attention_backend": ["chunked"]}


class _DuplicateUncond(UncondMask):
    """Same name as the built-in."""

    name = "uncond"


class DupPlugin:
    @staticmethod
    @wamkit.hookimpl
    def register_mask_policies(register):
        register(_DuplicateUncond)


def test_duplicate_name_names_both_plugins():
    with pytest.raises(PluginError) as err:
        load_registry(extra=(DupPlugin,))
    msg = str(err.value)
    assert "'uncond'" in msg and "wamkit.components.masks" in msg and "DupPlugin" in msg


class RaisingPlugin:
    @staticmethod
    @wamkit.hookimpl
    def register_targets(register):
        raise RuntimeError("boom")


def test_hook_that_raises_is_reported_with_plugin_name():
    with pytest.raises(PluginError, match=r"plugin 'RaisingPlugin' raised in register_targets: RuntimeError\('boom'\)"):
        load_registry(extra=(RaisingPlugin,))


class MisspelledPlugin:
    @staticmethod
    @wamkit.hookimpl
    def register_target(register):  # missing "s": not a hookspec
        pass


def test_misspelled_hook_fails_check_pending():
    with pytest.raises(PluginError, match="register_target"):
        load_registry(extra=(MisspelledPlugin,))


def _plugin_with(cls):
    class P:
        @staticmethod
        @wamkit.hookimpl
        def register_mask_policies(register):
            register(cls)

    return P


class _NoDescription(MaskPolicy):
    name = "nodesc"

    class Config(ComponentConfig):
        type: Literal["nodesc"] = "nodesc"

    def trunk_groups(self, geom):
        return []


class _WrongTag(MaskPolicy):
    name = "wrongtag"

    class Config(ComponentConfig):
        type: Literal["other"] = Field(default="other", description="x")

    def trunk_groups(self, geom):
        return []


@pytest.mark.parametrize("cls, message", [
    (_NoDescription, "fields without a description: type"),
    (_WrongTag, "Literal['wrongtag']"),
    (int, "must be a subclass of wamkit.core.interfaces.MaskPolicy"),
])
def test_registration_contract(cls, message):
    with pytest.raises(PluginError) as err:
        load_registry(extra=(_plugin_with(cls),))
    assert message in str(err.value) and "plugin 'P'" in str(err.value)


def test_allowlist_limits_entry_point_plugins(monkeypatch):
    monkeypatch.setenv("WAMKIT_LOAD_PLUGINS", "")
    reg = load_registry()
    assert "testplugin" not in reg.plugins and "future-proprio" not in reg.names("target")
    assert "uncond" in reg.names("mask_policy")  # built-ins always load
    monkeypatch.setenv("WAMKIT_LOAD_PLUGINS", "testplugin")
    assert "future-proprio" in load_registry().names("target")


def test_trace_prints_hook_calls(monkeypatch, capsys):
    monkeypatch.setenv("WAMKIT_TRACE_PLUGINS", "1")
    load_registry()
    err = capsys.readouterr().err
    assert "call register_targets of plugin 'testplugin'" in err
    assert "testplugin registers target 'future-proprio'" in err


def test_temp_plugin_fixture_swaps_the_live_registry(temp_plugin):
    class Extra(UncondMask):
        """A renamed copy."""

        name = "uncond-copy"

        class Config(UncondMask.Config.__base__):
            type: Literal["uncond-copy"] = Field(default="uncond-copy", description="copy")

    reg = temp_plugin(_plugin_with(Extra))
    assert registry() is reg and "uncond-copy" in registry().names("mask_policy")


# --------------------------------------------------------------------------- failure isolation


def test_isolated_loading_disables_only_the_broken_plugin():
    reg = load_registry(extra=(RaisingPlugin, DupPlugin, _plugin_with(_NoDescription)), isolate=True)
    broken = reg.broken()
    assert set(broken) == {"RaisingPlugin", "DupPlugin", "P"}
    assert "raised in register_targets: RuntimeError('boom')" in broken["RaisingPlugin"]
    assert "duplicate mask_policy name 'uncond'" in broken["DupPlugin"]
    assert "fields without a description" in broken["P"]
    # the rest is intact, and the built-in keeps its name
    assert reg.entry("mask_policy", "uncond").plugin == "wamkit.components.masks"
    assert "nodesc" not in reg.names("mask_policy") and "future-proprio" in reg.names("target")
    with pytest.raises(KeyError, match="disabled plugins: .*RaisingPlugin"):
        reg.entry("target", "whatever")


def _dist(tmp_path, name: str, source: str):
    """A real installed distribution (dist-info on a path entry) whose wamkit entry point is the
    module ``wamkit_<name>`` with ``source``; returns the path entry."""
    site = tmp_path / "site"
    dist = site / f"wamkit_{name}-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: wamkit-{name}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[wamkit]\n{name} = wamkit_{name}\n")
    (site / f"wamkit_{name}.py").write_text(source)
    return site


def test_a_plugin_that_fails_to_import_is_listed_and_the_rest_keeps_working(tmp_path):
    import os
    import subprocess
    import sys

    site = _dist(tmp_path, "brokenplug", "raise ImportError('needs a library that is not installed')\n")
    env = {**os.environ, "PYTHONPATH": str(site), "HF_HUB_OFFLINE": "1"}

    def wamkit_cli(*args):
        return subprocess.run([sys.executable, "-m", "wamkit", *args], env=env, capture_output=True, text=True,
                              timeout=300)

    listed = wamkit_cli("plugins")
    assert listed.returncode == 1 and "wamkit plugins: disabled: brokenplug" in listed.stderr
    assert wamkit_cli("plugins", "--allow-disabled", "--json").returncode == 0
    assert "brokenplug 0.1  (wamkit_brokenplug, DISABLED)" in listed.stdout
    assert "failed to import: ImportError('needs a library that is not installed')" in listed.stdout
    assert "wamkit.components.masks" in listed.stdout and "testplugin" in listed.stdout
    check = wamkit_cli("check", "--preset", "mt-wam")
    assert check.returncode == 0 and check.stdout.startswith("ok: mt-wam")
    assert "warning: disabled: plugin 'brokenplug'" in check.stderr


BOOM = '''
from typing import Literal

from pydantic import Field

from wamkit.api import ComponentConfig, PredictionTarget, TargetConfig, TargetOutput, hookimpl


class Boom(PredictionTarget):
    """Fails inside its loss, as plugin code can at run time."""

    name = "boom"
    carrier = "action"

    class Config(TargetConfig):
        type: Literal["boom"] = Field(default="boom", description="fails")

    def head(self):
        return None

    def loss(self, prediction, batch):
        raise RuntimeError("kaboom")

    def example(self, batch_size, generator):
        raise RuntimeError("kaboom")


class BoomVector(Boom):
    """Returns a loss per sample instead of a scalar."""

    name = "boom-vector"

    class Config(TargetConfig):
        type: Literal["boom-vector"] = Field(default="boom-vector", description="a vector loss")

    def loss(self, prediction, batch):
        return TargetOutput(prediction.float().pow(2).flatten(1).mean(1))


@hookimpl
def register_targets(register):
    register(Boom)
    register(BoomVector)
'''


def _train_with_plugin(tmp_path, name: str, source: str, model=None, data=None, **train):
    """``run(*extra_args)`` of `wamkit train` (a subprocess) with plugin ``name`` installed from
    ``source`` and a tiny run on a tiny dataset (``model``/``data`` merged into the overlay)."""
    import os
    import subprocess
    import sys

    import yaml
    from model_helpers import run_overlay
    from wamkit.testing.datasets import write_tiny_dataset

    site = _dist(tmp_path, name, source)
    overlay = run_overlay(tmp_path, write_tiny_dataset(tmp_path / "tiny", episodes=2, frames=12), model,
                          steps=2, batch_size=2, **train)
    if data:
        cfg = yaml.safe_load(overlay.read_text())
        cfg["data"].update(data)
        overlay.write_text(yaml.safe_dump(cfg))
    env = {**os.environ, "PYTHONPATH": str(site), "HF_HUB_OFFLINE": "1"}

    def run(*extra, debug=False):
        argv = [sys.executable, "-m", "wamkit", *(["--debug"] if debug else []), "train", "--preset", "fast-wam",
                "--config", str(overlay), *extra]
        return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)

    return run


def test_an_error_inside_plugin_code_is_one_line_naming_plugin_component_and_path(tmp_path):
    run = _train_with_plugin(tmp_path, "boomplug", BOOM, {"targets": {"boom": {"type": "boom"}}})
    r = run()
    assert r.returncode == 3, r.stderr[-2000:]
    assert ("wamkit train: plugin 'boomplug' failed in target 'boom' (Boom.loss) at model.targets.boom: "
            "RuntimeError: kaboom") in r.stderr
    assert "Traceback" not in r.stderr
    assert [p.name for p in (tmp_path / "runs" / "fast-wam").iterdir()] == [".lock"]  # the failed start took its files
    r = run(debug=True)  # so the retry into the same folder is accepted (and fails the same way, with the traceback)
    assert r.returncode != 0 and "Traceback" in r.stderr and "kaboom" in r.stderr
    # a loss that is not a scalar: named where it is returned, not an "ambiguous Boolean" traceback later
    r = run("--set", "train.name=vector", "--set", "model.targets.boom={type: boom-vector}")
    assert r.returncode == 3, r.stderr[-2000:]
    assert ("wamkit: plugin error: plugin 'boomplug': target 'boom-vector' at model.targets.boom: loss() gave a "
            "torch.float32 tensor of shape (2,)") in r.stderr, r.stderr[-2000:]
    assert "Traceback" not in r.stderr


BOOM_FIELD = '''
from typing import Literal

from pydantic import Field

from wamkit.api import ComponentConfig, FieldProducer, hookimpl


class BoomField(FieldProducer):
    """Fails inside produce(), which runs in the data-loader workers."""

    name = "boom-field"

    class Config(ComponentConfig):
        type: Literal["boom-field"] = Field(default="boom-field", description="fails")

    def columns(self):
        return {"observation.state": [2]}

    def fields(self):
        return {"boom.value": (4,)}

    def produce(self, window, normalize):
        raise RuntimeError("kaboom in a worker")


@hookimpl
def register_field_producers(register):
    register(BoomField)
'''


def test_an_error_in_plugin_code_inside_a_loader_worker_names_the_plugin_too(tmp_path):
    run = _train_with_plugin(tmp_path, "boomfieldplug", BOOM_FIELD, data={"fields": {"bad": {"type": "boom-field"}}},
                             num_workers=1)
    r = run()
    assert r.returncode == 3, r.stderr[-2000:]
    assert ("wamkit train: plugin 'boomfieldplug' failed in field_producer 'boom-field' (BoomField.produce) at "
            "data.fields.bad: RuntimeError: kaboom in a worker (in a data-loader worker)") in r.stderr, r.stderr[-2000:]
    assert "Traceback" not in r.stderr


KINDS_BOOM = '''
from typing import Literal

import torch
from pydantic import Field

from wamkit.api import AttentionBackend, FittedCodec, FittedCodecConfig, MaskPattern, hookimpl
from wamkit_testplugin.sim import PointReach, PointReachEnv


def _fail(what):
    raise ValueError(f"kaboom in {what}")


class BoomAttention(AttentionBackend):
    name = "boom-attention"

    def __call__(self, q, k, v, mask):
        return _fail("attention")  # raised in a helper the method calls


class BoomPattern(MaskPattern):
    name = "boom_pattern"

    def block(self, query, key):
        raise RuntimeError("kaboom in a pattern")


class BoomCodec(FittedCodec):
    name = "boom-codec"

    class Config(FittedCodecConfig):
        type: Literal["boom-codec"] = Field(default="boom-codec", description="fails")

    @classmethod
    def fit(cls, config, video, log=print, holdout=None, progress=None):
        raise RuntimeError("kaboom in fit")

    def encode(self, video):
        raise NotImplementedError

    def decode(self, latents):
        raise NotImplementedError


class BoomEnv(PointReachEnv):
    def step(self, action):
        raise ValueError("kaboom in an env step")


class BoomSim(PointReach):
    """Its envs fail at the first step."""

    name = "boom-sim"

    @classmethod
    def make(cls, task, *, image_size, cameras, max_steps, lazy=True):
        return BoomEnv(task, image_size, max_steps, lazy)


@hookimpl
def register_attention_backends(register):
    register(BoomAttention)


@hookimpl
def register_mask_patterns(register):
    register(BoomPattern)


@hookimpl
def register_latent_codecs(register):
    register(BoomCodec)


@hookimpl
def register_simulators(register):
    register(BoomSim)
'''


def test_a_fault_in_an_extension_a_classmethod_or_a_helper_names_kind_and_path(tmp_path, monkeypatch):
    """Attention backends, mask patterns and simulators are named like components; a classmethod
    (``fit``) and a helper the method calls are attributed to the component whose method ran."""
    import argparse
    import importlib

    import torch

    from wamkit.cli.faults import plugin_fault
    from wamkit.core.registry import using_registry

    monkeypatch.syspath_prepend(str(_dist(tmp_path, "kindsplug", KINDS_BOOM)))
    importlib.invalidate_caches()
    reg = load_registry()
    mod = importlib.import_module("wamkit_kindsplug")

    def line(call, *sets, **extra):
        args = argparse.Namespace(command="train", preset="fast-wam", config=[], sets=list(sets), debug=False, **extra)
        with pytest.raises(Exception) as err:
            call()
        with using_registry(reg):
            return plugin_fault(err.value, reg, args)

    q = torch.zeros(1, 1, 2, 4)
    assert line(lambda: mod.BoomAttention()(q, q, q, None), "model.attention=boom-attention").startswith(
        "wamkit train: plugin 'kindsplug' failed in attention_backend 'boom-attention' (BoomAttention.__call__ -> "
        "_fail) at model.attention: ValueError: kaboom in attention")
    assert line(lambda: mod.BoomPattern().block(None, None),
                "model.mask_policy.extra_rules=['action -> ref: boom_pattern']").startswith(
        "wamkit train: plugin 'kindsplug' failed in mask_pattern 'boom_pattern' (BoomPattern.block) at "
        "model.mask_policy.extra_rules: RuntimeError: kaboom in a pattern")
    assert line(lambda: mod.BoomCodec.fit(None, None), "model.latent_codec={type: boom-codec}").startswith(
        "wamkit train: plugin 'kindsplug' failed in latent_codec 'boom-codec' (BoomCodec.fit) at model.latent_codec: "
        "RuntimeError: kaboom in fit")
    env = mod.BoomSim.make("point-near", image_size=(8, 8), cameras=(), max_steps=2)
    assert line(lambda: env.step(None), env="boom-sim").startswith(
        "wamkit train: plugin 'kindsplug' failed in simulator 'boom-sim' (BoomEnv.step) at --env boom-sim: "
        "ValueError: kaboom in an env step")


def test_a_fault_in_a_simulator_inside_an_eval_worker_is_one_line(tmp_path):
    """``wamkit eval`` runs episodes in worker processes and reports a ``ValueError`` itself: a
    plugin's error there still ends in the one line (exit 3), not the worker's traceback."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(_dist(tmp_path, "kindsplug", KINDS_BOOM)), "HF_HUB_OFFLINE": "1"}
    for workers in ("0", "1"):
        r = subprocess.run([sys.executable, "-m", "wamkit", "eval", "--env", "boom-sim", "--checkpoint", "expert",
                            "--episodes", "1", "--max-steps", "3", "--videos", "0", "--workers", workers,
                            "--out", str(tmp_path / f"eval-{workers}")],
                           env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 3, r.stderr[-2000:]
        where = " (in a worker process)" if workers == "1" else ""
        assert ("wamkit eval: plugin 'kindsplug' failed in simulator 'boom-sim' (BoomEnv.step) at --env boom-sim: "
                f"ValueError: kaboom in an env step{where}") in r.stderr, r.stderr[-2000:]
        assert "Traceback" not in r.stderr


def test_a_flow_target_or_fitted_codec_whose_config_lacks_the_protocols_fields_is_refused():
    """The core reads a flow target's ``shift`` / ``predict`` / ``sigma_min`` and a fitted codec's
    ``weights`` / ``fit``: their Config must derive from the protocol's config, and any target's from TargetConfig
    (its ``weight``), checked at registration."""
    from wamkit.components.codecs.conv_vae import ConvVAE
    from wamkit.components.targets import ActionFlowTarget
    from wamkit.core.interfaces import PredictionTarget

    class PlainFlow(ActionFlowTarget):
        name = "plain-flow"

        class Config(ComponentConfig):
            type: Literal["plain-flow"] = Field(default="plain-flow", description="x")

    class PlainCodec(ConvVAE):
        name = "plain-codec"

        class Config(ComponentConfig):
            type: Literal["plain-codec"] = Field(default="plain-codec", description="x")

    class NoWeight(PredictionTarget):  # a target that is no flow, its Config without `weight`
        name = "no-weight"
        carrier = "action"

        class Config(ComponentConfig):
            type: Literal["no-weight"] = Field(default="no-weight", description="x")

        def head(self):
            return None

        def loss(self, prediction, batch):
            return prediction

        def example(self, batch_size, generator):
            return None

    for cls, hook, base in ((NoWeight, "register_targets", "TargetConfig"), (PlainFlow, "register_targets", "FlowConfig"),
                            (PlainCodec, "register_latent_codecs", "FittedCodecConfig")):
        plugin = type("P", (), {hook: staticmethod(wamkit.hookimpl(lambda register, c=cls: register(c)))})
        with pytest.raises(PluginError, match=f"plugin 'P'.*Config must derive from wamkit.api.{base}"):
            load_registry(extra=(plugin,), entry_points=False)


def test_size_defaults_are_the_components_own_and_checked_where_declared():
    """The paper-size head of every stream target — the depth plugin's too — comes from
    ``StreamTarget.size_defaults``, not from a list in the core; a declaration that names an unknown
    size or field is refused at registration."""
    from wamkit.components.mtwam.streams import MotionTarget
    from wamkit.core.config.presets import resolve

    paper = ["model.size=paper", "model.latent_codec.path=/x", "model.text_encoder.path=/y"]
    cfg = resolve("mt-wam-depth", sets=paper + ["model.targets.motion.head_depth=3"])
    assert (cfg.model.targets["depth"].head_dim, cfg.model.targets["features"].head_heads) == (512, 16)
    assert cfg.model.targets["motion"].head_depth == 3  # explicit values win
    assert resolve("mt-wam-depth").model.targets["depth"].head_dim == 64

    for bad, message in [({"huge": {"head_dim": 1}}, r"size_defaults\['huge'\] names no size"),
                         ({"paper": {"head_width": 1}}, r"size_defaults\['paper'\] sets fields its Config does not "
                                                        r"have: head_width")]:
        cls = type("Sized", (MotionTarget,), {"name": "motion", "size_defaults": bad})  # its Config's type

        class P:
            @staticmethod
            @wamkit.hookimpl
            def register_targets(register, cls=cls):
                register(cls)

        with pytest.raises(PluginError, match=message):
            load_registry(extra=(P,), entry_points=False)


def test_a_text_encoder_that_gives_states_of_another_width_than_it_declares_is_named(tmp_path, monkeypatch):
    """``width_of`` (checked by ``check``) says 384, ``encode`` gives 7-wide states: the first prompt
    that reaches it is refused naming the plugin and ``model.text_encoder``, before anything is cached."""
    import torch

    from wamkit.api import ComponentConfig, TextEncoder
    from wamkit.core.config.presets import resolve
    from wamkit.core.plan import plan as make_plan
    from wamkit.runtime.train.pipeline import FrozenEncoders

    class NarrowText(TextEncoder):
        name, dim, max_len = "narrow-text", 384, 4

        class Config(ComponentConfig):
            type: Literal["narrow-text"] = Field(default="narrow-text", description="declares 384, gives 7")

        def __init__(self, config, ctx=None):
            super().__init__()
            self.config = config

        def encode(self, prompts):
            return torch.zeros(len(prompts), 4, 7), torch.ones(len(prompts), 4, dtype=torch.bool)

    plugin = type("narrowplug", (), {"register_text_encoders": staticmethod(
        wamkit.hookimpl(lambda register: register(NarrowText)))})
    reg = load_registry(extra=(plugin,))
    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path / "cache"))
    cfg = resolve("fast-wam", sets=["model.size=tiny", "model.text_encoder={type: narrow-text}", "model.dims.text_dim=384"],
                  reg=reg)
    enc = FrozenEncoders(cfg, torch.device("cpu"), make_plan(cfg, reg), reg)
    with pytest.raises(PluginError, match=r"plugin 'narrowplug': text_encoder 'narrow-text' at model.text_encoder: "
                                          r"encode\(\[prompt\]\) gave a context of a torch.float32 tensor of shape "
                                          r"\(1, 4, 7\), expected a floating \[1, L, 384\] tensor"):
        enc.prompt("push the puck")
    assert not list((tmp_path / "cache").rglob("*.safetensors"))


def test_what_an_attention_backend_mask_policy_codec_or_env_returns_is_checked_where_the_core_reads_it(tmp_path,
                                                                                                        monkeypatch):
    """A wrong return value (not a raise) from a plugin's attention backend, mask policy, latent codec or
    simulator env is one error naming the component and its config path, not a traceback deep in torch."""
    import numpy as np
    import torch

    from wamkit.core.attention import AttentionBackend, attention, current_backend, set_backend
    from wamkit.core.errors import PluginError
    from wamkit.runtime.eval.episode import run_episode
    from wamkit.runtime.eval.protocol import PolicyError
    from wamkit.testing.models import model_batch, tiny_model

    class HalfAttention(AttentionBackend):
        name = "half-attention"

        def __call__(self, q, k, v, mask):
            return q[..., : q.shape[-1] // 2]

    before = current_backend()
    set_backend(HalfAttention())
    try:
        q = torch.zeros(1, 3, 2, 8)  # [B, L, H, Dh]
        with pytest.raises(PluginError, match=r"attention_backend 'half-attention' at model.attention returned shape "
                                              r"\(1, 2, 3, 4\) .* expected \(1, 2, 3, 8\)"):
            attention(q, q, q)
    finally:
        set_backend(before)

    model = tiny_model("fast-wam")
    batch = model_batch(model)
    monkeypatch.setattr(model.asm.policy, "cond_noise_prob", lambda: torch.tensor([0.5, 0.5]))
    with pytest.raises(PluginError, match=r"mask_policy 'uncond' at model.mask_policy: cond_noise_prob\(\) gave "
                                          r".*\(Tensor\); expected a float in \[0, 1\]"):
        model.losses(batch)
    monkeypatch.setattr(model.inference_mode(), "sample", lambda *args: torch.zeros(2, 3))
    with pytest.raises(PluginError, match=r"inference_mode 'cached' \(chosen by model.mask_policy\) returned shape "
                                          r"\(2, 3\); expected the action chunk"):
        model.sample_actions(batch["latents"][:, :, :1], batch["text"], batch["proprio"], steps=2)

    from wamkit.core.config.presets import resolve
    from wamkit.runtime.train.pipeline import FrozenEncoders

    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path / "cache"))
    cfg = resolve("fast-wam", sets=["model.size=tiny", "model.dims.text_dim=384", "model.latent_codec={type: space-to-depth}"])
    enc = FrozenEncoders(cfg, torch.device("cpu"), model.asm)
    video = torch.zeros(1, 3, 5, 32, 32)
    assert enc.encode_video(video).shape[:2] == (1, enc.codec.channels)
    monkeypatch.setattr(enc.codec, "encode", lambda v: torch.zeros(1, enc.codec.channels, 1, 3, 3))
    with pytest.raises(PluginError, match=r"latent_codec 'space-to-depth' at model.latent_codec: encode\(\) of video "
                                          r"\(1, 3, 5, 32, 32\) gave torch.float32 \(1, \d+, 1, 3, 3\); expected"):
        enc.encode_video(video)

    from wamkit_testplugin.sim import PointReach, PointReachEnv

    class NoneEnv(PointReachEnv):
        def step(self, action):
            return None

    env = NoneEnv("point-near", (8, 8), 2, True)
    expert = PointReach.expert("point-near")
    with pytest.raises(PolicyError, match=r"env NoneEnv.step of point-near \(--env simulator\) returned NoneType at "
                                          r"step 1; a SimEnv's step gives \(observation, success, done\)"):
        run_episode(expert, env, "point-near", "clean", 0, 0, 2, False, np.shape(expert.act(env.reset(0)))[0])


LAMBDA_FIELD = BOOM_FIELD.replace(
    "    def produce(self, window, normalize):",
    "    def __init__(self, *args, **kwargs):\n"
    "        super().__init__(*args, **kwargs)\n"
    "        self.fn = lambda x: x  # a lambda does not pickle\n\n"
    "    def produce(self, window, normalize):")


def test_a_field_producer_that_does_not_pickle_is_one_line_with_loader_workers(tmp_path):
    run = _train_with_plugin(tmp_path, "lambdaplug", LAMBDA_FIELD, data={"fields": {"bad": {"type": "boom-field"}}},
                             num_workers=1)
    r = run()
    assert r.returncode == 3, r.stderr[-2000:]
    assert ("wamkit: plugin error: train.num_workers=1: the data-loader workers receive the dataset pickled, and it "
            "does not pickle (") in r.stderr and "set train.num_workers=0" in r.stderr, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
