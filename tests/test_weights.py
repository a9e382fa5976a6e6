"""Checkpoints: strict Wan2.2 DiT loading, Fast-WAM imports in both layouts, atomic
saves, and the action-expert initialisation from the video expert."""

import json
import math
import os
import warnings

import pytest
import torch
from model_helpers import tiny_model
from safetensors.torch import load_file, save_file

from wamkit.core.weights import (CheckpointError, import_fastwam, init_action_expert_from_backbone, load_strict,
                                 resize_linear, save_atomic)


def load_wan22_dit(backbone, path):
    """The backbone's own pretrained loading (``Backbone.load_pretrained``) with ``checkpoint: path``."""
    backbone.config = backbone.config.model_copy(update={"checkpoint": str(path)})
    backbone.load_pretrained()
from wamkit.testing.reference import lerobot_fastwam

wan = pytest.importorskip("lerobot.policies.fastwam.wan")
warnings.filterwarnings("ignore", message=".*autocast.*")


def _wan_reference(model):
    """lerobot's WanVideoDiT, whose state dict is in the original Wan2.2 key layout."""
    return lerobot_fastwam(model.config.model.dims, model.asm.geometry, seed=3, wrap=False)[0]


def _write_sharded(sd, folder):
    """Two shards and an index, as Wan2.2 / diffusers checkpoints are laid out."""
    keys = sorted(sd)
    half = len(keys) // 2
    weight_map = {}
    for i, part in enumerate((keys[:half], keys[half:]), 1):
        name = f"diffusion_pytorch_model-0000{i}-of-00002.safetensors"
        save_file({k: sd[k].contiguous() for k in part}, str(folder / name))
        weight_map.update({k: name for k in part})
    (folder / "diffusion_pytorch_model.safetensors.index.json").write_text(json.dumps({"weight_map": weight_map}))


def test_wan22_dit_loads_strictly_from_original_layout(tmp_path):
    model = tiny_model()
    ref = _wan_reference(model)
    sd = ref.state_dict()
    assert "blocks.0.self_attn.norm_q.weight" in sd and "head.head.weight" in sd
    _write_sharded(sd, tmp_path)
    load_wan22_dit(model.backbone, tmp_path)
    ours = model.backbone.state_dict()
    assert set(ours) == set(sd)
    assert all(torch.equal(ours[k], sd[k]) for k in sd)


def test_wan22_dit_mismatch_is_reported_before_any_weight_changes(tmp_path):
    model = tiny_model()
    sd = dict(_wan_reference(model).state_dict())
    sd.pop("blocks.1.ffn.0.weight")
    sd["blocks.0.extra.weight"] = torch.zeros(2)
    sd["head.head.bias"] = torch.zeros(5)
    save_file({k: v.contiguous() for k, v in sd.items()}, str(tmp_path / "dit.safetensors"))
    before = {k: v.clone() for k, v in model.backbone.state_dict().items()}
    with pytest.raises(CheckpointError) as err:
        load_wan22_dit(model.backbone, tmp_path / "dit.safetensors")
    msg = str(err.value)
    assert "missing 1 key(s): blocks.1.ffn.0.weight" in msg
    assert "unexpected 1 key(s): blocks.0.extra.weight" in msg
    assert "shape of head.head.bias: checkpoint (5,), model (" in msg
    after = model.backbone.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_corrupt_checkpoint_is_named(tmp_path):
    path = tmp_path / "broken.safetensors"
    save_file({"a": torch.zeros(100)}, str(path))
    path.write_bytes(path.read_bytes()[:20])
    with pytest.raises(CheckpointError, match="broken.safetensors: not a readable safetensors file"):
        load_strict(torch.nn.Linear(2, 2), path)
    with pytest.raises(CheckpointError, match="no such file or folder"):
        load_strict(torch.nn.Linear(2, 2), tmp_path / "nope")


def _reference_mot(model):
    video, action, mot = lerobot_fastwam(model.config.model.dims, model.asm.geometry, seed=3)
    return mot.eval(), video, action


