"""Component interfaces: what a plugin implements for each kind.

Every component is a class with a unique ``name`` (its config's ``type`` tag) and a
pydantic ``Config``. The core builds it as ``cls.build(config, ctx)`` and assembles the
model from the declarations alone: token groups, mask rules, the expert that carries
each target, the batch keys each target needs. Nothing in the core names a concrete
component.

Shape letters: B batch, S joint sequence, L tokens of one group, H heads, Dh head
width, D hidden width, C latent channels, T frames, h/w latent grid, Ha action horizon,
A action dim, P future frames of a target, G target grid points.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Literal, Mapping

import torch
from pydantic import Field
from torch import nn

from wamkit.core.component import BuildContext, CodecGeometry, Component, ComponentConfig, Geometry  # noqa: F401
from wamkit.core.config.dims import ModelDims
from wamkit.core.flow import FlowMatching
from wamkit.core.inputs import (FieldProducer, FitRecipe, FittedCodec, FittedCodecConfig, Frozen,  # noqa: F401
                                LatentCodec, Teacher, TextEncoder)
from wamkit.core.tokens import TokenGroup, TokenLayout


# --------------------------------------------------------------------------- masks


class MaskPolicyConfig(ComponentConfig):
    """The config base of every mask policy (the registry refuses another): rules applied after the
    policy's and the targets' own (``wamkit.api.RulesConfig`` also checks their pattern names)."""

    extra_rules: list[str] = Field(
        default_factory=list,
        description="Rules applied after the policy's and the targets' own, e.g. 'action -> feature: full'.",
    )


class MaskPolicy(Component):
    """Who may attend to whom, as block rules over named token groups.

    A policy lays out the *trunk* groups (reference copies, future video, actions) for a
    geometry and states its rules as ``"query -> key[, key]: pattern"`` strings (see
    :mod:`wamkit.core.masks`). Targets that add groups (branch streams) contribute their own
    rules; the config's ``extra_rules`` are applied last and win.

    Contract: :meth:`mask` returns a boolean ``[S, S]`` tensor for the layout, and no
    query row is empty.
    """

    kind = "mask_policy"
    rules: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config: ComponentConfig, ctx: BuildContext | None = None) -> None:
        self.config = config

    @abstractmethod
    def trunk_groups(self, geom: Geometry) -> list[TokenGroup]:
        """Trunk token groups in sequence order (video groups first, then actions)."""

    def all_rules(self, target_rules: tuple[str, ...] = ()) -> list[str]:
        """Policy rules, then target rules, then the config's ``extra_rules``."""
        return [*self.rules, *target_rules, *self.config.extra_rules]

    def cond_noise_prob(self) -> float:
        """Probability per sample that a clean conditioning copy of the future video
        (source ``"future"``, not noisy) is noised at its own flow time in training."""
        return 0.0

    def inference(self) -> str:
        """The registered inference mode (:class:`wamkit.core.inference.InferenceMode`) that
        samples actions under this policy; built in: ``"cached"`` (one-pass KV cache of the
        video), ``"joint"`` (video and actions denoised together) or ``"two_stage"`` (video
        first, then actions from its cache)."""
        return "cached"


# --------------------------------------------------------------------------- experts


@dataclass
class ExpertState:
    """Per-forward state of one expert inside joint attention.

    Attributes:
        x: hidden states ``[B, L, D]`` of the expert's tokens (all its groups, in order).
        groups: names of the expert's groups, in the order of ``x``.
        lengths: tokens per group, same order (they sum to L).
        extras: expert-specific tensors (time modulation, RoPE tables, text context...).
    """

    x: torch.Tensor
    groups: tuple[str, ...]
    lengths: tuple[int, ...]
    extras: dict[str, Any] = field(default_factory=dict)

    def span(self, name: str) -> slice:
        """Token range of group ``name`` inside ``x``."""
        start = 0
        for g, n in zip(self.groups, self.lengths):
            if g == name:
                return slice(start, start + n)
            start += n
        raise KeyError(f"group {name!r} not in expert state (groups: {', '.join(self.groups)})")


