"""Presets, precedence, size profiles and error lines."""

import pytest
import yaml

from wamkit.core.config.dims import SIZES
from wamkit.core.config.presets import ConfigError, compose, deep_merge, dump_yaml, resolve, validate
from wamkit.core.registry import registry

PAPER_PATHS = ["model.latent_codec.path=/unused/vae", "model.text_encoder.path=/unused/umt5"]  # validated, not loaded


def test_builtin_presets_validate():
    names = registry().names("preset")
    assert {"fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"} <= set(names)
    for name in names:
        cfg = resolve(name)
        assert cfg.name == name


def test_extends_chain_merges():
    cfg = resolve("mt-wam")
    assert cfg.model.mask_policy.type == "mt-wam"            # own value
    assert set(cfg.model.targets) == {"video", "action", "motion", "features"}  # video/action from fast-wam
    assert cfg.model.targets["motion"].weight == 0.5 and cfg.model.targets["features"].weight == 0.25
    assert cfg.model.targets["action"].weight == 1.0


def test_precedence_defaults_preset_file_set(tmp_path):
    overlay = tmp_path / "o.yaml"
    overlay.write_text("train: {lr: 2.0e-4, steps: 50}\nmodel: {targets: {video: {weight: 0.5}}}\n")
    base = resolve("fast-wam")
    assert base.train.lr == 3e-4 and base.train.steps == 800           # preset over component defaults
    assert base.train.betas == (0.9, 0.95)                               # component defaults
    cfg = resolve("fast-wam", [overlay])
    assert cfg.train.lr == 2e-4 and cfg.model.targets["video"].weight == 0.5   # file over preset
    cfg = resolve("fast-wam", [overlay], ["train.lr=1e-3", "model.targets.video.weight=0.25"])
    assert cfg.train.lr == 1e-3 and cfg.train.steps == 50                # --set over file
    assert cfg.model.targets["video"].weight == 0.25


def test_size_profile_and_explicit_dims():
    paper = resolve("fast-wam", sets=["model.size=paper", *PAPER_PATHS]).model.dims
    assert (paper.hidden_dim, paper.num_layers, paper.num_heads, paper.head_dim, paper.ffn_dim) == (3072, 30, 24, 128, 14336)
    assert paper.action_hidden_dim == 1024 and paper.attn_dim == 3072
    mixed = resolve("fast-wam", sets=["model.size=paper", "model.dims.num_layers=2", *PAPER_PATHS]).model.dims
    assert mixed.num_layers == 2 and mixed.hidden_dim == 3072
    assert resolve("fast-wam").model.dims.hidden_dim == SIZES["cpu"]["hidden_dim"]


def test_null_drops_an_inherited_target_and_type_change_replaces():
    cfg = resolve("fast-wam", sets=["model.targets.video=null"])
    assert set(cfg.model.targets) == {"action"}
    merged = deep_merge({"p": {"type": "idm", "cond_noise_prob": 0.3}}, {"p": {"type": "uncond"}})
    assert merged == {"p": {"type": "uncond"}}
    merged = deep_merge({"p": {"type": "idm", "cond_noise_prob": 0.3}}, {"p": {"extra_rules": []}})
    assert merged == {"p": {"type": "idm", "cond_noise_prob": 0.3, "extra_rules": []}}


def _errors(**kw):
    with pytest.raises(ConfigError) as err:
        resolve(**kw)
    return err.value.lines


def test_error_lines_name_path_and_allowed_values():
    lines = _errors(preset="mt-wam", sets=["model.nonexistent=1"])
    assert lines == ["model.nonexistent: unknown field (allowed: size, dims, targets, teachers, init_from, attention, backbone, action_expert, "
                     "branch, mask_policy, latent_codec, text_encoder)"]
    lines = _errors(preset="mt-wam", sets=["model.mask_policy.type=bogus"])
    assert lines == ["model.mask_policy.type: unknown mask_policy 'bogus' (allowed: idm, joint, mt-wam, no-future, uncond, uncond-midpoint)"]
    lines = _errors(preset="mt-wam", sets=["model.targets.video.type=bogus"])
    assert lines[0].startswith("model.targets.video.type: unknown target 'bogus' (allowed: action-flow,")
    lines = _errors(preset="mt-wam", sets=["model.size=huge"])
    assert lines == ["model.size: invalid value 'huge' (allowed: 'tiny', 'cpu', 'paper')"]
    lines = _errors(preset="mt-wam", sets=["train.lr=-1", "model.mask_policy.bogus=1"])
    assert "train.lr: must be greater than 0 (got -1)" in lines
    assert any(l.startswith("model.mask_policy.bogus: unknown field (allowed: extra_rules, type)") for l in lines)
    assert _errors(preset="nope") == ["preset: unknown preset 'nope' (allowed: " + ", ".join(registry().names("preset")) + ")"]


