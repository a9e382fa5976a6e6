"""Hook specifications: the only ways a plugin extends wamkit.

Every component hook has the form ``register_<kind>s(register)``. The plugin calls
``register(ComponentClass)`` once per component; the core (not the plugin) checks the
class against its kind's interface, rejects duplicate names (naming both plugins) and
remembers which plugin contributed what. Built-in components go through exactly the
same hooks (see ``wamkit.core.registry.DEFAULT_PLUGINS``).

A ``Register`` callback is ``register(obj)`` (presets also take ``name=``) and returns ``obj``.
"""

from __future__ import annotations

from typing import Any, Callable

import pluggy

hookspec = pluggy.HookspecMarker("wamkit")
hookimpl = pluggy.HookimplMarker("wamkit")

Register = Callable[..., Any]


@hookspec
def register_backbones(register: Register) -> None:
    """Register video backbones: the video DiT expert (Wan2.2 style).

    ``wamkit.core.plan.geometry()`` reads the patch from ``Backbone.patch_of(config)`` (the
    config's ``patch``, e.g. ``(1, 2, 2)``), never from a built instance, and
    ``pretrained_prediction(config)`` says what loaded weights predict (``wamkit check`` refuses a
    video target whose ``predict`` disagrees).

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.Backbone` that has a unique ``name`` and a ``Config``.
    """


@hookspec
def register_action_experts(register: Register) -> None:
    """Register action experts: the action DiT that denoises action chunks ``[B, Ha, A]``.

    Joint attention concatenates every expert's q/k/v, so an action expert has the backbone's
    ``num_layers``, ``num_heads`` and ``head_dim`` (they come from ``model.dims``); only its
    hidden and FFN widths differ.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.ActionExpert`.
    """


@hookspec
def register_branches(register: Register) -> None:
    """Register branches: extra experts that run in a span of layers (e.g. MT-WAM's
    dual-stream dynamic branch copied from the backbone's last blocks).

    A branch's streams are token groups that targets add (subclass ``wamkit.api.StreamTarget``);
    the plan gives them the branch's ``layer_span``.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.Branch`.
    """


@hookspec
def register_targets(register: Register) -> None:
    """Register prediction targets (video and action flow matching, motion, features...).

    A target declares the token groups it adds and their mask rules, which expert or branch
    stream carries it, its teacher, head, loss and weight, and the batch keys it needs. Several
    instances of one target type may sit side by side under ``model.targets`` (each with its own
    stream name). ``wamkit check`` refuses a required batch key that nothing produces, a teacher
    key that is not under ``model.teachers``, a teacher whose declared outputs do not fit, and a
    stream name used twice, each with its config path.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.PredictionTarget`.
    """


@hookspec
def register_mask_policies(register: Register) -> None:
    """Register attention-mask policies: declarative block rules over named token groups.

    A policy gives the trunk groups and ``query -> keys[: pattern]`` rules; the core builds the
    boolean mask from them (a policy computes no indices), adds the targets' rules and the
    config's ``extra_rules``, and refuses rows that see nothing or an inference group that reads a
    training-only group. To change a built-in's attention, subclass it and extend its ``rules``.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.MaskPolicy`.
    """


@hookspec
def register_latent_codecs(register: Register) -> None:
    """Register latent codecs (frozen video encoders/decoders, e.g. the Wan2.2 VAE).

    A codec declares its geometry from its config alone (``declared(config)``: channels, spatial
    and temporal factors); the plan reads only that, and the training pipeline refuses a built
    codec that reports other values.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.LatentCodec`.
    """


@hookspec
def register_text_encoders(register: Register) -> None:
    """Register frozen text encoders (umT5, MiniLM...).

    ``width_of(config)`` gives the width before the encoder is loaded; ``wamkit check`` compares
    it with ``model.dims.text_dim``.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.TextEncoder`.
    """


@hookspec
def register_teachers(register: Register) -> None:
    """Register teachers: frozen extractors that turn raw frames into target tensors
    (point trackers, visual-feature encoders, depth...).

    A config lists teachers by name under ``model.teachers``; a target names its teacher in its
    ``teacher`` field and turns the outputs into the batch fields of its ``produces``
    (``from_teacher``). Training runs each teacher per camera and caches its outputs per window.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.Teacher`.
    """


