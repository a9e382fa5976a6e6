"""The compiled fast path: ``torch.compile`` (inductor) of a model's repeated blocks.

*Regional* compilation: every :class:`wamkit.api.CompileRegion` (the Wan block
:class:`~wamkit.components.models.layers.WanBlock`, used by the video expert, the action expert
and the MT-WAM branch; any plugin's block may subclass it the same way) is compiled
on its own. Blocks of one shape share one compiled graph (inductor takes their parameters as
inputs), so a model compiles in seconds to tens of seconds instead of minutes, and the joint
attention, the plans and the losses between blocks stay eager Python.

Switched on by ``train.compile`` (training). Inference (``compile=True`` of
:func:`wamkit.load_policy`, ``wamkit eval --compile``) compiles more: :func:`compile_sampler` turns the
cached sampling loop into two whole graphs, the prefill and one denoising step. A compiler
fault at run time falls back to eager for the region that failed (dynamo's
``suppress_errors``), with one warning; a missing C++ compiler on the CPU is refused up front by
:func:`compiler_problem`.
"""

from __future__ import annotations

import functools
import shutil

from torch import nn


def regions(model: nn.Module) -> list[nn.Module]:
    """The modules of ``model`` that compile on their own (:class:`~wamkit.core.interfaces.CompileRegion`)."""
    from wamkit.core.interfaces import CompileRegion

    return [m for m in model.modules() if isinstance(m, CompileRegion)]


@functools.cache
def compiler_problem(device_type: str) -> str | None:
    """Why inductor cannot generate code for ``device_type`` here, or None."""
    if device_type == "cpu":
        from torch._inductor import config as ic

        names = [c for c in ic.cpp.cxx if c] or ["g++", "c++", "clang++"]
        if not any(shutil.which(c) for c in names):
            return f"no C++ compiler on PATH (tried {', '.join(names)}); inductor needs one to compile for the CPU"
        return None
    if device_type == "cuda":
        try:
            import triton  # noqa: F401
        except ImportError:
            return "the triton package is not installed; inductor needs it to compile for CUDA"
        return None
    return f"torch.compile is not set up for device type {device_type!r} here"


def compile_regions(model: nn.Module, device_type: str = "cpu", cpp_wrapper: bool | None = None) -> int:
    """Compile every region of ``model`` in place (idempotent); the number of regions.

    ``cpp_wrapper`` (default: on for the CPU) calls the generated code through inductor's C++
    wrapper, which removes most of the Python overhead that dominates small blocks (at the
    CPU default 186 vs 199 ms per training step) but takes about three times as long to compile."""
    problem = compiler_problem(device_type)
    if problem:
        raise RuntimeError(f"torch.compile: {problem}")
    import torch._dynamo
    import torch._inductor.config as ic

    torch._dynamo.config.suppress_errors = True  # a compiler fault runs that region eagerly, with a warning
    # one graph per block shape (token count, training or inference): static shapes compile to faster
    # kernels than dynamic ones here, and mt-wam's branch layers add shapes past dynamo's default of 8
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
    ic.cpp_wrapper = device_type == "cpu" if cpp_wrapper is None else cpp_wrapper
    found = regions(model)
    for m in found:
        if getattr(m, "_compiled_call_impl", None) is None:
            m.compile(dynamic=False)
    return len(found)


def compile_sampler(model: nn.Module, device_type: str = "cpu") -> None:
    """Compile a :class:`~wamkit.runtime.wam.WorldActionModel`'s cached action sampling as two
    whole graphs: the prefill (every non-action expert once, filling the KV caches) and one
    denoising step of the action expert against them (reused by every Euler step: the flow time
    is an input). No graph breaks (the per-geometry memos are keyed by plain tuples and filled by
    one eager replan first, the flow grid is plain floats, the action expert's text K/V are
    computed up front), so dispatch overhead — ~28 000 eager aten calls per replan at the CPU
    default — becomes inductor's fused kernels. Static shapes: a new batch size compiles again."""
    problem = compiler_problem(device_type)
    if problem:
        raise RuntimeError(f"torch.compile: {problem}")
    import torch
    import torch._inductor.config as ic

    torch._dynamo.config.suppress_errors = True
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
    ic.cpp_wrapper = device_type == "cpu"  # the C++ wrapper: ~1.3x less per-call overhead at this size
    model._compiled_sampler = (torch.compile(model.prefill, dynamic=False),
                               torch.compile(model.action_velocity_cached, dynamic=False))


def uncompile(model: nn.Module) -> None:
    """Back to eager for every region of ``model``."""
    for m in regions(model):
        m._compiled_call_impl = None
    model._compiled_sampler = None
