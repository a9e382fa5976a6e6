"""The plan: everything a validated config declares, computed once, before any weights exist.

:func:`plan` gives the geometry (from the codec's and backbone's declarations), the built mask
policy, targets and field producers, the token layout and attention mask, and which component
produces every batch field; it checks the whole composition — geometry, local weight paths,
encoder widths, teachers, batch fields, the parameterisation, the mask, the named datasets'
metadata (cameras, features, widths, fps; ``datasets=True``) — and raises one
:class:`ConfigError` listing every problem with its config path. ``wamkit check`` is
``plan()``; training builds the model and the data pipeline from the same plan. Nothing here
names a concrete component: everything comes from the registry and the components'
declarations.
"""

from __future__ import annotations

import importlib.util

from dataclasses import dataclass, field
from typing import Any, Iterable

import torch

from wamkit.core.config.dims import ModelDims
from wamkit.core.config.presets import ConfigError
from wamkit.core.interfaces import (BuildContext, CodecGeometry, FieldProducer, FlowConfig, FlowTarget, Geometry, MaskPolicy,
                                    PredictionTarget)
from wamkit.core.inference import InferenceMode
from wamkit.core import masks
from wamkit.core.masks import MaskRuleError, check_inference_closed, check_mask
from wamkit.core.registry import Registry
from wamkit.core.registry import registry as live_registry
from wamkit.core.tokens import TokenGroup, TokenLayout

# Used only when a config names no latent codec / backbone yet (e.g. `wamkit check`):
# the Wan2.2 VAE's compression and the Wan DiT's patch.
NOMINAL_CODEC = CodecGeometry(channels=48, spatial_factor=16, temporal_factor=4)
NOMINAL_PATCH = (1, 2, 2)


def codec_geometry(config: Any, reg: Registry | None = None) -> CodecGeometry:
    """Channels and factors that ``model.latent_codec`` declares (computed from its config)."""
    reg = reg or live_registry()
    lc = config.model.latent_codec
    return NOMINAL_CODEC if lc is None else reg.get("latent_codec", lc.type).declared(lc)


def _patch(config: Any, reg: Registry) -> tuple[int, int, int]:
    m = config.model
    return NOMINAL_PATCH if m.backbone is None else reg.get("backbone", m.backbone.type).patch_of(m.backbone)


def pixel_multiple(config: Any, reg: Registry | None = None) -> tuple[int, int]:
    """What each camera's (height, width) must be a multiple of: codec factor × patch."""
    reg = reg or live_registry()
    sf, patch = codec_geometry(config, reg).spatial_factor, _patch(config, reg)
    return sf * patch[1], sf * patch[2]