class CompileRegion(nn.Module):
    """A module the compiled fast path (``train.compile``, ``wamkit eval --compile``) compiles on
    its own (``nn.Module.compile``; blocks of one shape share one graph): subclass it for the
    repeated block of a backbone, expert or branch, as the Wan2.2 block does. A plugin whose blocks
    are plain ``nn.Module`` still runs; its blocks are simply not compiled regionally."""


class Expert(nn.Module):
    """A transformer stack that takes part in the per-layer joint attention.

    The mixture-of-transformers runner (core) calls, for every layer ``i`` and every
    expert active at that layer: ``q, k, v = attn_qkv(i, state)`` (each
    ``[B, L, H, Dh]``, after q/k norm and rotary embedding), concatenates all experts'
    q/k/v in layout order, runs one masked attention, slices the output back and calls
    ``state = attn_post(i, state, out)`` with ``out`` ``[B, L, H*Dh]``. Experts never
    share weights; only attention is joint.
    """

    num_layers: int
    num_heads: int
    head_dim: int

    @abstractmethod
    def attn_qkv(self, layer: int, state: ExpertState) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Query, key, value ``[B, L, H, Dh]`` of the expert's tokens at ``layer``."""

    @abstractmethod
    def attn_post(self, layer: int, state: ExpertState, attn_out: torch.Tensor) -> ExpertState:
        """Output projection, residual, cross-attention and FFN after joint attention."""


class Backbone(Expert, Component):
    """The video expert (a Wan2.2-style video DiT).

    ``embed`` patchifies, per video group, latents ``[B, C, Tg, h, w]`` at flow time
    ``t`` ``[B]`` (0 for clean reference copies) into tokens placed at the group's frame
    positions; ``predict`` maps final hidden states back to latent velocities.
    """

    kind = "backbone"
    patch: ClassVar[tuple[int, int, int]] = (1, 2, 2)
    """Default patch size (frames, rows, cols); a built instance has its config's."""

    @classmethod
    def patch_of(cls, config: ComponentConfig) -> tuple[int, int, int]:
        """Patch size (frames, rows, cols) under ``config``: one token per patch (default: the
        class's ``patch``; a backbone whose config sets it overrides this). Geometry is computed
        from this, before any weights exist."""
        return tuple(cls.patch)

    @classmethod
    def pretrained_prediction(cls, config: ComponentConfig) -> str | None:
        """What the pretrained weights ``config`` loads were trained to predict (``"velocity"``...),
        or None when it loads none; the video flow target's ``predict`` must agree."""
        return None

    def tail_blocks(self, start: int) -> list[nn.Module]:
        """Deep copies of the transformer blocks of layers ``start`` .. ``num_layers - 1`` (a
        branch's hot start; the backbone is not changed). Default: the backbone has none to give."""
        raise NotImplementedError(f"backbone {self.name!r} does not give copies of its blocks (a branch needs them)")

    def token_conditioning(self, state: ExpertState, span: slice, repeat: int = 1) -> dict[str, Any]:
        """What a block copied by :meth:`tail_blocks` needs, besides hidden states, to run the tokens
        ``span`` of ``state`` repeated ``repeat`` times along the sequence (for Wan: per-token time
        modulation and rotary tables) — the ``extras`` of the branch's state."""
        raise NotImplementedError(f"backbone {self.name!r} does not give token conditioning (a branch needs it)")

    def load_pretrained(self) -> None:
        """Load the pretrained weights its config names, strictly (a wrong key or shape is a
        ``CheckpointError`` naming it); called once after the model is built, before the action
        expert and the branch are initialised from it. Default: none to load."""

    @abstractmethod
    def embed(self, inputs: list[tuple[TokenGroup, torch.Tensor, torch.Tensor]],
              context: torch.Tensor) -> ExpertState:
        """Tokens of video groups.

        Args:
            inputs: ``(group, latents [B, C, Tg, h, w], t [B])`` per group, in layout order;
                ``t`` is the network time 1000·σ (0 for clean frames).
            context: ``[B, Lc, text_dim]`` text (+ proprio) context.
        """

    @abstractmethod
    def predict(self, state: ExpertState, group: str) -> torch.Tensor:
        """Velocity prediction ``[B, C, Tg, h, w]`` for the tokens of ``group``."""