@pytest.mark.parametrize("layout", ["lerobot", "official"])
def test_fastwam_import_both_layouts(tmp_path, layout):
    model = tiny_model()
    mot, video, action = _reference_mot(model)
    proprio = torch.nn.Linear(model.asm.geometry.proprio_dim, model.config.model.dims.text_dim)
    sd = {}
    for k, v in mot.state_dict().items():
        if layout == "official" and k.startswith("layers."):  # mixtures.<name>.blocks.<i>.<rest>
            _, i, _, name, rest = k.split(".", 4)
            k = f"mixtures.{name}.blocks.{i}.{rest}"
        sd[("model.mot." if layout == "lerobot" else "mot.") + k] = v
    prefix = "model." if layout == "lerobot" else ""
    sd.update({f"{prefix}proprio_encoder.weight": proprio.weight, f"{prefix}proprio_encoder.bias": proprio.bias})
    save_file({k: v.detach().contiguous() for k, v in sd.items()}, str(tmp_path / "model.safetensors"))
    import_fastwam(model, tmp_path / "model.safetensors")
    assert torch.equal(model.proprio_encoder.weight, proprio.weight)
    assert torch.equal(model.action_expert.blocks[1].ffn[2].weight, action.blocks[1].ffn[2].weight)
    assert torch.equal(model.backbone.head.modulation, video.head.modulation)


def _lerobot_pretrained(folder, model):
    """A lerobot ``pretrained_model`` folder of a Fast-WAM policy: ``model.safetensors`` in the
    lerobot layout, and a normaliser processor's state beside it (its own .safetensors)."""
    mot, _, action = _reference_mot(model)
    folder.mkdir(parents=True, exist_ok=True)
    sd = {f"model.mot.{k}": v for k, v in mot.state_dict().items()}
    sd.update({"model.proprio_encoder.weight": torch.randn_like(model.proprio_encoder.weight),
               "model.proprio_encoder.bias": torch.randn_like(model.proprio_encoder.bias)})
    save_file({k: v.detach().contiguous() for k, v in sd.items()}, str(folder / "model.safetensors"))
    save_file({"action.count": torch.ones(1), "action.max": torch.ones(4)},
              str(folder / "policy_preprocessor_step_3_normalizer_processor.safetensors"))
    (folder / "config.json").write_text(json.dumps({"type": "fastwam"}))
    return action


def test_init_from_takes_a_lerobot_pretrained_folder_and_a_cached_repo_id(tmp_path, monkeypatch):
    from wamkit.core.config.presets import ConfigError
    from wamkit.core.config.presets import resolve as resolve_config
    from wamkit.core.plan import plan

    model = tiny_model()
    folder = tmp_path / "pretrained_model"
    action = _lerobot_pretrained(folder, model)
    import_fastwam(model, folder)  # the processor's state beside the weights is not read as a shard
    assert torch.equal(model.action_expert.blocks[1].ffn[2].weight, action.blocks[1].ffn[2].weight)
    # by repo id, from the HF hub cache the way `hf download` leaves a model repo
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    snap = tmp_path / "hub" / "models--someone--fastwam-tiny" / "snapshots" / "abc123"
    snap.parent.parent.joinpath("refs").mkdir(parents=True)
    (snap.parent.parent / "refs" / "main").write_text("abc123")
    import shutil

    shutil.copytree(folder, snap)
    sets = ["model.size=tiny", "model.dims.text_dim=384", "model.targets.video.predict=velocity",
            "model.init_from=someone/fastwam-tiny"]
    cfg = resolve_config("fast-wam", sets=sets)
    assert cfg.model.init_from == str(snap)
    plan(cfg)  # what check runs: a Fast-WAM checkpoint in the lerobot layout
    with pytest.raises(ConfigError, match=r"model.init_from: no such folder, and no model repo 'someone/other' in "
                                          r"the HF hub cache \(looked in .*models--someone--other\)"):
        plan(resolve_config("fast-wam", sets=[*sets[:-1], "model.init_from=someone/other"]))


