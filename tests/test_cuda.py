"""The CUDA paths — bf16 autocast training passes and SDPA's fused attention kernels — agree with
the float32 CPU reference. Runs wherever CUDA is present; skipped with the reason otherwise."""

from __future__ import annotations

import pytest
import torch
from model_helpers import tiny_batch, tiny_model

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")


@pytest.mark.parametrize("preset", ["fast-wam", "mt-wam"])
def test_bf16_autocast_losses_and_gradients_follow_the_fp32_cpu_pass(preset):
    model = tiny_model(preset).train()
    batch = tiny_batch(model, batch_size=2)
    loss_cpu, _ = model.losses(batch, torch.Generator().manual_seed(0))
    loss_cpu.backward()
    grads_cpu = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    model.zero_grad(set_to_none=True)
    gpu = model.cuda()
    cuda_batch = {k: v.cuda() if torch.is_tensor(v) else v for k, v in batch.items()}
    with torch.autocast("cuda", dtype=torch.bfloat16):
        loss_gpu, _ = gpu.losses(cuda_batch, torch.Generator().manual_seed(0))
    loss_gpu.backward()
    assert torch.isfinite(loss_gpu)
    assert abs(loss_gpu.item() - loss_cpu.item()) <= 0.05 * abs(loss_cpu.item()) + 1e-3
    for n, g in grads_cpu.items():
        cos = torch.nn.functional.cosine_similarity(g.flatten(), gpu.get_parameter(n).grad.float().cpu().flatten(), 0)
        assert g.abs().max() < 1e-8 or cos > 0.95, n


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_sdpa_on_cuda_with_a_structured_mask_equals_the_math_reference(dtype):
    from wamkit.core import attention as attn

    model = tiny_model("mt-wam")
    gen = torch.Generator().manual_seed(0)
    s = model.layout.total
    q, k, v = (torch.randn(2, s, model.backbone.num_heads, model.backbone.head_dim, generator=gen) for _ in range(3))
    mask = model.mask
    want = attn._math(*(t.transpose(1, 2) for t in (q, k, v)), mask).transpose(1, 2).flatten(2)
    got = attn.attention(q.cuda().to(dtype), k.cuda().to(dtype), v.cuda().to(dtype), mask.cuda(), fp32=False)
    tol = 1e-4 if dtype == torch.float32 else 3e-2
    torch.testing.assert_close(got.float().cpu(), want, rtol=tol, atol=tol)