class ActionExpert(Expert, Component):
    """The action expert: denoises an action chunk ``[B, Ha, A]`` at one flow time per sample."""

    kind = "action_expert"

    @abstractmethod
    def embed(self, actions: torch.Tensor, timesteps: torch.Tensor, context: torch.Tensor,
              context_cache: dict | None = None) -> ExpertState:
        """Tokens ``[B, Ha, D_a]`` of noisy ``actions`` at flow time ``timesteps`` ``[B]``.

        ``context_cache``: a dict shared by the denoising steps of one replan (``None`` in
        training), where the expert may keep what depends only on ``context`` (its embedded
        context, cross-attention K/V) so the steps after the first skip that work."""

    @abstractmethod
    def predict(self, state: ExpertState, group: str = "action") -> torch.Tensor:
        """Velocity prediction ``[B, Ha, A]``."""

    def init_from_backbone(self, backbone_state: Mapping[str, torch.Tensor]) -> None:
        """Initialise from the video expert's (pretrained or loaded) state dict where the config
        asks for it (the action DiT's ``init: from-backbone``: same-named tensors interpolated to
        its widths); called after the backbone's weights are in place. Default: nothing."""

    def context_cache(self, context: torch.Tensor) -> dict:
        """A ``context_cache`` for :meth:`embed` filled up front for one replan (every denoising
        step then reads the same entries; a compiled step needs that). The default is empty:
        :meth:`embed` fills it during the first step."""
        return {}


class Branch(Expert, Component):
    """Extra expert running in the last layers, forked from the backbone.

    A branch is entered at ``fork_layer`` from the hidden states of one backbone group
    (``source_group``) and carries one or more *streams*, each a token group that a
    target declares. Streams never see each other unless a rule says so.
    """

    kind = "branch"
    fork_layer: int
    source_group: str

    @classmethod
    def layer_span(cls, config: ComponentConfig, num_layers: int) -> tuple[int, int]:
        """Layers ``(start, stop)`` in which the branch's streams exist."""
        return 0, num_layers

    @abstractmethod
    def init_from(self, backbone: Backbone, streams: tuple[str, ...]) -> None:
        """Initialise from the backbone (e.g. copy its last blocks) for these streams."""

    @abstractmethod
    def enter(self, source: ExpertState, streams: tuple[str, ...],
              conditioning: Callable[[int], dict[str, Any]]) -> ExpertState:
        """Branch state at ``fork_layer`` from the backbone state ``source`` (its tokens of
        ``source_group``). ``conditioning(k)`` gives the extras for ``k`` copies of those tokens
        (:meth:`Backbone.token_conditioning`)."""


# --------------------------------------------------------------------------- targets


@dataclass(frozen=True)
class TargetOutput:
    """A target's loss and the scalars it reports: each ``metrics`` key ``k`` of target ``t`` is logged
    as ``t/k`` (averaged over micro-batches and ranks) in the step line, ``metrics.jsonl`` and the sinks."""

    loss: torch.Tensor
    metrics: Mapping[str, float] = field(default_factory=dict)


class TargetConfig(ComponentConfig):
    """The config base of every prediction target (the registry refuses another): its loss weight."""

    weight: float = Field(default=1.0, ge=0, description="λ of this loss in the total loss.")


class TaughtTargetConfig(TargetConfig):
    """The config base of a target fed by a teacher (its :meth:`PredictionTarget.from_teacher`)."""

    teacher: str = Field(description="Key of the teacher under `model.teachers` that produces the targets.")


