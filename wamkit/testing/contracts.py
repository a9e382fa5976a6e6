"""Contract checks: what every registered component of a kind must satisfy.

A check is a function ``check(cls, env)`` that raises :class:`ContractError` (or any
exception) when ``cls`` breaks the contract. :data:`CHECKS` lists them per kind (the
first three, on names, configs and building, apply to every kind). Third-party plugins run the same checks on their
own components through :func:`wamkit.testing.parametrize_with_contracts`.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
import yaml
from torch import nn

from wamkit.core.config.dims import SIZES, ModelDims
from wamkit.core.interfaces import BuildContext, Component, Geometry
from wamkit.core.masks import check_inference_closed, check_mask
from wamkit.core.errors import ConfigError
from wamkit.core.plan import build_mask, inference_mode
from wamkit.core.registry import Registry
from wamkit.core.tokens import TokenLayout
from wamkit.testing.failures import ContractError, fail as _fail  # noqa: F401  (ContractError: re-exported)
from wamkit.testing.in_model import check_in_model, check_signatures
from wamkit.testing.extension_contracts import (ATTENTION_BACKEND_CHECKS, INFERENCE_MODE_CHECKS,
                                                MASK_PATTERN_CHECKS)
from wamkit.testing.sim_contracts import SIMULATOR_CHECKS
from wamkit.testing.target_contracts import (check_target_gradients, check_target_groups,  # noqa: F401
                                             check_target_loss_deterministic, check_target_loss_scalar,
                                             check_target_no_broadcast, check_target_requires)


@dataclass
class ContractEnv:
    """What checks build components with: the registry and a tiny context.

    :meth:`config` gives the config a check builds a component from: its
    ``contract_config(workdir)`` (``Config()`` unless the component overrides it, e.g. to
    write a tiny checkpoint), made once per component in a temporary folder that is
    removed with the env.
    """

    registry: Registry
    ctx: BuildContext = field(default_factory=lambda: tiny_context())
    batch_size: int = 2
    seed: int = 0
    results: dict = field(default_factory=dict, init=False, repr=False)
    """In-model runs by composition (``wamkit.testing.in_model``), shared by the components in them."""
    _configs: dict = field(default_factory=dict, init=False, repr=False)
    _workdir: Path | None = field(default=None, init=False, repr=False)

    @property
    def workdir(self) -> Path:
        """A temporary folder removed with the env."""
        if self._workdir is None:
            self._workdir = Path(tempfile.mkdtemp(prefix="wamkit-contracts-"))
            weakref.finalize(self, shutil.rmtree, str(self._workdir), True)
        return self._workdir

    def config(self, cls: type[Component]):
        """The buildable config of ``cls`` for the checks (cached per class)."""
        if cls not in self._configs:
            workdir = self.workdir / f"{cls.kind}-{cls.name}"
            workdir.mkdir(parents=True, exist_ok=True)
            self._configs[cls] = cls.contract_config(workdir)
        return self._configs[cls]


def tiny_geometry() -> Geometry:
    """Two latent frames of a 2x4 token grid, 8 actions of width 4."""
    return Geometry(frame_tokens=8, grid=(2, 4), ref_frames=1, future_frames=2,
                    action_horizon=8, action_dim=4, proprio_dim=4, cameras=2, text_len=8)


def tiny_context() -> BuildContext:
    return BuildContext(dims=ModelDims(**SIZES["tiny"]), geometry=tiny_geometry())


Check = Callable[[type[Component], ContractEnv], None]


# --------------------------------------------------------------------------- every kind


def check_unique_name(cls, env):
    """The registry maps the component's kind and name to exactly this class."""
    reg = env.registry.entry(cls.kind, cls.name)
    if reg.obj is not cls:
        _fail(cls, f"name is registered to {reg.obj!r} by plugin {reg.plugin!r}")
    same = [k for k in env.registry._items if k != cls.kind and cls.name in env.registry._items[k]
            and env.registry._items[k][cls.name].obj is cls]
    if same:
        _fail(cls, f"the same class is also registered as {', '.join(same)}")