def geometry(config: Any, reg: Registry | None = None) -> Geometry:
    """Token geometry of one training window for ``config``, computed from the component
    configs' declarations (codec channels and factors, backbone patch), never from class
    attributes, so every configurable factor is honoured or refused here."""
    reg = reg or live_registry()
    d = config.data
    codec = codec_geometry(config, reg)
    sf, tf, channels = codec.spatial_factor, codec.temporal_factor, codec.channels
    patch = _patch(config, reg)
    h, w = d.image_size
    cams = len(d.cameras)
    ph, pw = sf * patch[1], sf * patch[2]
    if h % ph or w % pw:
        raise ConfigError([
            f"data.image_size: {h}x{w} per camera is not divisible by the codec factor x patch ({ph}x{pw}) "
            f"(model.latent_codec spatial factor {sf}, model.backbone patch {patch[1]}x{patch[2]}); the nearest sizes "
            f"are {_nearest(h, w, ph, pw)} — cameras of any size are fitted to it (data.resize: pad, crop "
            f"or stretch)"
        ])
    sampled = 1 + (d.num_frames - 1) // d.video_stride
    if (sampled - 1) % tf:
        raise ConfigError([
            f"data.num_frames: {sampled} sampled frames (num_frames={d.num_frames}, video_stride="
            f"{d.video_stride}) do not fill whole latent frames of {tf} (model.latent_codec temporal factor): "
            f"need (sampled - 1) % {tf} == 0"
        ])
    grid = (h // ph, w * cams // pw)
    return Geometry(
        frame_tokens=grid[0] * grid[1], grid=grid, ref_frames=1,
        future_frames=(sampled - 1) // tf, action_horizon=d.action_horizon,
        action_dim=d.action_dim, proprio_dim=d.proprio_dim,
        cameras=cams, latent_channels=channels,
    )


FOLLOWED_DATA = ("cameras", "state_key", "proprio_dim", "action_dim", "image_size")
"""``data`` fields that, when no preset or overlay sets them, follow the first dataset's metadata."""


def follow_datasets(config: Any) -> Any:
    """``config`` with each field of :data:`FOLLOWED_DATA` that no preset or overlay sets taken
    from the first dataset of ``data.datasets`` (:func:`wamkit.core.datasets.suggest_overlay`:
    every camera, the state feature and the widths, a size near the camera's aspect ratio), so
    ``--set "data.datasets=[{root: ...}]"`` alone trains on a dataset; then the horizons set in
    seconds (:func:`follow_seconds`) at the dataset's fps (the demo's without datasets). An
    unreadable dataset (:func:`check_datasets` names it) and set fields are left as they are.
    Training writes the result into the run's ``config.yaml``."""
    from wamkit.core.datasets import DEMO_FPS, DatasetInfoError, read_info, suggest_overlay

    d = config.data
    if not d.datasets:
        return follow_seconds(config, DEMO_FPS)
    try:
        info = read_info(d.datasets[0].root)
    except DatasetInfoError:
        return config
    unset = [f for f in FOLLOWED_DATA if f not in d.model_fields_set]
    if unset:
        try:
            found = suggest_overlay(info, multiple=pixel_multiple(config))["data"]
        except DatasetInfoError:  # no camera or action: check_datasets names it
            found = {}
        except ConfigError:  # a codec that does not build: plan() names it
            return config
        update = {f: tuple(found[f]) if f == "image_size" else found[f] for f in unset if f in found}
        if any(getattr(d, f) != v for f, v in update.items()):
            config = config.model_copy(update={"data": d.model_copy(update=update)})
    return follow_seconds(config, info.fps)


def follow_seconds(config: Any, fps: float) -> Any:
    """``config`` with ``data.video_fps`` and ``data.horizon_s``, where set, written in as
    ``video_stride`` and ``num_frames`` at ``fps`` (the dataset's): the stride is fps /
    video_fps and must be whole; the horizon is the nearest one that fills whole latent frames
    (a multiple of stride × the codec's temporal factor, at least one). A frame field set to
    another value than the seconds give is refused (both name one window)."""
    d = config.data
    if d.video_fps is None and d.horizon_s is None:
        return config
    update: dict[str, int] = {}
    stride = d.video_stride
    if d.video_fps is not None:
        ratio = fps / d.video_fps
        stride = round(ratio)
        if stride < 1 or abs(ratio - stride) > 1e-6 * ratio:
            rates = ", ".join(f"{fps / k:g}" for k in range(1, 7))
            raise ConfigError([f"data.video_fps: {d.video_fps:g} is not the dataset's {fps:g} fps divided by a whole "
                               f"number (allowed: {rates}, ...)"])
        update["video_stride"] = stride
    if d.horizon_s is not None:
        try:
            tf = codec_geometry(config).temporal_factor
        except ConfigError:  # a codec that does not build: plan() names it
            return config
        step = stride * tf
        k = max(1, int(d.horizon_s * fps / step + 0.5))
        update["num_frames"] = 1 + k * step
    frames = update.get("num_frames", d.num_frames)
    if (frames - 1) % stride:
        raise ConfigError([f"data.num_frames: {frames} - 1 is not a multiple of video_stride {stride} (from "
                           f"data.video_fps {d.video_fps:g} at {fps:g} fps); set data.horizon_s instead"])
    clash = [f for f, v in update.items() if f in d.model_fields_set and getattr(d, f) != v]
    if clash:
        why = {"video_stride": ("data.video_fps", d.video_fps), "num_frames": ("data.horizon_s", d.horizon_s)}
        raise ConfigError([f"data.{f}: {getattr(d, f)} disagrees with {why[f][0]} {why[f][1]:g} (= {update[f]} at "
                           f"{fps:g} fps); set "
                           f"one of the two" for f in clash])
    if all(getattr(d, f) == v for f, v in update.items()):
        return config
    return config.model_copy(update={"data": d.model_copy(update=update)})


def follow_geometry(config: Any, geom: Geometry) -> Any:
    """``config`` with every teacher ``horizon`` that no preset or overlay sets written in as the
    geometry's future latent frames (what the targets predict), so one preset serves every
    data geometry and size profile. A value that is set is kept (and checked against the
    targets by :func:`plan`). Training writes the result into the run's ``config.yaml``."""
    teachers = dict(config.model.teachers)
    for name, t in teachers.items():
        if "horizon" in type(t).model_fields and "horizon" not in t.model_fields_set:
            teachers[name] = t.model_copy(update={"horizon": max(1, geom.future_frames)})
    if all(teachers[n] is t for n, t in config.model.teachers.items()):
        return config
    return config.model_copy(update={"model": config.model.model_copy(update={"teachers": teachers})})


def check_encoders(config: Any, reg: Registry | None = None) -> None:
    """Every component's :meth:`~wamkit.core.interfaces.Component.preflight` (local weight paths...)
    and the frozen encoders' declared widths against the model's (``wamkit check`` and the
    training/eval pipelines call this before any weights are loaded)."""
    reg = reg or live_registry()
    m = config.model
    problems = []
    for kind, path in (("latent_codec", "model.latent_codec"), ("text_encoder", "model.text_encoder"),
                       ("backbone", "model.backbone")):
        cfg = getattr(m, kind)
        if cfg is not None:
            problems += [f"{path}.{p}" for p in reg.get(kind, cfg.type).preflight(cfg)]
    for name, cfg in m.teachers.items():
        problems += [f"model.teachers.{name}.{p}" for p in reg.get("teacher", cfg.type).preflight(cfg)]
    if m.init_from:
        problems += _init_from_problems(config)
    for flag, package in (("tensorboard", "tensorboard"), ("wandb", "wandb")):  # the sinks training would refuse
        if getattr(config.train, flag) and importlib.util.find_spec(package) is None:
            problems.append(f"train.{flag}: needs the {package} package, which is not installed (pip install {package})")
    te = m.text_encoder
    if te is not None and not any(p.startswith("model.text_encoder.") for p in problems):
        width = reg.get("text_encoder", te.type).width_of(te)
        if width != m.dims.text_dim:
            problems.append(f"model.dims.text_dim: {m.dims.text_dim}, but model.text_encoder ({te.type!r}) gives "
                            f"{width}-d token states; set model.dims.text_dim={width} or choose a text encoder "
                            f"of width {m.dims.text_dim}")
    if problems:
        raise ConfigError(problems)


DATA_FIELDS = ("latents", "latents_valid", "actions", "actions_valid", "proprio", "text")
"""Batch fields the data pipeline gives every batch (``runtime.train.pipeline.BatchEncoder``)."""
MODEL_FIELDS = ("future.valid", "video.target", "video.valid", "video.sigma", "action.target", "action.valid",
                "action.sigma")
"""Batch fields the model adds before the targets' losses (``runtime.wam.WorldActionModel.losses``)."""


def check_fields(config: Any, targets: dict[str, PredictionTarget], producers: dict[str, FieldProducer],
                 reg: Registry | None = None) -> dict[str, str]:
    """Every field a target requires has a producer; producers read only their own columns and
    produce no field twice. One :class:`ConfigError` lists every problem with its config path;
    otherwise the map batch field → producer."""
    d = config.data
    reserved = {d.action_key} | {f"observation.{k}.{c}" for k in ("images", "depth") for c in d.cameras}
    made: dict[str, str] = {f: "the data pipeline" for f in DATA_FIELDS} | {f: "the model" for f in MODEL_FIELDS}
    problems: list[str] = []
    for name, p in producers.items():
        for key in p.columns():
            if key in reserved:
                problems.append(f"data.fields.{name}: reads {key!r}, a column the windows themselves read "
                                f"(video and actions); request other columns")
        for f in p.fields():
            if f in made:
                problems.append(f"data.fields.{name}: produces {f!r}, which {made[f]} already produces")
            made.setdefault(f, f"data.fields.{name}")
    for name, t in targets.items():
        if t.teacher_key:
            for f in t.produces:
                made.setdefault(f, f"model.targets.{name}")
    shapes = {f: (f"data.fields.{name}", tuple(shape)) for name, p in producers.items() for f, shape in p.fields().items()}
    for name, t in targets.items():
        needs = t.field_shapes() if any(f in shapes for f in t.requires) else {}
        for f in t.requires:
            if f not in made:
                names = ", ".join((reg or live_registry()).names("field_producer"))
                problems.append(f"model.targets.{name}: needs batch field {f!r}, which nothing produces (add a field "
                                f"producer under data.fields; registered: {names})")
            elif f in shapes and f in needs and tuple(needs[f]) != shapes[f][1]:
                problems.append(f"model.targets.{name}: needs {f!r} of shape {tuple(needs[f])} per sample, "
                                f"{shapes[f][0]} produces {shapes[f][1]}")
    if problems:
        raise ConfigError(problems)
    return made


@dataclass
class Plan:
    """The declarative model and its data: see the module docstring. No weights."""

    geometry: Geometry
    dims: ModelDims
    codec: CodecGeometry
    policy: MaskPolicy
    targets: dict[str, PredictionTarget]
    producers: dict[str, FieldProducer]
    layout: TokenLayout
    target_rules: tuple[str, ...]
    fields: dict[str, str]
    """Batch field → who produces it (``the data pipeline``, ``the model``, a config path)."""
    encoders_checked: bool = False
    """Whether :func:`check_encoders` passed for this plan (``plan(..., encoders=True)``)."""
    registry: Registry | None = field(default=None, repr=False, compare=False)
    """The registry the plan was made with (its mask patterns build the mask); None: the live one."""

    def mask(self, layout: TokenLayout | None = None) -> torch.Tensor:
        """Boolean ``[S, S]`` mask of ``layout`` (default: the plan's) under the policy's, the
        targets' and the config's rules (rows: queries, True: may attend)."""
        return build_mask(self.policy.all_rules(self.target_rules), layout or self.layout, self.registry)


def build_mask(rules: Iterable[str], layout: TokenLayout, reg: Registry | None = None) -> torch.Tensor:
    """Boolean ``[S, S]`` mask of ``layout`` under ``rules``, with the mask patterns of ``reg``
    (default: the live registry)."""
    return masks.build_mask(rules, layout, (reg or live_registry()).mask_patterns())


def plan(config: Any, reg: Registry | None = None, *, encoders: bool = True, datasets: bool = False) -> Plan:
    """The plan of ``config`` (see the module docstring); one :class:`ConfigError` with every
    problem. ``encoders=False`` skips :func:`check_encoders` (local weight paths, text width) for
    callers that build no frozen encoder; ``datasets=True`` also checks the metadata of the
    datasets ``data.datasets`` names (:func:`check_datasets`: ``wamkit check`` and training, not
    a trained model loaded where its datasets are not)."""
    reg = reg or live_registry()
    problems: list[str] = []

    def stage(fn, *args):
        try:
            return fn(*args)
        except ConfigError as exc:
            problems.extend(exc.lines)
            return None

    geom = stage(geometry, config, reg)
    if datasets:
        stage(check_datasets, config)
    if encoders:
        stage(check_encoders, config, reg)
    out = stage(_compose, follow_geometry(config, geom), reg, geom) if geom is not None else None
    if problems:
        raise ConfigError(problems)
    out.encoders_checked = encoders
    return out


def _nearest(h: int, w: int, ph: int, pw: int) -> str:
    """The multiples of ``(ph, pw)`` just below and above ``h x w``."""
    down = (max(ph, h // ph * ph), max(pw, w // pw * pw))
    up = (-(-h // ph) * ph, -(-w // pw) * pw)
    return f"{down[0]}x{down[1]} and {up[0]}x{up[1]}"


def check_datasets(config: Any) -> None:
    """The datasets ``data.datasets`` names agree with ``data`` (their metadata only: cameras,
    state and action features and widths, one fps); :class:`ConfigError` with every problem."""
    from wamkit.core.datasets import dataset_problems

    if problems := dataset_problems(config.data):
        raise ConfigError(problems)


def _compose(config: Any, reg: Registry, geom: Geometry) -> Plan:
    """Components, layout, mask and batch fields for ``geom``; collects every problem."""
    dims = config.model.dims
    ctx = BuildContext(dims=dims, geometry=geom)
    problems: list[str] = []
    policy_cfg = config.model.mask_policy
    policy: MaskPolicy = reg.get("mask_policy", policy_cfg.type).build(policy_cfg, ctx)
    targets = {name: reg.get("target", t.type).build(t, ctx) for name, t in config.model.targets.items()}
    producers = {name: reg.get("field_producer", f.type).build(f, ctx) for name, f in config.data.fields.items()}
    groups = list(policy.trunk_groups(geom))
    origin = {g.name: "model.mask_policy" for g in groups}
    rules: list[str] = []
    for name, t in targets.items():
        for g in t.groups(geom, dims):
            if g.name in origin:
                problems.append(f"model.targets.{name}: adds the token group {g.name!r}, which {origin[g.name]} "
                                f"adds already (give one of them another stream name)")
                continue
            origin[g.name] = f"model.targets.{name}"
            if g.expert == "branch":  # stream groups live where the branch does
                b = config.model.branch
                if b is None:
                    problems.append(f"model.targets.{name}: adds the branch stream {g.name!r}, which needs "
                                    f"model.branch (registered: {', '.join(reg.names('branch'))})")
                    continue
                span = reg.get("branch", b.type).layer_span(b, dims.num_layers)
                g = TokenGroup(g.name, g.expert, g.length, g.frame_size, g.first_frame, g.source, g.noisy,
                               g.inference, span)
            groups.append(g)
        rules += t.rules()
    laid_out = [g.name for g in groups]
    for name, t in targets.items():  # a target reads its carrier group's output: it must be laid out
        if t.carrier not in laid_out and not any(x.startswith(f"model.targets.{name}:") for x in problems):
            problems.append(f"model.targets.{name}: target {t.name!r} reads the token group {t.carrier!r}, which "
                            f"the layout lacks (model.mask_policy {policy.name!r} and the targets lay out: "
                            f"{', '.join(laid_out)}); drop the target or choose a mask policy that has the group")
    for name in config.model.targets:
        teacher = targets[name].teacher_key
        if isinstance(teacher, str) and teacher not in config.model.teachers:
            problems.append(f"model.targets.{name}.teacher: {teacher!r} is not a key of model.teachers "
                            f"(have: {', '.join(config.model.teachers) or 'none'})")
        elif isinstance(teacher, str):
            problems += _teacher_fit(name, targets[name], teacher, config.model.teachers[teacher], reg)
    fields: dict[str, str] = {}
    for check in (lambda: _check_prediction(config, targets, reg),
                  lambda: fields.update(check_fields(config, targets, producers, reg))):
        try:
            check()
        except ConfigError as exc:
            problems.extend(exc.lines)
    if problems:
        raise ConfigError(problems)
    layout = TokenLayout.of(groups)
    out = Plan(geom, dims, codec_geometry(config, reg), policy, targets, producers, layout, tuple(rules), fields,
               registry=reg)
    try:  # the mask needs every group in place: the problems above were raised first
        mask = out.mask()
        check_mask(mask, layout, where=f"mask policy {policy.name!r}")
        if inference_mode(policy, reg).closed:
            check_inference_closed(mask, layout)
    except MaskRuleError as exc:
        raise ConfigError([f"model.mask_policy: {exc}"]) from None
    return out


def inference_mode(policy: MaskPolicy, reg: Registry) -> type[InferenceMode]:
    """The registered inference mode ``policy.inference()`` names (a ConfigError naming the
    policy and the registered modes otherwise)."""
    name = policy.inference()
    names = reg.names("inference_mode")
    if not isinstance(name, str) or name not in names:
        raise ConfigError([f"model.mask_policy: mask policy {policy.name!r} names inference mode {name!r}, "
                           f"which is not registered (registered: {', '.join(names) or 'none'})"])
    return reg.get("inference_mode", name)


def _teacher_fit(name: str, target: PredictionTarget, key: str, tcfg: Any, reg: Registry) -> list[str]:
    """The teacher's declared outputs against what the target needs (shapes from the configs)."""
    try:
        outputs = reg.get("teacher", tcfg.type).declared_outputs(tcfg)
    except ValueError as exc:
        return [f"model.teachers.{key}: {exc}"]
    if outputs is None:  # a local file it reads is missing: preflight names it
        return []
    try:
        target.check_teacher(name, outputs)
    except ConfigError as exc:
        return list(exc.lines)
    return []


def init_run_problems(config: Any, theirs: Any, run: Any) -> list[str]:
    """What keeps ``config`` from starting from ``run`` (config ``theirs``; ``model.init_from``): the
    model must see the latents that run learnt — the same latent codec config and the same video-flow
    parameterisation (``predict``, ``shift``, ``sigma_min``)."""
    problems = []
    for name, t in config.model.targets.items():
        if t.type != "video-flow":
            continue
        for other in theirs.model.targets.values():
            if other.type == t.type and (other.predict, other.shift, other.sigma_min) != (t.predict, t.shift, t.sigma_min):
                problems.append(f"model.targets.{name}: {run} trained its video head with predict={other.predict!r}, "
                                f"shift={other.shift}, sigma_min={other.sigma_min}; this config has predict={t.predict!r}, "
                                f"shift={t.shift}, sigma_min={t.sigma_min} (model.init_from)")
                break
    lc, their_lc = config.model.latent_codec, theirs.model.latent_codec
    strip = lambda c: c.model_dump(mode="json", exclude={"weights"}) if c is not None else None  # noqa: E731
    if (lc is None) != (their_lc is None) or (lc is not None and (their_lc.type != lc.type or strip(their_lc) != strip(lc))):
        problems.append(f"model.init_from: {run} encodes video with latent codec "
                        f"{getattr(their_lc, 'type', None)!r} {strip(their_lc)}, this config with "
                        f"{getattr(lc, 'type', None)!r} {strip(lc)}; use the same codec")
    return problems


def _init_from_problems(config: Any) -> list[str]:
    """``model.init_from`` names a wamkit run or checkpoint folder, or a Fast-WAM checkpoint
    (official or lerobot key layout), whose weights predict velocity."""
    from wamkit.core.hub_cache import cached_model, looks_like_repo_id
    from wamkit.core.runs import resolve
    from wamkit.core.weights import CheckpointError, fastwam_layout

    m = config.model
    try:  # its files are verified when a fresh run loads it (evaluation and resume never read it)
        run, _ = resolve(m.init_from, verify_files=False)
    except CheckpointError as exc:
        not_a_run = str(exc)
    else:
        from wamkit.core.config.run_config import read_run_config

        try:
            theirs = read_run_config(run)
        except ConfigError as exc:
            return [f"model.init_from: {line}" for line in exc.lines]
        return init_run_problems(config, theirs, run)
    if looks_like_repo_id(m.init_from):
        looked = ", ".join(map(str, cached_model(m.init_from)[1]))
        return [f"model.init_from: no such folder, and no model repo {m.init_from!r} in the HF hub cache (looked in "
                f"{looked}); fetch it once where the Hub is reachable (`hf download {m.init_from}`) or give its folder"]
    try:
        layout = fastwam_layout(m.init_from)
    except CheckpointError as exc:
        return [f"model.init_from: {exc}"]
    if layout is None:
        return [f"model.init_from: {not_a_run}, nor a Fast-WAM checkpoint (.safetensors file or shard folder)"]
    return [f"model.targets.{name}.predict: {t.predict!r}, but model.init_from is a Fast-WAM checkpoint "
            f"({layout} layout) trained to predict 'velocity'; set model.targets.{name}.predict=velocity"
            for name, t in m.targets.items() if isinstance(t, FlowConfig) and t.predict != "velocity"]


def _check_prediction(config: Any, targets: dict[str, PredictionTarget], reg: Registry) -> None:
    """Pretrained backbone weights keep the parameterisation they were trained for."""
    bb = config.model.backbone
    want = None if bb is None else reg.get("backbone", bb.type).pretrained_prediction(bb)
    if want is None:
        return
    for name, t in targets.items():
        got = t.parameterisation if isinstance(t, FlowTarget) else None
        if t.carrier == "video" and got is not None and got != want:
            raise ConfigError([f"model.targets.{name}.predict: {got!r}, but model.backbone.checkpoint holds weights "
                               f"trained to predict {want!r}; set model.targets.{name}.predict={want}"])
