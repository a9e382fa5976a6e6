"""Contract checks that run a component where the core runs it: inside a tiny
:class:`~wamkit.runtime.wam.WorldActionModel`, fed by the real batch encoder.

A *composition* is a built-in base preset (:data:`BASES`) with the component put in its slot
(for a target, added beside the others; for a teacher or a field producer, added under its
own key) unless the base uses it already, plus every preset of the component's own plugin that
uses it. Each composition is
run once per :class:`~wamkit.testing.contracts.ContractEnv` (components that share one share
the result):

1. ``plan()`` at the tiny size (a substitution that does not plan is skipped, as long as the
   component plans somewhere);
2. a raw window batch (video, pads, actions, proprio, prompts, depth and producer fields as the
   data loader gives them) through :class:`~wamkit.runtime.train.pipeline.BatchEncoder`: the
   codec, the text encoder, the teachers and ``from_teacher`` as training calls them;
3. ``losses()`` → ``backward()``: finite, every trainable parameter gets a non-zero gradient (the
   backbone's excepted where no target reads its output: a mask policy without future video
   drops the base's video target);
4. ``sample_actions()`` in the policy's inference mode: right shape, finite, the same under
   one seed; ``sample_video()`` (``world``, or ``joint`` for joint policies);
5. for cached and two-stage modes (and their subclasses), the cached action velocity equals the
   full masked pass.
"""

from __future__ import annotations

import inspect
import os
from contextlib import contextmanager
from typing import Any

import torch

from wamkit.core.component import Component
from wamkit.core.config.presets import compose, validate
from wamkit.core.config.schema import POOLS, SLOTS
from wamkit.core.errors import ConfigError
from wamkit.runtime.inference import CachedMode, TwoStageMode
from wamkit.testing.failures import fail as _fail

TINY_SETS = ("model.size=tiny", "model.backbone.init=random", "model.action_expert.init=random",
             "data.image_size=[64, 64]", "data.num_frames=17", "data.cache_latents=false",
             "data.cache_teachers=false")
"""What makes a base preset tiny: the contract size profile, random weights, 64 px, 17 frames."""

BASES: dict[str, tuple[str, ...]] = {
    "backbone": ("fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"),
    "action_expert": ("fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"),
    "target": ("fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"),
    "branch": ("mt-wam",),
    "mask_policy": ("fast-wam", "mt-wam"),
    "latent_codec": ("fast-wam", "mt-wam"),
    "text_encoder": ("fast-wam",),
    "teacher": ("mt-wam",),
    "field_producer": ("fast-wam",),
}
"""Built-in presets each kind is substituted into (one of every inference mode for the model kinds)."""


# --------------------------------------------------------------------------- signatures


def interface_of(cls: type[Component]) -> list[type]:
    """The core's interface classes ``cls`` implements (the bases that define its kind)."""
    from wamkit.core import inputs, interfaces

    mods = {interfaces.__name__, inputs.__name__}
    return [b for b in cls.__mro__[1:] if b.__module__ in mods and b is not Component]