def test_unregistered_slot_and_yaml_spacing():
    from wamkit.core.registry import Registry

    with pytest.raises(ConfigError) as err:
        validate({"model": {"backbone": {"type": "x"}}}, Registry())  # a registry with nothing in it
    assert err.value.lines == ["model.backbone: no backbone plugin is registered"]
    with pytest.raises(ConfigError, match="needs a space after ':'"):
        resolve("fast-wam", sets=["model.mask_policy={type:idm}"])


def test_geometry_errors_name_the_field():
    from wamkit.core.plan import plan

    with pytest.raises(ConfigError, match=r"data.image_size: 40x40 per camera .*spatial factor 8"):
        plan(resolve("fast-wam", sets=["data.image_size=[40, 40]"]), encoders=False)


def test_geometry_follows_the_component_configs():
    """Codec factors and the backbone patch come from their configs, not class defaults."""
    from wamkit.core.plan import geometry

    base = geometry(resolve("fast-wam", sets=["model.latent_codec={type: space-to-depth}"]))
    assert (base.latent_channels, base.grid) == (768, (4, 8))
    g = geometry(resolve("fast-wam", sets=["model.latent_codec={type: space-to-depth, spatial_factor: 4}"]))
    assert (g.latent_channels, g.grid, g.frame_tokens) == (192, (8, 16), 128)
    g = geometry(resolve("fast-wam", sets=["model.latent_codec={type: space-to-depth, temporal_factor: 2}"]))
    assert (g.latent_channels, g.future_frames) == (384, 2)
    g = geometry(resolve("fast-wam", sets=["model.latent_codec={type: space-to-depth}", "model.backbone.patch=[1, 4, 4]"]))
    assert g.grid == (2, 4)
    with pytest.raises(ConfigError, match=r"data.num_frames: .*temporal factor"):
        geometry(resolve("fast-wam", sets=["model.latent_codec={type: space-to-depth, temporal_factor: 3}"]))


def test_text_width_is_checked_against_the_encoder():
    from wamkit.core.plan import check_encoders

    with pytest.raises(ConfigError, match=r"model.dims.text_dim: 4096, but model.text_encoder \('minilm'\) gives 384"):
        check_encoders(resolve("fast-wam", sets=["model.text_encoder={type: minilm}", "model.dims.text_dim=4096"]))
    check_encoders(resolve("fast-wam", sets=["model.text_encoder={type: minilm}"]))


def test_pretrained_backbone_keeps_velocity(tmp_path):
    from wamkit.core.plan import plan

    cfg = ["model.backbone.checkpoint=/nowhere/wan.safetensors"]
    with pytest.raises(ConfigError, match=r"model.targets.video.predict: 'residual', .*predict=velocity"):
        plan(resolve("fast-wam", sets=cfg + ["model.targets.video.predict=residual"]), encoders=False)
    plan(resolve("fast-wam", sets=cfg + ["model.targets.video.predict=velocity"]), encoders=False)


def test_bad_mask_rule_is_a_config_error():
    lines = _errors(preset="fast-wam", sets=["model.mask_policy.extra_rules=['action -> video: sideways']"])
    assert lines[0].startswith("model.mask_policy.extra_rules: unknown mask pattern 'sideways'")


def test_extends_cycle(temp_plugin):
    import wamkit

    class Cyclic:
        @staticmethod
        @wamkit.hookimpl
        def register_presets(register):
            register({"name": "a", "extends": "b"})
            register({"name": "b", "extends": "a"})

    temp_plugin(Cyclic)
    with pytest.raises(ConfigError, match="preset cycle a -> b -> a"):
        resolve("a")


def test_resolved_yaml_round_trips():
    cfg = resolve("mt-wam", sets=["model.size=paper", *PAPER_PATHS])
    again = validate(yaml.safe_load(dump_yaml(cfg)))
    assert again == cfg


def test_invalid_yaml_file_is_reported(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml: invalid YAML"):
        compose("fast-wam", [bad])
