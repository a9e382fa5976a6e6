"""MT-WAM: the branch, its streams, the structured mask, the motion KV cache, isolation."""

import pytest
import torch
from model_helpers import MTWAM, stand_in_registry, stream_batch, tiny_batch, tiny_model

from wamkit.core.masks import groups_seen_by


@pytest.fixture(scope="module")
def reg():
    with stand_in_registry() as r:
        yield r


def _model(reg, *sets, seed=0, perturb=True):
    return tiny_model("mt-wam", *MTWAM, *sets, seed=seed, perturb=perturb)


def test_layout_and_mask_truth_table(reg):
    m = _model(reg)
    lay = m.layout
    assert lay.names == ["ref_branch", "ref_action", "video", "action", "motion", "feature"]
    fork = m.branch.fork_layer
    assert fork == 4 - round(4 / 3) and lay["motion"].layers == (fork, 4) == lay["feature"].layers
    seen = {g: set(groups_seen_by(m.mask, lay, g)) for g in lay.names}
    assert seen == {
        "ref_branch": {"ref_branch", "ref_action"}, "ref_action": {"ref_branch", "ref_action"},
        "video": {"ref_branch", "ref_action", "video"},
        "action": {"ref_action", "action", "motion"},
        "motion": {"ref_branch", "motion"}, "feature": {"ref_branch", "feature"},
    }
    assert lay.for_inference().names == ["ref_branch", "ref_action", "action", "motion"]


def test_branch_hot_start_and_stream_ffns(reg):
    m = _model(reg, perturb=False)
    b, bb = m.branch, m.backbone
    for i, block in enumerate(b.blocks):
        src = bb.blocks[b.fork_layer + i]
        assert torch.equal(block.self_attn.q.weight, src.self_attn.q.weight)
        assert block.self_attn.q.weight.data_ptr() != src.self_attn.q.weight.data_ptr()  # a copy, not shared
        for s in ("motion", "feature"):
            assert torch.equal(block.ffn.experts[s][0].weight, src.ffn[0].weight)
        assert not hasattr(block, "cross_attn")
    assert not torch.equal(b.stream_embeddings["motion"], b.stream_embeddings["feature"])


def test_motion_cache_equals_full_pass(reg):
    m = _model(reg)
    batch = tiny_batch(m)
    g = m.asm.geometry
    ref, fut = batch["latents"][:, :, :g.ref_frames], batch["latents"][:, :, g.ref_frames:]
    ctx = m.context(batch["text"], batch["proprio"])
    t_v, t_a = torch.tensor([300.0, 800.0]), torch.tensor([500.0, 60.0])
    with torch.no_grad():
        _, full = m.velocities_full(ref, fut, t_v, batch["actions"], t_a, ctx)
        cache = m.prefill(ref, ctx)
        cached = m.action_velocity_cached(batch["actions"], t_a, ctx, cache)
    assert cache.groups[0] == ("ref_branch", "ref_action")
    assert cache.groups[-1] == ("ref_branch", "ref_action", "motion")  # the motion KV cache
    assert (cached - full).abs().max().item() <= 1e-6


def test_isolation_future_video_changes_only_the_video_loss(reg):
    m = _model(reg)
    batch = stream_batch(m, tiny_batch(m))
    a = m.losses(batch, torch.Generator().manual_seed(2))[1]
    lat = batch["latents"].clone()
    lat[:, :, m.asm.geometry.ref_frames:] += 3.0  # only the future (noisy) latents change
    b = m.losses({**batch, "latents": lat}, torch.Generator().manual_seed(2))[1]
    for name in ("action", "motion", "features"):
        assert torch.equal(a[name].loss, b[name].loss), name
    assert not torch.equal(a["video"].loss, b["video"].loss)


def test_every_loss_has_gradients_to_its_parts(reg):
    m = _model(reg).train()
    total, outs = m.losses(stream_batch(m, tiny_batch(m)), torch.Generator().manual_seed(0))
    assert set(outs) == {"video", "action", "motion", "features"}
    total.backward()
    dead = [n for n, p in m.named_parameters() if p.grad is None or not p.grad.any()]
    assert dead == []


def test_actions_read_features_ablation(reg):
    m = _model(reg, "model.targets.features.action_reads=true")
    assert "feature" in groups_seen_by(m.mask, m.layout, "action")
    assert "feature" in m.layout.for_inference()


def test_branch_depth_and_missing_branch(reg):
    from wamkit.core.config.presets import ConfigError

    assert _model(reg, "model.branch.depth=3").branch.fork_layer == 1
    with pytest.raises(ConfigError, match="adds the branch stream 'motion', which needs model.branch"):
        tiny_model("mt-wam", *MTWAM, "model.branch=null")
    with pytest.raises(ConfigError, match="model.targets.motion.teacher: 'nope' is not a key of model.teachers"):
        tiny_model("mt-wam", *MTWAM, "model.targets.motion.teacher=nope")


def test_check_refuses_teachers_that_do_not_fit_their_targets():
    """The teacher's declared outputs meet the target's needs at plan time (``wamkit check``),
    not when training builds the teachers; two streams of one name are refused by path."""
    from wamkit.core.config.presets import ConfigError, resolve
    from wamkit.core.plan import plan

    def problems(*sets):
        with pytest.raises(ConfigError) as exc:
            plan(resolve("mt-wam", sets=list(sets)))
        return exc.value.lines

    assert problems("model.targets.features.grid=[8, 8]") == [
        "model.teachers.features: gives features (1, 16, 112), target model.targets.features needs (1, 64, 112) "
        "(horizon = 1 future latent frame(s), grid (8, 8))"]
    assert problems("model.teachers.features.image_size=[60, 60]") == [
        "model.teachers.features: `image_size` (60, 60) must be multiples of stage 5's stride 16"]
    assert problems("model.teachers.tracker.grid=[4, 4]")[0].startswith("model.teachers.tracker: gives tracks (1, 16, 2)")
    assert problems("model.targets.again={type: motion, teacher: tracker}") == [
        "model.targets.again: adds the token group 'motion', which model.targets.motion adds already (give one of "
        "them another stream name)"]