class PredictionTarget(Component):
    """One training objective: what is predicted, from which tokens, against what.

    Declarations the core reads:

    * ``carrier``: the token group whose output the target reads: ``"video"`` (the noisy
      future video), ``"action"``, or a branch stream group this target adds. Without a
      :meth:`head` the prediction is that group's expert output (``Expert.predict``);
      with one, :meth:`predict` gets the group's final hidden states ``[B, L, D]``.
    * :meth:`groups` / :meth:`rules`: token groups it adds and their mask rules.
    * ``requires``: batch keys it needs (e.g. ``"motion.tracks"``); ``wamkit check`` refuses a
      config where nothing produces one of them (the model, the data pipeline, a target's
      ``produces``, or a field producer under ``data.fields``).
    * ``produces``: batch keys it makes itself from its teacher's outputs (:meth:`from_teacher`).
    * ``config``: a :class:`TargetConfig` (``weight``: λ in the total loss); a
      :class:`TaughtTargetConfig` adds ``teacher``, the key of the teacher that produces its
      targets (:attr:`teacher_key`).

    Contract: :meth:`loss` is a finite scalar, deterministic for fixed inputs, with
    gradients to the prediction.
    """

    kind = "target"
    carrier: ClassVar[str] = "video"
    requires: ClassVar[tuple[str, ...]] = ()
    produces: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config: ComponentConfig, ctx: BuildContext) -> None:
        self.config = config
        self.ctx = ctx

    @property
    def weight(self) -> float:
        """λ of this target's loss in the total loss (``config.weight``)."""
        return float(self.config.weight)

    @property
    def teacher_key(self) -> str | None:
        """The ``model.teachers`` key that feeds this target (a :class:`TaughtTargetConfig`'s
        ``teacher``), None for a target without a teacher."""
        return self.config.teacher if isinstance(self.config, TaughtTargetConfig) else None

    def field_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-sample shapes (without B) of the ``requires`` fields this target reads; ``wamkit check``
        refuses a field producer under ``data.fields`` that declares another shape. Default: the
        shapes of :meth:`example`'s batch."""
        _, batch = self.example(1, torch.Generator().manual_seed(0))
        return {k: tuple(batch[k].shape[1:]) for k in self.requires if k in batch}

    def groups(self, geom: Geometry, dims: ModelDims) -> list[TokenGroup]:
        """Token groups this target adds (default: none)."""
        return []

    def rules(self) -> tuple[str, ...]:
        """Mask rules for the groups this target adds."""
        return ()

    def head(self) -> nn.Module | None:
        """Trainable head mapping carrier hidden states to predictions (None: the
        carrier expert's own output head is the prediction)."""
        return None

    @abstractmethod
    def loss(self, prediction: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> TargetOutput:
        """Loss of ``prediction`` against ``batch``."""

    @abstractmethod
    def example(self, batch_size: int, generator: torch.Generator) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """A random carrier input (or prediction) and batch for contract checks."""

    def predict(self, carrier_out: torch.Tensor) -> torch.Tensor:
        """Prediction from the carrier output (through :meth:`head` when it has one)."""
        h = self.head()
        return carrier_out if h is None else h(carrier_out)

    # -- targets fed by a teacher: their config has ``teacher`` (a key of ``model.teachers``)
    def expected(self) -> dict[str, tuple[int, ...]]:
        """Per-sample shapes this target needs from its teacher's ``outputs`` (none by default)."""
        return {}

    def check_teacher(self, name: str, outputs: Mapping[str, tuple[int, ...]]) -> None:
        """Raise a ConfigError naming both config paths when the teacher's outputs do not fit
        :meth:`expected` (checked before training starts)."""
        from wamkit.core.errors import ConfigError

        teacher = self.teacher_key
        for key, want in self.expected().items():
            got = tuple(outputs.get(key, ()))
            if got != want:
                raise ConfigError([f"model.teachers.{teacher}: gives {key} {got or 'nothing'}, target "
                                   f"model.targets.{name} needs {want}{self.shape_hint()}"])

    def shape_hint(self) -> str:
        """Extra words for :meth:`check_teacher`'s error (e.g. the horizon and grid behind the shapes)."""
        return ""

    def from_teacher(self, outputs: Mapping[str, torch.Tensor], spatial_factor: int) -> dict[str, torch.Tensor]:
        """Batch entries from the teacher's outputs stacked per camera (``[B, cameras, ...]``);
        ``spatial_factor`` is the latent codec's γ (for pixel quantities)."""
        raise NotImplementedError(f"target {self.name!r} names a teacher but does not implement from_teacher()")


class FlowConfig(TargetConfig):
    """What every flow target's config holds (a subclass adds ``type`` and may narrow ``predict``)."""
    predict: Literal["velocity", "x0", "residual"] = Field(default="velocity", description=(
        "What the carrier's head outputs: `velocity` ε − x0, `x0` the clean sample, or `residual` the clean "
        "sample minus the reference (video); converted to a velocity for the loss and the sampler."))
    sigma_min: float = Field(default=0.05, gt=0, le=1, description=(
        "σ_min of the x0 → velocity conversion v̂ = (x_σ − x̂0) / max(σ, σ_min) (unused for predict: velocity)."))
    shift: float = Field(default=5.0, gt=0, description="Time shift s of σ = s·u / (1 + (s−1)·u).")
    time_weighting: bool = Field(default=True, description="Multiply each sample's loss by the bell-shaped weight w(t).")
    loss_space: Literal["velocity", "x0"] = Field(default="velocity", description=(
        "The error the loss measures: `velocity` |v̂ − v|², or `x0` the clean-sample error |x̂0 − x0|² = "
        "max(σ, σ_min)²·|v̂ − v|² (σ² for a velocity head), which counts every σ alike in x0 space where "
        "`velocity` weights an x0 / residual head's error by 1/max(σ, σ_min)² (up to 400× at σ_min = 0.05). "
        "Training only: the head, the sampler and inference are the same."))


class FlowTarget(PredictionTarget):
    """A flow-matching target: the core noises its carrier (``video`` or ``action``) with
    :attr:`flow`, trains the head against :meth:`velocity_target` and samples by Euler steps on
    :meth:`to_velocity` of the head output. One flow target per carrier; a carrier without one
    uses a plain velocity-predicting :class:`~wamkit.core.flow.FlowMatching`.

    ``Config`` derives from :class:`FlowConfig` (``shift``, ``predict``, ``sigma_min``).
    """

    def __init__(self, config: ComponentConfig, ctx: BuildContext) -> None:
        super().__init__(config, ctx)
        self.flow = FlowMatching(shift=config.shift)

    @property
    def parameterisation(self) -> str:
        """What the carrier's head predicts: ``velocity``, ``x0`` or ``residual`` (``config.predict``)."""
        return self.config.predict

    def to_velocity(self, raw: torch.Tensor, x_sigma: torch.Tensor, sigma: torch.Tensor,
                    reference: torch.Tensor | None = None) -> torch.Tensor:
        """Velocity ``[B, ...]`` from the head output ``raw`` (same shape as ``x_sigma``).

        ``x_sigma``: the noisy input the head saw; ``sigma`` ``[B]``; ``reference``: the
        last reference frame ``[B, C, 1, h, w]`` (broadcast over future frames), needed for
        ``residual``."""
        mode = self.parameterisation
        if mode == "velocity":
            return raw
        raw = raw.float()  # (x_σ − x̂0)/σ amplifies rounding by up to 1/σ_min: never in bf16
        if mode == "residual":
            if reference is None:
                raise ValueError(f"{self.name}: predict 'residual' needs the reference latent")
            raw = raw + reference.float()
        return self.flow.velocity_from_x0(x_sigma.float(), raw, sigma.to(raw.device), self.config.sigma_min)

    def velocity_target(self, x0: torch.Tensor, noise: torch.Tensor, x_sigma: torch.Tensor,
                        sigma: torch.Tensor) -> torch.Tensor:
        """The training target ``ε − x0``; for x0 / residual heads with the same σ_min clamp as the
        prediction, ``(x_σ − x0) / max(σ, σ_min)``, so a perfect x̂0 has zero loss at every σ and
        the loss is ``|x̂0 − x0|² / max(σ, σ_min)²`` (Li & He 2025 clip both sides)."""
        if self.parameterisation == "velocity":
            return self.flow.velocity(x0, noise)
        return self.flow.velocity_from_x0(x_sigma.float(), x0.float(), sigma.to(x0.device), self.config.sigma_min)


KINDS: dict[str, type[Component]] = {
    "backbone": Backbone,
    "action_expert": ActionExpert,
    "branch": Branch,
    "target": PredictionTarget,
    "mask_policy": MaskPolicy,
    "latent_codec": LatentCodec,
    "text_encoder": TextEncoder,
    "teacher": Teacher,
    "field_producer": FieldProducer,
}
"""Component kind → interface class. Hook ``register_<kind>s`` registers each kind."""
