"""The compiled fast path (``train.compile``, ``load_policy(compile=True)``): every transformer
block runs as inductor code and equals eager within float tolerance — forward and backward, both
halves around the joint attention. A cold compile costs ~30 s here, so the numerics are checked
on one block; ``test_eval.py`` checks that the trainer and the policy compile every block of a
real model."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from wamkit.components.models.layers import WanBlock
from wamkit.runtime import compiled

pytestmark = pytest.mark.skipif(compiled.compiler_problem("cpu") is not None,
                                reason=f"inductor cannot compile here: {compiled.compiler_problem('cpu')}")


def _block_pass(blocks: nn.Module, x, t_mod, freqs, context):
    """Both halves of the block, with a stand-in attention between them; output and grads."""
    x = x.clone().requires_grad_(True)
    q, k, v, pending = blocks[0]("pre", x, t_mod, freqs)
    attn = torch.softmax(q.transpose(1, 2) @ k.transpose(1, 2).transpose(-1, -2), -1) @ v.transpose(1, 2)
    out = blocks[0]("post", attn.transpose(1, 2).flatten(2), pending, context)
    (out.square().mean() + q.mean()).backward()
    return out.detach(), {"x": x.grad, **{n: p.grad for n, p in blocks.named_parameters()}}


def test_a_compiled_block_equals_eager_forward_and_backward():
    torch.manual_seed(0)
    eager = nn.ModuleList([WanBlock(32, 2, 16, 64)])
    fast = copy.deepcopy(eager)
    gen = torch.Generator().manual_seed(1)
    x, t_mod = torch.randn(2, 24, 32, generator=gen), torch.randn(2, 24, 6, 32, generator=gen)
    angles = torch.rand(24, 8, generator=gen) * 6.28
    freqs = torch.polar(torch.ones_like(angles), angles)  # complex rotations, as rope_table gives them
    context = torch.randn(2, 5, 32, generator=gen)
    want_out, want_grads = _block_pass(eager, x, t_mod, freqs, context)

    assert compiled.compile_regions(fast, "cpu", cpp_wrapper=False) == 1  # the same kernels, built faster
    got_out, got_grads = _block_pass(fast, x, t_mod, freqs, context)
    torch.testing.assert_close(got_out, want_out, rtol=1e-4, atol=1e-5)
    assert got_grads.keys() == want_grads.keys()
    for name, g in got_grads.items():
        torch.testing.assert_close(g, want_grads[name], rtol=1e-3, atol=1e-5, msg=lambda m: f"{name}: {m}")
    assert fast[0]._compiled_call_impl is not None
    compiled.uncompile(fast)
    assert fast[0]._compiled_call_impl is None


def test_train_compile_is_refused_without_a_cpp_compiler(monkeypatch, tmp_path):
    import torch._inductor.config as ic

    from wamkit.core.config.presets import resolve
    from wamkit.runtime.train.trainer import RunRefused, Trainer

    compiled.compiler_problem.cache_clear()
    monkeypatch.setenv("PATH", str(tmp_path))
    try:
        cfg = resolve("fast-wam", sets=["model.size=tiny", "train.compile=true", f"train.run_dir={tmp_path}"])
        with ic.patch({"cpp.cxx": (None, "no-such-cxx")}), \
                pytest.raises(RunRefused, match=r"train.compile: true, but no C\+\+ compiler on PATH .*no-such-cxx"):
            Trainer(cfg, tmp_path / "run")
    finally:
        compiled.compiler_problem.cache_clear()