@hookspec
def register_field_producers(register: Register) -> None:
    """Register field producers: components that add per-window batch fields read from the
    dataset (``data.fields`` in a config), for targets whose ``requires`` nothing else produces.

    A producer declares from its config alone the columns it reads and the fields it gives; the
    data loader runs ``produce`` on every window (a produced field that differs from the
    declaration is a data error naming ``data.fields.<name>``).

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.FieldProducer`.
    """


@hookspec
def register_simulators(register: Register) -> None:
    """Register simulators: the benchmarks ``wamkit eval --env <name>`` runs (Meta-World, Push-T,
    LIBERO are built-in simulator plugins).

    A simulator declares its default tasks, episode limit, whether several of its envs may run in
    lockstep in one process and whether it takes wamkit's perturbation cells; ``check()`` says what
    is missing before any worker starts, ``make(task, ...)`` builds one env, ``expert(task)`` gives
    its scripted oracle. The contract suite resets every available simulator twice with one seed and
    checks the observations' keys, dtypes and shapes.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.simulators.Simulator` that has a unique ``name``.
    """


@hookspec
def register_mask_patterns(register: Register) -> None:
    """Register mask patterns: what a mask rule's ``: pattern`` means (``full``, ``none``,
    ``frame_causal``, ``same_frame``, ``diagonal`` are built in).

    ``block(query, key)`` returns the boolean ``[Lq, Lk]`` block of two token groups (True: may
    attend); the core checks its dtype and shape wherever a mask is built, and the contract suite
    tries it on groups of several lengths and frame sizes.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.masks.MaskPattern` that has a unique ``name``.
    """


@hookspec
def register_inference_modes(register: Register) -> None:
    """Register inference modes: how actions are sampled (``cached``, ``joint``, ``two_stage`` are
    built in). A mask policy names its mode in ``inference()``; ``plan()`` refuses a name that is not
    registered, and a ``closed`` mode's mask must keep inference tokens off training-only tokens.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.inference.InferenceMode` that has a unique ``name``.
    """


@hookspec
def register_attention_backends(register: Register) -> None:
    """Register attention kernels, chosen by ``model.attention`` (``sdpa``, ``math`` are built in).
    The contract suite compares each with the ``math`` reference under masks of every form.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.attention.AttentionBackend` that has a unique ``name``.
    """


@hookspec
def register_presets(register: Register) -> None:
    """Register presets: named configurations, validated when they are used.

    Registering a path reads the YAML once, for the name; later uses read the file. A preset may
    ``extends:`` one or more presets, other plugins' included: parents merge in order, then the
    preset itself. Mappings merge deeply, ``null`` removes an inherited key, a list replaces the
    inherited list, and a mapping whose ``type`` changes is replaced whole.

    :param register: call ``register(path)`` with the path of a YAML preset file, or
        ``register(mapping, name=...)`` with an already parsed preset. The preset's
        ``name`` field (or the file stem) is its registered name.
    """


@hookspec
def register_commands(register: Register) -> None:
    """Register CLI verbs: ``wamkit <verb> ...``.

    Verbs share one namespace with the built-ins (a taken name is refused like a component's).
    A verb that raises ``ConfigError`` exits 2 with one ``path: message`` line per problem; a
    ``ValueError`` or mask-rule error exits 2 and a ``PluginError`` 3, each as one line. An
    exception raised inside a plugin's component, simulator, mask pattern, inference mode or
    attention backend while a verb runs (in its process, a data-loader worker or an eval worker;
    in the method itself, a helper it calls or a classmethod such as ``fit``) is reported as one
    line naming the plugin, the component and its config path (``--env NAME`` for a simulator;
    exit 3; ``wamkit --debug`` shows the traceback). A target's ``loss`` that is not a scalar is
    a ``PluginError`` naming the target.

    :param register: call ``register(command)`` with a :class:`wamkit.cli.Command`
        (a name, a help line, an ``add_arguments(parser)`` and a ``run(args) -> int``), or any
        object with those four attributes (the registry refuses one without them).
    """