def test_a_checkpoint_of_another_size_says_which_profile_builds_it(tmp_path):
    folder = tmp_path / "pretrained_model"
    _lerobot_pretrained(folder, tiny_model())  # tiny experts
    cpu = tiny_model("fast-wam", "model.size=cpu", "model.dims.text_dim=384", perturb=False)
    with pytest.raises(CheckpointError) as exc:
        import_fastwam(cpu, folder)
    assert str(exc.value).splitlines()[-1] == ("  the checkpoint holds a video expert 32 wide x 4 blocks, action "
                                                "expert 16 wide: set model.size=tiny")


def test_fastwam_import_refuses_unknown_keys(tmp_path):
    model = tiny_model()
    save_file({"optimizer.state": torch.zeros(1)}, str(tmp_path / "x.safetensors"))
    with pytest.raises(CheckpointError, match="keys of no known Fast-WAM layout: optimizer.state"):
        import_fastwam(model, tmp_path / "x.safetensors")


def test_save_atomic_leaves_no_temp_files(tmp_path):
    save_atomic({"w": torch.ones(3)}, tmp_path / "m.safetensors", {"step": "3"})
    assert os.listdir(tmp_path) == ["m.safetensors"]
    assert torch.equal(load_file(str(tmp_path / "m.safetensors"))["w"], torch.ones(3))


def test_resize_linear_align_corners():
    t = torch.tensor([[0.0, 3.0], [6.0, 9.0]])
    out = resize_linear(t, (3, 4))
    assert torch.allclose(out[0], torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=torch.float64))
    assert torch.allclose(out[:, 0], torch.tensor([0.0, 3.0, 6.0], dtype=torch.float64))


def test_action_expert_init_interpolates_with_fan_in_scaling():
    model = tiny_model()
    video = {k: v.clone() for k, v in model.backbone.state_dict().items()}
    head_before = model.action_expert.head.weight.clone()
    done = init_action_expert_from_backbone(model.action_expert, video)
    ae = model.action_expert.state_dict()
    assert not any(k.startswith(("action_encoder.", "head.")) for k in done)
    assert torch.equal(model.action_expert.head.weight, head_before)
    d = model.config.model.dims
    # q: [attn, D_v] -> [attn, D_a]: input dim shrank → × sqrt(D_v / D_a)
    q = "blocks.0.self_attn.q.weight"
    want = resize_linear(video[q], tuple(ae[q].shape)) * math.sqrt(d.hidden_dim / d.action_hidden_dim)
    assert torch.allclose(ae[q].double(), want, atol=1e-6)
    # o: [D_v, attn] -> [D_a, attn]: only the output dim changes → no scaling
    o = "blocks.0.self_attn.o.weight"
    assert torch.allclose(ae[o].double(), resize_linear(video[o], tuple(ae[o].shape)), atol=1e-6)
    # modulation (1, 6, D) is scaled too (3 dims, last resized); norm_q (attn width) is copied
    m = "blocks.2.modulation"
    assert torch.allclose(ae[m].double(), resize_linear(video[m], tuple(ae[m].shape))
                          * math.sqrt(d.hidden_dim / d.action_hidden_dim), atol=1e-6)
    assert torch.equal(ae["blocks.0.self_attn.norm_q.weight"], video["blocks.0.self_attn.norm_q.weight"])


def test_config_checkpoint_loads_backbone_then_interpolates_action_expert(tmp_path):
    from model_helpers import TINY

    from wamkit.core.config.presets import resolve
    from wamkit.runtime.wam import WorldActionModel

    sd = _wan_reference(tiny_model()).state_dict()
    save_file({k: v.contiguous() for k, v in sd.items()}, str(tmp_path / "wan.safetensors"))
    cfg = resolve("fast-wam", sets=[*TINY, f"model.backbone.checkpoint={tmp_path / 'wan.safetensors'}",
                                    "model.action_expert.init=from-backbone", "model.targets.video.predict=velocity"])
    model = WorldActionModel(cfg)
    assert torch.equal(model.backbone.blocks[0].ffn[0].bias, sd["blocks.0.ffn.0.bias"])
    want = resize_linear(sd["blocks.0.ffn.0.bias"], (cfg.model.dims.action_ffn_dim,))
    assert torch.allclose(model.action_expert.blocks[0].ffn[0].bias.double(), want, atol=1e-6)
