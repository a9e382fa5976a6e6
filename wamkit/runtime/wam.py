"""The World Action Model, built from the plan of a validated config (:func:`wamkit.core.plan.plan`).

Notable features:

* built from declarations only: the mask policy lays out the trunk groups, targets add
  their groups, heads and rules; experts are looked up by the ``expert`` of each group;
* training: independent flow times for video and actions, per-group inputs by
  ``source`` (clean reference copies at t = 0, noisy futures, IDM conditioning copies),
  one joint pass, then every target's loss on its carrier group; total = Σ λ·L;
* inference by the policy's mode, a registered :class:`~wamkit.core.inference.InferenceMode`
  (built-ins in :mod:`wamkit.runtime.inference`) — ``cached``: the video (and any branch
  stream) runs once and fills a per-layer KV cache, then only the action expert runs per Euler
  step; ``joint``: video and actions denoised together; ``two_stage``: video first, then
  actions from the cache of the denoised video.

Batch (training), shapes per sample:
    ``latents`` ``[B, C, Tr+Tf, h, w]`` reference then future latent frames;
    ``latents_valid`` ``[B, Tf]``; ``actions`` ``[B, Ha, A]``; ``actions_valid`` ``[B, Ha]``;
    ``text`` ``[B, Lt, text_dim]``; ``proprio`` ``[B, P]``; plus what targets require.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import torch
from torch import nn

from wamkit.core.flow import FlowMatching, SampleNoise
from wamkit.core.attention import set_backend
from wamkit.core.inference import InferenceMode
from wamkit.core.interfaces import BuildContext, ExpertState, FlowTarget, TargetOutput
from wamkit.core.masks import groups_seen_by, restrict
from wamkit.core.mot import KVCache, MixtureOfTransformers
from wamkit.core.plan import Plan
from wamkit.core.plan import plan as make_plan
from wamkit.core.registry import PluginError, Registry
from wamkit.core.registry import registry as live_registry
from wamkit.core.tokens import TokenLayout


def _randn(like: torch.Tensor, generator: torch.Generator | SampleNoise | None) -> torch.Tensor:
    if isinstance(generator, SampleNoise):
        return generator.randn(tuple(like.shape[1:])).to(like.device, like.dtype)
    return torch.randn(like.shape, generator=generator, dtype=torch.float32).to(like.device, like.dtype)


def _normal(shape: tuple[int, ...], generator: torch.Generator | SampleNoise | None) -> torch.Tensor:
    """``[B, ...]`` standard normal; a :class:`SampleNoise` draws each sample from its own stream."""
    if isinstance(generator, SampleNoise):
        return generator.randn(tuple(shape[1:]))
    return torch.randn(shape, generator=generator)


def _rand(b: int, generator: torch.Generator | SampleNoise | None) -> torch.Tensor:
    return generator.rand() if isinstance(generator, SampleNoise) else torch.rand(b, generator=generator)


class WorldActionModel(nn.Module):
    """Video expert + action expert (+ branch, target heads) under one mask policy."""

    def __init__(self, config: Any, reg: Registry | None = None, plan: Plan | None = None) -> None:
        super().__init__()
        reg = reg or live_registry()
        m = config.model
        for slot in ("backbone", "action_expert"):
            if getattr(m, slot) is None:
                raise ValueError(f"model.{slot}: required to build a model (registered: "
                                 f"{', '.join(reg.names(slot)) or 'none'})")
        self.config = config
        self.asm = asm = plan if plan is not None else make_plan(config, reg, encoders=False)
        ctx = BuildContext(dims=m.dims, geometry=asm.geometry)
        self.backbone = reg.get("backbone", m.backbone.type).build(m.backbone, ctx)
        self.action_expert = reg.get("action_expert", m.action_expert.type).build(m.action_expert, ctx)
        self.proprio_encoder = nn.Linear(asm.geometry.proprio_dim, m.dims.text_dim)
        self._init_from_declarations()
        self.targets = asm.targets
        self.target_heads = nn.ModuleDict({n: t.head() for n, t in asm.targets.items() if t.head() is not None})
        self.experts = {"video": self.backbone, "action": self.action_expert}
        self.branch = None
        if m.branch is not None:
            streams = tuple(g.name for g in asm.layout if g.expert == "branch")
            self.branch = reg.get("branch", m.branch.type).build(m.branch, ctx)
            self.branch.init_from(self.backbone, streams)
            self.experts["branch"] = self.branch
        missing = {g.expert for g in asm.layout} - set(self.experts)
        if missing:
            raise ValueError(f"token groups need experts {sorted(missing)}, which this model does not build")
        self.mot = MixtureOfTransformers(self.experts, m.dims.num_layers)
        self.mot.checkpointing = config.train.activation_checkpointing
        self.layout: TokenLayout = asm.layout
        self.register_buffer("mask", asm.mask(), persistent=False)
        self._layouts: dict[str, TokenLayout] = {}  # sub-layouts of self.layout, by name (_memo)
        self._blocks: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}  # layout key -> (mask, block) (_block)
        self.video_flow = self._flow("video")
        self.action_flow = self._flow("action")
        self._compiled_sampler = None  # (prefill, step) compiled by wamkit.runtime.compiled.compile_sampler
        self._sampler_warm = False  # one eager replan has filled the per-geometry memos
        self._inference_mode = reg.get("inference_mode", asm.policy.inference())()
        # who registered what this model calls at run time (named when its output is wrong)
        self._plugins = {(k, n): reg.plugin_of(k, n) for k, n in (
            ("mask_policy", m.mask_policy.type), ("inference_mode", asm.policy.inference()),
            *(("target", t.name) for t in self.targets.values()))}
        # process-wide: the last model built picks it
        set_backend(reg.get("attention_backend", m.attention)(), reg.plugin_of("attention_backend", m.attention))

    def _init_from_declarations(self) -> None:
        """Pretrained video expert (``Backbone.load_pretrained``), then the action expert from it
        (``ActionExpert.init_from_backbone``; the paper's interpolated init)."""
        self.backbone.load_pretrained()
        self._action_from_backbone()

    def _action_from_backbone(self) -> None:
        """The action expert's initialisation from the current backbone, where it asks for one."""
        self.action_expert.init_from_backbone(self.backbone.state_dict())

    INIT_PREFIXES = ("backbone.", "proprio_encoder.")
    """What ``model.init_from`` carries over: the video expert and the proprio token encoder."""

    def init_from_run(self, ckpt: Path) -> None:
        """Start from another run's world model (e.g. a ``video-pretrain`` run), given its
        checkpoint folder: load its video expert and proprio encoder strictly — every key
        present, every shape equal, all named otherwise, nothing loaded — then re-derive what is
        initialised from the backbone (the branch's hot-start copy, an action expert with
        ``init: from-backbone``)."""
        from wamkit.core.weights import check_keys, read_shapes, read_tensors

        file = Path(ckpt) / "model.safetensors"
        found = {k: s for k, (s, _) in read_shapes([file]).items() if k.startswith(self.INIT_PREFIXES)}
        expected = {k: v for k, v in self.state_dict().items() if k.startswith(self.INIT_PREFIXES)}
        check_keys(expected, found, where=f"model.init_from {file}")
        tensors = {k: v for k, v in read_tensors(file).items() if k.startswith(self.INIT_PREFIXES)}
        missing, _ = self.load_state_dict(tensors, strict=False)
        assert not set(expected) & set(missing)
        self._branch_from_backbone()
        self._action_from_backbone()

    def init_from_fastwam(self, path: Path) -> None:
        """Start from a Fast-WAM checkpoint (official or lerobot key layout): both experts and the
        proprio encoder, strictly (:func:`~wamkit.core.weights.import_fastwam`); an MT-WAM branch
        then copies its blocks from the loaded video expert."""
        from wamkit.core.weights import import_fastwam

        import_fastwam(self, path)
        self._branch_from_backbone()

    def _branch_from_backbone(self) -> None:
        """The branch's hot start: its blocks copied from the (loaded) video expert."""
        if self.branch is not None:
            self.branch.init_from(self.backbone, tuple(g.name for g in self.layout if g.expert == "branch"))

    def _enter(self, layout: TokenLayout):
        """Hook that forks the branch's streams (those in ``layout``) off the video state."""
        if self.branch is None:
            return None
        streams = tuple(g.name for g in layout if g.expert == "branch")
        fork = self.branch.fork_layer

        def enter(layer: int, states: dict) -> None:
            if layer == fork and streams and "video" in states:
                src = states["video"]
                span = src.span(self.branch.source_group)
                states["branch"] = self.branch.enter(
                    src, streams, lambda k: self.backbone.token_conditioning(src, span, k))

        return enter

    def _flow_target(self, carrier: str) -> FlowTarget | None:
        for t in self.targets.values():
            if t.carrier == carrier and isinstance(t, FlowTarget):
                return t
        return None

    def _flow(self, carrier: str) -> FlowMatching:
        t = self._flow_target(carrier)
        return t.flow if t is not None else FlowMatching()

    def _target(self, carrier: str, x0: torch.Tensor, noise: torch.Tensor, x_sigma: torch.Tensor,
                sigma: torch.Tensor) -> torch.Tensor:
        """Velocity target of ``carrier`` (clamped like its prediction for x0 parameterisations)."""
        target = self._flow_target(carrier)
        if target is None:
            return FlowMatching.velocity(x0, noise)
        return target.velocity_target(x0, noise, x_sigma, sigma)

    def as_velocity(self, carrier: str, raw: torch.Tensor, x: torch.Tensor, t: torch.Tensor,
                    ref: torch.Tensor | None = None) -> torch.Tensor:
        """Velocity from the head output ``raw`` of ``carrier`` ("video" or "action") under its
        flow target's ``predict`` parameterisation; ``x`` the noisy input at network time ``t``
        ``[B]``, ``ref`` the reference latents ``[B, C, Tr, h, w]`` (video)."""
        target = self._flow_target(carrier)
        if target is None:
            return raw
        flow = target.flow
        return target.to_velocity(raw, x, t / flow.T, None if ref is None else ref[:, :, -1:])

    # ------------------------------------------------------------------ inputs
    def context(self, text: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """Text tokens ``[B, Lt, text_dim]`` + one proprio token → ``[B, Lt+1, text_dim]``."""
        return torch.cat([text, self.proprio_encoder(proprio.to(text.dtype))[:, None]], dim=1)

    def _video_inputs(self, layout: TokenLayout, ref: torch.Tensor, future: torch.Tensor | None,
                      t_future: torch.Tensor | None, cond: tuple[torch.Tensor, torch.Tensor] | None = None):
        """``(group, latents, t)`` for every video group of ``layout``, chosen by ``source``."""
        b = ref.shape[0]
        zero = torch.zeros(b, device=ref.device)
        out = []
        for g in layout:
            if g.expert != "video":
                continue
            if g.source == "ref":
                out.append((g, ref, zero))
            elif g.source == "future" and g.noisy:
                out.append((g, future, t_future))
            elif g.source == "future":
                latents, t = cond if cond is not None else (future, zero)
                out.append((g, latents, t))
            else:
                raise ValueError(f"video group {g.name!r} has unknown source {g.source!r}")
        return out

    def _predict(self, states: Mapping[str, ExpertState], name: str, target) -> torch.Tensor:
        group = self.layout[target.carrier]
        state = states[group.expert]
        if target.head() is None:
            return self.experts[group.expert].predict(state, group.name)
        return target.predict(state.x[:, state.span(group.name)])

    # ------------------------------------------------------------------ training
    def losses(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | SampleNoise | None = None
               ) -> tuple[torch.Tensor, dict[str, TargetOutput]]:
        """Total weighted loss and each target's output for one training batch.

        ``generator``: a ``torch.Generator`` for the whole batch, or a
        :class:`~wamkit.core.flow.SampleNoise` with one stream per sample (training uses the
        latter so the noise of a sample is independent of batch splitting)."""
        geom = self.asm.geometry
        lat = batch["latents"]
        ref, fut = lat[:, :, :geom.ref_frames], lat[:, :, geom.ref_frames:]
        actions = batch["actions"]
        b, dev = lat.shape[0], lat.device
        sig_v = self.video_flow.sample_sigma(b, generator, dev)
        sig_a = self.action_flow.sample_sigma(b, generator, dev)
        eps_v, eps_a = _randn(fut, generator), _randn(actions, generator)
        noisy_fut = self.video_flow.add_noise(fut, eps_v, sig_v)
        noisy_act = self.action_flow.add_noise(actions, eps_a, sig_a)
        cond = None
        p = self.asm.policy.cond_noise_prob()
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0 <= p <= 1:
            name = self.config.model.mask_policy.type
            raise PluginError(f"plugin {self._plugins['mask_policy', name]!r}: mask_policy {name!r} at "
                              f"model.mask_policy: cond_noise_prob() gave {p!r} ({type(p).__name__}); expected a "
                              f"float in [0, 1]")
        if p > 0:  # IDM: the conditioning copy is noised at its own time for some samples
            sig_c = self.video_flow.sample_sigma(b, generator, dev)
            use = (_rand(b, generator) < p).to(dev)
            sig_c = torch.where(use, sig_c, torch.zeros_like(sig_c))
            cond = (self.video_flow.add_noise(fut, _randn(fut, generator), sig_c), self.video_flow.timestep(sig_c))
        ctx = self.context(batch["text"], batch["proprio"])
        states = {
            "video": self.backbone.embed(
                self._video_inputs(self.layout, ref, noisy_fut, self.video_flow.timestep(sig_v), cond), ctx),
            "action": self.action_expert.embed(noisy_act, self.action_flow.timestep(sig_a), ctx),
        }
        states, _ = self.mot.forward(states, self.layout, self.mask, enter=self._enter(self.layout))
        tbatch = {**batch, "future.valid": batch["latents_valid"],
                  "video.target": self._target("video", fut, eps_v, noisy_fut, sig_v),
                  "video.valid": batch["latents_valid"], "video.sigma": sig_v,
                  "action.target": self._target("action", actions, eps_a, noisy_act, sig_a),
                  "action.valid": batch["actions_valid"], "action.sigma": sig_a}
        noisy_in = {"video": (noisy_fut, self.video_flow.timestep(sig_v)),
                    "action": (noisy_act, self.action_flow.timestep(sig_a))}
        outputs = {}
        for name, t in self.targets.items():
            pred = self._predict(states, name, t)
            if t.carrier in noisy_in and t is self._flow_target(t.carrier):
                pred = self.as_velocity(t.carrier, pred, *noisy_in[t.carrier], ref=ref)
            outputs[name] = self._checked_loss(name, t.loss(pred, tbatch))
        total = sum((t.weight * outputs[n].loss for n, t in self.targets.items()), torch.zeros((), device=dev))
        return total, outputs

    def _checked_loss(self, name: str, out: Any) -> TargetOutput:
        """A target's ``loss`` result: a ``TargetOutput`` of a floating scalar tensor, else a
        ``PluginError`` naming the plugin, the target and its config path (not a traceback later on)."""
        loss = out.loss if isinstance(out, TargetOutput) else None
        if isinstance(loss, torch.Tensor) and loss.ndim == 0 and loss.is_floating_point():
            return out
        got = (f"a {loss.dtype} tensor of shape {tuple(loss.shape)}" if isinstance(loss, torch.Tensor)
               else type(loss if isinstance(out, TargetOutput) else out).__name__)
        target = self.targets[name].name
        raise PluginError(f"plugin {self._plugins['target', target]!r}: target {target!r} at "
                          f"model.targets.{name}: loss() gave {got}; expected a TargetOutput of a floating "
                          f"scalar tensor")

    def forward(self, batch: Mapping[str, torch.Tensor], generator=None):
        """Same as :meth:`losses` (so DDP and hooks see the training pass)."""
        return self.losses(batch, generator)

    # ------------------------------------------------------------------ inference
    def inference_layout(self) -> TokenLayout:
        return self._memo("inference", self.layout.for_inference)

    def _memo(self, name: str, build):
        """A sub-layout of the training layout, computed once (the layout never changes)."""
        if name not in self._layouts:
            self._layouts[name] = build()
        return self._layouts[name]

    def _block(self, sub: TokenLayout) -> torch.Tensor:
        """The mask block of ``sub``, once per sub-layout and mask (a move to another device
        gives a new mask, and new blocks)."""
        hit = self._blocks.get(sub.key)
        if hit is None or hit[0] is not self.mask:
            hit = self._blocks[sub.key] = (self.mask, restrict(self.mask, self.layout, sub))
        return hit[1]

    def prefill(self, ref: torch.Tensor, ctx: torch.Tensor, future: torch.Tensor | None = None) -> KVCache:
        """Run every non-action expert once over the inference groups; per-layer K/V."""
        cached = self._memo("cached", lambda: self.inference_layout().select(lambda g: g.expert != "action"))
        states = {"video": self.backbone.embed(self._video_inputs(cached, ref, future, None), ctx)}
        _, cache = self.mot.forward(states, cached, self._block(cached), record=True,
                                    enter=self._enter(cached))
        return cache

    def action_velocity_cached(self, actions: torch.Tensor, t: torch.Tensor, ctx: torch.Tensor,
                               cache: KVCache, context_cache: dict | None = None) -> torch.Tensor:
        """One denoising step of the action expert against ``cache``: velocity ``[B, Ha, A]``.

        ``context_cache`` (a dict shared by the steps of one replan) keeps the action
        expert's embedded context and text K/V, which do not change between steps."""
        inf = self.inference_layout()
        states = {"action": self.action_expert.embed(actions, t, ctx, context_cache)}
        states = self.mot.forward_cached(states, cache, inf, self._block(inf))
        return self.as_velocity("action", self.action_expert.predict(states["action"]), actions, t)

    def cached_sampler(self):
        """``(prefill, step)`` of cached sampling: the methods, or their compiled forms once
        :func:`wamkit.runtime.compiled.compile_sampler` set them and one eager replan filled the
        per-geometry memos (a compiled graph only reads them)."""
        fns = self._compiled_sampler
        if fns is None or not self._sampler_warm:
            self._sampler_warm = True  # after this eager replan, the memos hold this geometry
            return self.prefill, self.action_velocity_cached
        return fns

    def velocities_full(self, ref: torch.Tensor, future: torch.Tensor, t_video: torch.Tensor,
                        actions: torch.Tensor, t_action: torch.Tensor, ctx: torch.Tensor,
                        layout: TokenLayout | None = None) -> tuple[torch.Tensor | None, torch.Tensor]:
        """The full masked joint pass: (future-video velocity or None, action velocity)."""
        layout = layout or self.layout
        states = {"video": self.backbone.embed(self._video_inputs(layout, ref, future, t_video), ctx),
                  "action": self.action_expert.embed(actions, t_action, ctx)}
        states, _ = self.mot.forward(states, layout, self._block(layout), enter=self._enter(layout))
        noisy = [g.name for g in layout if g.expert == "video" and g.noisy]
        video = None
        if noisy:
            video = self.as_velocity("video", self.backbone.predict(states["video"], noisy[0]), future, t_video, ref)
        return video, self.as_velocity("action", self.action_expert.predict(states["action"]), actions, t_action)

    def inference_mode(self) -> InferenceMode:
        """The registered :class:`~wamkit.core.inference.InferenceMode` the mask policy names
        (``plan()`` checked the name)."""
        return self._inference_mode

    @staticmethod
    def noise(shape: tuple[int, ...], generator: torch.Generator | SampleNoise | None) -> torch.Tensor:
        """``[B, ...]`` standard normal; a :class:`SampleNoise` draws each sample from its own stream
        (so a sample's draw does not depend on what else is in the batch)."""
        return _normal(shape, generator)

    @torch.no_grad()
    def sample_actions(self, ref: torch.Tensor, text: torch.Tensor, proprio: torch.Tensor, steps: int = 10,
                       generator: torch.Generator | SampleNoise | None = None,
                       noise: torch.Tensor | None = None) -> torch.Tensor:
        """Denoise an action chunk ``[B, Ha, A]`` from the reference latents ``[B, C, Tr, h, w]`` in
        the policy's inference mode (:meth:`inference_mode`); with a :class:`SampleNoise` each
        sample's noise comes from its own stream, so a sample's chunk does not depend on what else
        is in the batch."""
        geom = self.asm.geometry
        ctx = self.context(text, proprio)
        shape = (ref.shape[0], geom.action_horizon, geom.action_dim)
        x = noise if noise is not None else _normal(shape, generator).to(ref.device, ref.dtype)
        mode = self.inference_mode()
        out = mode.sample(self, ref, ctx, x, steps, generator)
        if not isinstance(out, torch.Tensor) or out.shape != x.shape:
            got = f"shape {tuple(out.shape)}" if isinstance(out, torch.Tensor) else type(out).__name__
            raise PluginError(f"plugin {self._plugins.get(('inference_mode', mode.name), '?')!r}: inference_mode "
                              f"{mode.name!r} (chosen by model.mask_policy) returned {got}; expected the action "
                              f"chunk {tuple(x.shape)} [B, action_horizon, action_dim]")
        return out

    def world_layout(self) -> TokenLayout:
        """The noisy future-video group and the groups it reads under the mask: what imagines
        the future without actions (every policy; IDM's first stage)."""
        return self._memo("world", self._world_layout)

    def experts_read(self) -> set[str]:
        """The experts whose output some target reads (``video`` missing: the no-world-model
        control; ``action`` missing: video pretraining)."""
        return {self.layout[t.carrier].expert for t in self.targets.values()}

    def future_video_group(self) -> str | None:
        """The noisy future-video group's name, or None where the layout has none."""
        return next((g.name for g in self.layout if g.expert == "video" and g.noisy), None)

    def check_imagines(self) -> str:
        """:meth:`future_video_group`, or a ValueError where there is none (the no-world-model
        control: nothing to imagine)."""
        name = self.future_video_group()
        if name is None:
            raise ValueError(f"mask policy {self.asm.policy.name!r} lays out no future video (a run "
                             f"trained without the world model): there is nothing to imagine")
        return name

    def _world_layout(self) -> TokenLayout:
        noisy = [self.check_imagines()]
        seen = set(groups_seen_by(self.mask, self.layout, noisy[0])) | {noisy[0]}
        layout = self.layout.select(lambda g: g.name in seen)
        other = [g.name for g in layout if g.expert != "video"]
        if other:
            raise ValueError(f"the future video reads {other} under mask policy {self.asm.policy.name!r}; "
                             f"imagine it jointly (mode 'joint')")
        return layout

    @torch.no_grad()
    def sample_video(self, ref: torch.Tensor, text: torch.Tensor, proprio: torch.Tensor, steps: int = 10,
                     generator: torch.Generator | None = None, mode: str = "world"
                     ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Imagine the future: latents ``[B, C, Tf, h, w]`` denoised from the reference latents
        ``[B, C, Tr, h, w]`` (and the actions ``[B, Ha, A]`` when ``mode`` is ``joint``).

        ``world``: the future-video group with what it reads (:meth:`world_layout`), no actions;
        ``joint``: the whole training layout, video and actions denoised together on one grid."""
        self.check_imagines()
        geom = self.asm.geometry
        b = ref.shape[0]
        ctx = self.context(text, proprio)
        video = torch.randn((b, ref.shape[1], geom.future_frames, *ref.shape[3:]), generator=generator)
        video = video.to(ref.device, ref.dtype)
        if mode == "world":
            layout = self.world_layout()
            return self.video_flow.sample(lambda v, t: self.video_velocity(ref, v, t, ctx, layout), video, steps), None
        if mode == "joint":
            x = torch.randn((b, geom.action_horizon, geom.action_dim), generator=generator).to(ref.device, ref.dtype)
            return self.sample_joint(ref, video, x, ctx, steps)
        raise ValueError(f"unknown imagination mode {mode!r} (allowed: world, joint)")

    def video_velocity(self, ref, video, t, ctx, layout):
        """Velocity ``[B, C, Tf, h, w]`` of the noisy future video over ``layout`` (no action tokens)."""
        states = {"video": self.backbone.embed(self._video_inputs(layout, ref, video, t), ctx)}
        states, _ = self.mot.forward(states, layout, self._block(layout))
        raw = self.backbone.predict(states["video"], [g.name for g in layout if g.noisy][0])
        return self.as_velocity("video", raw, video, t, ref)

    def sample_joint(self, ref, video, actions, ctx, steps):
        """Video ``[B, C, Tf, h, w]`` and actions ``[B, Ha, A]`` denoised together on the action flow's grid."""
        grid = self.action_flow.sigmas(steps).tolist()
        for i in range(steps):
            t = torch.full((ref.shape[0],), grid[i] * self.action_flow.T, device=ref.device)
            v_vid, v_act = self.velocities_full(ref, video, t, actions, t, ctx)
            dt = grid[i + 1] - grid[i]
            video, actions = video + v_vid * dt, actions + v_act * dt
        return video, actions