def check_config_roundtrip(cls, env):
    """The default config validates and survives JSON and YAML round trips unchanged.

    (For a component whose default config needs a local checkpoint, the config of its
    ``contract_config``.)
    """
    cfg = env.config(cls)
    if cfg.type != cls.name:
        _fail(cls, f"default config type {cfg.type!r} != name {cls.name!r}")
    via_json = cls.Config.model_validate(json.loads(cfg.model_dump_json()))
    via_yaml = cls.Config.model_validate(yaml.safe_load(yaml.safe_dump(cfg.model_dump(mode="json"))))
    if via_json != cfg or via_yaml != cfg:
        _fail(cls, "config changes through a JSON/YAML round trip")


def check_builds_tiny(cls, env):
    """Builds on the CPU at the tiny size."""
    obj = cls.build(env.config(cls), env.ctx)
    if not isinstance(obj, cls):
        _fail(cls, f"build() returned {type(obj).__name__}, not {cls.__name__}")
    if isinstance(obj, nn.Module):
        devices = {p.device.type for p in obj.parameters()}
        if devices - {"cpu"}:
            _fail(cls, f"parameters on {devices} after a CPU build")


def check_save_load(cls, env):
    """nn.Module components: safetensors save → load into a fresh build gives identical parameters."""
    from safetensors.torch import load_file, save_file

    torch.manual_seed(env.seed)
    a = cls.build(env.config(cls), env.ctx)
    if not isinstance(a, nn.Module):
        return
    torch.manual_seed(env.seed + 1)
    b = cls.build(env.config(cls), env.ctx)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "m.safetensors"
        # clone: tied weights (e.g. umT5's shared / embed_tokens) share memory, which save_file refuses
        save_file({k: v.detach().clone().contiguous() for k, v in a.state_dict().items()}, str(path))
        b.load_state_dict(load_file(str(path)), strict=True)
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        if ka != kb or not torch.equal(va, vb):
            _fail(cls, f"parameter {ka!r} differs after save/load")


# --------------------------------------------------------------------------- mask policies


def _policy_layout(cls, env):
    policy = cls.build(env.config(cls), env.ctx)
    layout = TokenLayout.of(policy.trunk_groups(env.ctx.geometry))
    return policy, layout


def check_mask_boolean_nonempty(cls, env):
    """The mask is boolean [S, S] and every query row sees at least one key."""
    policy, layout = _policy_layout(cls, env)
    try:
        check_mask(build_mask(policy.all_rules(), layout, env.registry), layout, where=f"mask policy {cls.name!r}")
    except ValueError as exc:
        _fail(cls, str(exc))


def check_mask_trunk_groups(cls, env):
    """The trunk has frame-structured video groups and an ``action`` group of the horizon."""
    _, layout = _policy_layout(cls, env)
    geom = env.ctx.geometry
    if "action" not in layout or layout["action"].length != geom.action_horizon:
        _fail(cls, f"needs an 'action' group of length {geom.action_horizon}; groups: {layout.names}")
    for g in layout:
        if g.expert == "video" and g.length % geom.frame_tokens:
            _fail(cls, f"video group {g.name!r} length {g.length} is not whole frames of {geom.frame_tokens}")


def check_mask_inference_closed(cls, env):
    """The policy names a registered inference mode; under a ``closed`` one (cached, two-stage),
    tokens present at inference never attend to tokens that exist only in training (else the
    cache would differ from the joint pass)."""
    policy, layout = _policy_layout(cls, env)
    try:
        mode = inference_mode(policy, env.registry)
    except ConfigError as exc:
        _fail(cls, "; ".join(exc.lines))
    if mode.closed:
        try:
            check_inference_closed(build_mask(policy.all_rules(), layout, env.registry), layout)
        except ValueError as exc:
            _fail(cls, str(exc))


# --------------------------------------------------------------------------- experts


def _run_alone(expert, state):
    from wamkit.core.mot import MixtureOfTransformers
    from wamkit.core.tokens import TokenGroup

    groups = [TokenGroup(n, "e", length) for n, length in zip(state.groups, state.lengths)]
    layout = TokenLayout.of(groups)
    mot = MixtureOfTransformers({"e": expert}, expert.num_layers)
    states, _ = mot.forward({"e": state}, layout, torch.ones(layout.total, layout.total, dtype=torch.bool))
    return states["e"]