def check_signatures(cls, env):
    """Every interface method ``cls`` overrides takes the arguments the interface declares, in
    its order (the core calls them positionally, optional ones included)."""
    problems = []
    for base in interface_of(cls):
        for name, want in vars(base).items():
            if name.startswith("_") or not callable(want) or isinstance(want, (classmethod, staticmethod, property)):
                continue
            got = getattr(cls, name, None)
            if got is None or got is want or getattr(got, "__isabstractmethod__", False):
                continue
            w = inspect.signature(want)
            params = [p for p in w.parameters.values() if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
            kw = {p.name: None for p in w.parameters.values() if p.kind == p.KEYWORD_ONLY}
            try:
                inspect.signature(got).bind(*[None] * len(params), **kw)
            except TypeError as exc:
                problems.append(f"{name}{inspect.signature(got)} cannot take the core's call "
                                f"{base.__name__}.{name}{w} ({exc})")
    if problems:
        _fail(cls, "; ".join(problems))


# --------------------------------------------------------------------------- compositions


def compositions(cls: type[Component], env) -> list[tuple[str, dict[str, Any]]]:
    """``(label, raw config mapping)`` of every composition ``cls`` is run in."""
    reg = env.registry
    if cls.kind == "attention_backend":  # no config of its own: the model's kernel
        return [("fast-wam with it as model.attention",
                 compose("fast-wam", sets=(*TINY_SETS, f"model.attention={cls.name}"), reg=reg))]
    comp = env.config(cls).model_dump(mode="json")
    out = []
    for base in BASES.get(cls.kind, ()):
        data = compose(base, sets=TINY_SETS, reg=reg)
        m = data["model"]
        if _uses(data, cls):  # the base wires it already (e.g. a target with its teacher)
            out.append((base, data))
            continue
        if cls.kind in SLOTS:
            replaced = m.get(_slot(cls.kind))
            m[_slot(cls.kind)] = comp
            if cls.kind == "mask_policy":  # the base's targets this policy lays out no carrier for leave
                _drop_uncarried(data, replaced, comp, reg)
            if cls.kind == "text_encoder":  # the model's text width follows the encoder's
                m.setdefault("dims", {})["text_dim"] = cls.width_of(env.config(cls))
        else:  # a named instance beside the base's own (a target under its own name)
            key = cls.name if cls.kind == "target" else f"contract-{cls.name}"
            _pool(data, cls.kind, create=True)[key] = comp
            if getattr(cls, "inputs", "rgb") == "depth":  # a depth teacher needs depth frames
                data["data"]["depth"] = True
        out.append((f"{base} with it in place", data))
    plugin = reg.entry(cls.kind, cls.name).plugin
    for entry in reg.entries("preset"):
        if entry.plugin != plugin or entry.name in {b for bases in BASES.values() for b in bases}:
            continue
        data = compose(entry.name, sets=TINY_SETS, reg=reg)
        if _uses(data, cls):
            out.append((f"preset {entry.name}", data))
    return out


def _drop_uncarried(data: dict, old: dict | None, new: dict, reg) -> None:
    """Remove from ``data`` the targets whose carrier the replaced mask policy ``old`` laid out and
    ``new`` does not (the no-world-model control in a base with a video target: the video target
    goes, the composition tests the rest)."""
    from wamkit.core.component import BuildContext
    from wamkit.core.plan import geometry

    if not old:
        return
    try:
        config = validate(data, reg)
        geom = geometry(config, reg)
        ctx = BuildContext(dims=config.model.dims, geometry=geom)

        def trunk(policy: dict) -> set[str]:
            cls = reg.get("mask_policy", policy["type"])
            built = cls.build(cls.Config.model_validate(policy, context={"registry": reg}), ctx)
            return {g.name for g in built.trunk_groups(geom)}

        lost = trunk(old) - trunk(new)
    except (ConfigError, ValueError, KeyError):  # the substitution does not plan anyway: plan() says why
        return
    targets = data["model"].get("targets") or {}
    for name, t in list(targets.items()):
        if t and reg.get("target", t["type"]).carrier in lost:
            del targets[name]


def _slot(kind: str) -> str:
    """The key under ``model`` of a one-per-config kind (``model.backbone`` -> ``backbone``)."""
    return SLOTS[kind][0].split(".", 1)[1]


def _pool(data: dict, kind: str, create: bool = False) -> dict:
    """The mapping of a raw config holding the named instances of ``kind`` (``create``: made
    part of ``data`` when absent, so entries added to it stay)."""
    section, field = POOLS[kind].split(".")
    if not create:
        return (data.get(section) or {}).get(field) or {}
    sec = data.setdefault(section, {})
    if sec.get(field) is None:
        sec[field] = {}
    return sec[field]


def _uses(data: dict, cls) -> bool:
    if cls.kind in SLOTS:
        return (data.get("model", {}).get(_slot(cls.kind)) or {}).get("type") == cls.name
    return any((v or {}).get("type") == cls.name for v in _pool(data, cls.kind).values())


def check_in_model(cls, env):
    """Plugged into a tiny WorldActionModel beside the built-ins (base presets, its plugin's presets) and fed by the real batch encoder: losses + backward reach every parameter, sampling works in the policy's mode, cached equals full.

    See the module docstring for the compositions and each step."""
    runs = compositions(cls, env)
    if not runs:
        return
    planned, unplanned = 0, []
    for label, data in runs:
        try:
            config = validate(data, env.registry)
        except ConfigError as exc:
            unplanned.append(f"{label}: {'; '.join(exc.lines)}")
            continue
        key = config.model_dump_json()  # compositions that validate alike run once
        if key not in env.results:
            env.results[key] = run_composition(config, env)
        status, msg = env.results[key]
        if status == "unplanned":
            unplanned.append(f"{label}: {msg}")
        elif status == "failed":
            _fail(cls, f"in {label} at the tiny size: {msg}")
        else:
            planned += 1
    if planned == 0:
        _fail(cls, "plans in none of its compositions: " + " | ".join(unplanned))


@contextmanager
def _cache_in(path):
    old = os.environ.get("WAMKIT_CACHE")
    os.environ["WAMKIT_CACHE"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("WAMKIT_CACHE", None)
        else:
            os.environ["WAMKIT_CACHE"] = old


def run_composition(config: Any, env) -> tuple[str, str]:
    """``("ok" | "unplanned" | "failed", message)`` of one validated composition (see the
    module docstring)."""
    from wamkit.core.plan import plan

    try:
        p = plan(config, env.registry)
    except ConfigError as exc:
        return "unplanned", "; ".join(exc.lines)
    try:
        with _cache_in(env.workdir / "cache"):
            return "ok", _exercise(config, p, env)
    except Exception as exc:  # the contract's finding: report it, do not crash the suite
        return "failed", f"{type(exc).__name__}: {exc}"


def raw_windows(config: Any, p: Any, batch_size: int, generator: torch.Generator) -> dict[str, Any]:
    """A batch as the data loader gives it (``WindowDataset`` items, collated)."""
    d, g = config.data, p.geometry
    (h, w), cams = d.image_size, len(d.cameras)
    n = 1 + (d.num_frames - 1) // d.video_stride  # the frames a window samples
    b = batch_size
    raw: dict[str, Any] = {
        "video": torch.rand(b, 3, n, h, w * cams, generator=generator) * 2 - 1,
        "video_is_pad": torch.zeros(b, n, dtype=torch.bool),
        "actions": torch.randn(b, g.action_horizon, g.action_dim, generator=generator),
        "actions_is_pad": torch.zeros(b, g.action_horizon, dtype=torch.bool),
        "proprio": torch.randn(b, g.proprio_dim, generator=generator),
        "prompt": [f"task {i}" for i in range(b)],
    }
    if d.depth:
        raw["depth"] = 0.3 + 2 * torch.rand(b, 1, n, h, w * cams, generator=generator)
    from wamkit.runtime.data.windows import check_produced

    for name, producer in p.producers.items():
        items = [check_produced(name, producer, producer.produce(producer.example_window(generator), lambda key, x: x))
                 for _ in range(b)]
        raw.update({k: torch.stack([it[k] for it in items]) for k in items[0]})
    return raw


def _exercise(config: Any, p: Any, env) -> str:
    from wamkit.runtime.train.pipeline import BatchEncoder
    from wamkit.runtime.wam import WorldActionModel

    torch.manual_seed(env.seed)
    model = WorldActionModel(config, env.registry, plan=p)
    with torch.no_grad():  # zero-initialised heads would hide every gradient behind them
        for prm in model.parameters():
            prm.add_(torch.randn_like(prm) * 0.02)
    gen = torch.Generator().manual_seed(env.seed)
    batch = BatchEncoder(config, torch.device("cpu"), p, env.registry)(raw_windows(config, p, env.batch_size, gen))
    model.train()
    total, outputs = model.losses(batch, torch.Generator().manual_seed(env.seed))
    bad = [n for n, o in outputs.items() if not torch.isfinite(o.loss)]
    if bad or not torch.isfinite(total):
        raise AssertionError(f"losses(): non-finite loss of {bad or 'the total'}")
    total.backward()
    dead = [n for n, prm in model.named_parameters() if prm.requires_grad and (prm.grad is None or not prm.grad.any())]
    if "video" not in model.experts_read():  # no target reads the backbone's output: its output path has no loss
        dead = [n for n in dead if not n.startswith("backbone.")]
    if dead:
        raise AssertionError(f"backward(): {len(dead)} trainable parameters get no gradient, e.g. {dead[:4]}")
    model.eval()
    g = p.geometry
    ref = batch["latents"][:, :, :g.ref_frames]
    fut = batch["latents"][:, :, g.ref_frames:]

    def sample():
        return model.sample_actions(ref, batch["text"], batch["proprio"], steps=2,
                                    generator=torch.Generator().manual_seed(7))

    a1, a2 = sample(), sample()
    mode = p.policy.inference()
    impl = model.inference_mode()
    if a1.shape != (env.batch_size, g.action_horizon, g.action_dim) or not torch.isfinite(a1).all():
        raise AssertionError(f"sample_actions() ({mode}): shape {tuple(a1.shape)} or non-finite")
    if not torch.equal(a1, a2):
        raise AssertionError(f"sample_actions() ({mode}): differs under one seed")
    if model.future_video_group() is not None:  # a policy with future video to sample
        video, _ = model.sample_video(ref, batch["text"], batch["proprio"], steps=2,
                                      generator=torch.Generator().manual_seed(7),
                                      mode="world" if impl.closed else "joint")
        if video.shape != fut.shape or not torch.isfinite(video).all():
            raise AssertionError(f"sample_video(): shape {tuple(video.shape)} != future latents {tuple(fut.shape)}")
    if isinstance(impl, (CachedMode, TwoStageMode)):  # and their subclasses: the cache is exact
        gap = _cached_gap(model, ref, fut, batch)
        if gap > 1e-5:
            raise AssertionError(f"the cached action velocity differs from the full masked pass by {gap:.2e} ({mode})")
    return mode


@torch.no_grad()
def _cached_gap(model, ref, fut, batch) -> float:
    """max |cached − full| of one action velocity: over the training layout for ``cached``, over
    the inference layout with a clean conditioning copy for ``two_stage``."""
    ctx = model.context(batch["text"], batch["proprio"])
    acts = torch.randn(batch["actions"].shape, generator=torch.Generator().manual_seed(3))
    b = ref.shape[0]
    t_a = torch.linspace(100.0, 900.0, b)
    if isinstance(model.inference_mode(), TwoStageMode):
        cached = model.action_velocity_cached(acts, t_a, ctx, model.prefill(ref, ctx, future=fut))
        full = model.velocities_full(ref, fut, torch.zeros(b), acts, t_a, ctx, layout=model.inference_layout())[1]
    else:
        cached = model.action_velocity_cached(acts, t_a, ctx, model.prefill(ref, ctx))
        full = model.velocities_full(ref, fut, torch.linspace(800.0, 200.0, b), acts, t_a, ctx)[1]
    return (cached - full).abs().max().item()