def check_backbone_shapes(cls, env):
    """embed → every layer → predict keeps each video group's tokens and latent shape."""
    torch.manual_seed(env.seed)
    cfg = env.config(cls)
    bb = cls.build(cfg, env.ctx)
    geom, (pt, ph, pw) = env.ctx.geometry, cls.patch_of(cfg)
    groups = [g for g in _trunk(env) if g.expert == "video"]
    b, c = env.batch_size, geom.latent_channels
    h, w = geom.grid[0] * ph, geom.grid[1] * pw
    inputs = [(g, torch.randn(b, c, g.length // geom.frame_tokens * pt, h, w), torch.full((b,), 500.0 * g.noisy))
              for g in groups]
    ctx = torch.randn(b, geom.text_len, env.ctx.dims.text_dim)
    state = bb.embed(inputs, ctx)
    if state.groups != tuple(g.name for g in groups) or state.lengths != tuple(g.length for g in groups):
        _fail(cls, f"embed gave groups {state.groups} / lengths {state.lengths}, expected "
                   f"{[g.name for g in groups]} / {[g.length for g in groups]}")
    if tuple(state.x.shape) != (b, sum(g.length for g in groups), env.ctx.dims.hidden_dim):
        _fail(cls, f"hidden states {tuple(state.x.shape)}")
    state = _run_alone(bb, state)
    for g, lat, _ in inputs:
        out = bb.predict(state, g.name)
        if out.shape != lat.shape or not torch.isfinite(out).all():
            _fail(cls, f"predict({g.name!r}) shape {tuple(out.shape)} != latents {tuple(lat.shape)} (or not finite)")


def check_action_expert_shapes(cls, env):
    """embed → every layer → predict maps an action chunk [B, Ha, A] to a velocity of the same shape."""
    torch.manual_seed(env.seed)
    ae = cls.build(env.config(cls), env.ctx)
    geom = env.ctx.geometry
    actions = torch.randn(env.batch_size, geom.action_horizon, geom.action_dim)
    ctx = torch.randn(env.batch_size, geom.text_len, env.ctx.dims.text_dim)
    state = _run_alone(ae, ae.embed(actions, torch.full((env.batch_size,), 300.0), ctx))
    out = ae.predict(state)
    if out.shape != actions.shape or not torch.isfinite(out).all():
        _fail(cls, f"predict shape {tuple(out.shape)} != actions {tuple(actions.shape)} (or not finite)")


def _trunk(env):
    from wamkit.components.masks import UncondMask

    return UncondMask(UncondMask.Config()).trunk_groups(env.ctx.geometry)


# --------------------------------------------------------------------------- frozen encoders


def check_frozen(cls, env):
    """Frozen components have no trainable parameters and stay in eval mode."""
    obj = cls.build(env.config(cls), env.ctx).freeze()
    obj.train()
    if obj.training or any(p.requires_grad for p in obj.parameters()):
        _fail(cls, "is trainable after freeze()/train()")


def check_codec_shapes(cls, env):
    """encode: [B, 3, T, H, W] → [B, C, 1+(T-1)/tf, H/s, W/s]; decode restores the video shape."""
    codec = cls.build(env.config(cls), env.ctx).freeze()
    s, tf = codec.spatial_factor, codec.temporal_factor
    T = 1 + 2 * tf
    video = torch.rand(1, 3, T, 2 * s, 4 * s) * 2 - 1
    with torch.no_grad():
        z = codec.encode(video)
        want = (1, codec.channels, codec.latent_frames(T), 2, 4)
        if tuple(z.shape) != want:
            _fail(cls, f"encode shape {tuple(z.shape)} != {want}")
        back = codec.decode(z)
    if tuple(back.shape) != tuple(video.shape):
        _fail(cls, f"decode shape {tuple(back.shape)} != {tuple(video.shape)}")


def check_codec_declares_its_geometry(cls, env):
    """``declared(config)`` (what geometry and ``check`` read) equals what the built codec reports."""
    cfg = env.config(cls)
    codec = cls.build(cfg, env.ctx)
    d = cls.declared(cfg)
    built = (codec.channels, codec.spatial_factor, codec.temporal_factor)
    if (d.channels, d.spatial_factor, d.temporal_factor) != built:
        _fail(cls, f"declared(config) gives channels/spatial/temporal {(d.channels, d.spatial_factor, d.temporal_factor)}"
                   f" but the built codec has {built}")


def check_fitted_codec(cls, env):
    """A ``FittedCodec``: its config is a ``FittedCodecConfig``, and ``fit`` on a few random windows
    gives a frozen codec of its class and a report with ``fit_seconds`` and ``psnr_train`` (a codec
    that fits on nothing passes trivially)."""
    from wamkit.core.interfaces import FittedCodec, FittedCodecConfig

    if not issubclass(cls, FittedCodec):
        return
    cfg = env.config(cls)
    if not isinstance(cfg, FittedCodecConfig):
        _fail(cls, f"is a FittedCodec but its Config {type(cfg).__name__} does not derive from FittedCodecConfig")
    cfg = cfg.model_copy(update={"weights": None, "fit": cfg.fit.model_copy(update={"steps": 2, "windows": 2})})
    s, tf = cls.declared(cfg).spatial_factor, cls.declared(cfg).temporal_factor
    side = max(64, 4 * s)
    video = torch.rand(2, 3, 1 + tf, side, side, generator=torch.Generator().manual_seed(env.seed)) * 2 - 1
    codec, report = cls.fit(cfg, video, lambda *_: None)
    if not isinstance(codec, cls):
        _fail(cls, f"fit() returned {type(codec).__name__}, expected a {cls.__name__}")
    missing = [k for k in ("fit_seconds", "psnr_train") if not isinstance(report.get(k), (int, float))]
    if missing:
        _fail(cls, f"fit() report lacks {', '.join(missing)} (got {sorted(report)})")
    if any(p.requires_grad for p in codec.parameters()):
        _fail(cls, "fit() returned a codec that is still trainable (freeze it)")


def check_text_encoder_width(cls, env):
    """``width_of(config)`` (what ``check`` compares with ``model.dims.text_dim``) equals the built ``dim``."""
    cfg = env.config(cls)
    enc = cls.build(cfg, env.ctx)
    if cls.width_of(cfg) != enc.dim:
        _fail(cls, f"width_of(config) = {cls.width_of(cfg)} but the built encoder has dim {enc.dim}")


def check_text_encoder_shapes(cls, env):
    """encode(prompts) → context [B, max_len, dim] and boolean mask [B, max_len]."""
    enc = cls.build(env.config(cls), env.ctx).freeze()
    with torch.no_grad():
        ctx, mask = enc.encode(["push the puck", "open the drawer"])
    if tuple(ctx.shape) != (2, enc.max_len, enc.dim) or tuple(mask.shape) != (2, enc.max_len):
        _fail(cls, f"shapes {tuple(ctx.shape)}, {tuple(mask.shape)} != (2, {enc.max_len}, {enc.dim}), (2, {enc.max_len})")
    if mask.dtype != torch.bool:
        _fail(cls, f"mask dtype {mask.dtype} is not bool")


def check_teacher_outputs(cls, env):
    """extract(frames) returns exactly the declared ``outputs`` keys with their shapes, on
    frames of the teacher's ``inputs`` kind: RGB in [0, 1], or depth ``[.., 1, H, W]`` in metres."""
    teacher = cls.build(env.config(cls), env.ctx).freeze()
    g = torch.Generator().manual_seed(0)
    if teacher.inputs == "depth":
        frames = 0.2 + 2.0 * torch.rand(env.batch_size, 3, 1, 32, 32, generator=g)
    else:
        frames = torch.rand(env.batch_size, 3, 3, 32, 32, generator=g)
    with torch.no_grad():
        out = teacher.extract(frames)
    if set(out) != set(teacher.outputs):
        _fail(cls, f"extract() keys {sorted(out)} != declared {sorted(teacher.outputs)}")
    for k, shape in teacher.outputs.items():
        if tuple(out[k].shape) != (env.batch_size, *shape):
            _fail(cls, f"output {k!r} shape {tuple(out[k].shape)} != {(env.batch_size, *shape)}")


def check_teacher_declares_outputs(cls, env):
    """``declared_outputs(config)`` (what ``check`` compares with the targets' needs) equals the
    built teacher's ``outputs``."""
    cfg = env.config(cls)
    declared = cls.declared_outputs(cfg)
    if declared is None:
        _fail(cls, "declared_outputs(config) gives None for its contract config: declare the output shapes "
                   "from the config so `wamkit check` can compare them with the targets'")
    built = cls.build(cfg, env.ctx).outputs
    if {k: tuple(v) for k, v in declared.items()} != {k: tuple(v) for k, v in built.items()}:
        _fail(cls, f"declared_outputs(config) gives {declared} but the built teacher's outputs are {built}")


def check_target_produces(cls, env):
    """A target that makes batch fields from its teacher's outputs (``produces``) makes exactly
    those, from outputs of the shapes it declares in ``expected()`` (stacked per camera)."""
    if not cls.produces:
        return
    t = cls.build(env.config(cls), env.ctx)
    g = torch.Generator().manual_seed(env.seed)
    cams = env.ctx.geometry.cameras
    out = {k: torch.rand(env.batch_size, cams, *shape, generator=g) for k, shape in t.expected().items()}
    got = t.from_teacher(out, 1)
    if set(got) != set(cls.produces):
        _fail(cls, f"from_teacher() gives {sorted(got)} but the target declares produces={cls.produces}")


def check_field_producer_fields(cls, env):
    """produce(example_window) returns exactly the declared ``fields()`` with their shapes and
    ``dtypes()``, and reads only declared ``columns()``."""
    p = cls.build(env.config(cls), env.ctx)
    window = p.example_window(torch.Generator().manual_seed(env.seed))
    if set(k for k in window if not k.endswith("_is_pad")) != set(p.columns()):
        _fail(cls, f"example_window() keys {sorted(window)} do not match columns() {sorted(p.columns())}")
    out = p.produce(window, lambda key, x: x)
    want = p.fields()
    if set(out) != set(want):
        _fail(cls, f"produce() keys {sorted(out)} != declared fields {sorted(want)}")
    for k, shape in want.items():
        if tuple(out[k].shape) != tuple(shape):
            _fail(cls, f"field {k!r} shape {tuple(out[k].shape)} != declared {tuple(shape)}")
    dtypes = p.dtypes()
    if set(dtypes) != set(want):
        _fail(cls, f"dtypes() keys {sorted(dtypes)} != fields() {sorted(want)}")
    for k, dtype in dtypes.items():
        if out[k].dtype != dtype:
            _fail(cls, f"field {k!r} is {out[k].dtype}, declared {dtype} (dtypes())")


_COMMON: list[Check] = [check_unique_name, check_config_roundtrip, check_builds_tiny, check_signatures]
_MODULE: list[Check] = [check_save_load]
_RUN: list[Check] = [check_in_model]

CHECKS: dict[str, list[Check]] = {
    "mask_policy": _COMMON + [check_mask_boolean_nonempty, check_mask_trunk_groups, check_mask_inference_closed]
    + _RUN,
    "target": _COMMON + [check_target_requires, check_target_groups, check_target_loss_scalar,
                         check_target_loss_deterministic, check_target_no_broadcast, check_target_gradients,
                         check_target_produces] + _RUN,
    "backbone": _COMMON + _MODULE + [check_backbone_shapes] + _RUN,
    "action_expert": _COMMON + _MODULE + [check_action_expert_shapes] + _RUN,
    "branch": _COMMON + _MODULE + _RUN,
    "latent_codec": _COMMON + _MODULE + [check_frozen, check_codec_shapes, check_codec_declares_its_geometry,
                                                     check_fitted_codec] + _RUN,
    "text_encoder": _COMMON + _MODULE + [check_frozen, check_text_encoder_shapes, check_text_encoder_width] + _RUN,
    "teacher": _COMMON + _MODULE + [check_frozen, check_teacher_outputs, check_teacher_declares_outputs] + _RUN,
    "field_producer": _COMMON + [check_field_producer_fields] + _RUN,
    "simulator": [check_unique_name, *SIMULATOR_CHECKS],
    "mask_pattern": [check_unique_name, *MASK_PATTERN_CHECKS],
    "inference_mode": [check_unique_name, *INFERENCE_MODE_CHECKS],
    "attention_backend": [check_unique_name, *ATTENTION_BACKEND_CHECKS],
}
"""Checks per component kind."""
