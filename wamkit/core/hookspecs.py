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
    """Register video backbones (the video DiT expert).

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.Backbone` that has a unique ``name`` and a ``Config``.
    """


@hookspec
def register_action_experts(register: Register) -> None:
    """Register action experts (the action DiT that denoises action chunks).

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.ActionExpert`.
    """


@hookspec
def register_branches(register: Register) -> None:
    """Register branches: extra experts that run in a span of layers (e.g. MT-WAM's
    dual-stream dynamic branch copied from the backbone's last blocks).

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.Branch`.
    """


@hookspec
def register_targets(register: Register) -> None:
    """Register prediction targets (video and action flow matching, motion, features...).

    A target declares the token groups it adds, which expert or branch stream carries
    them, its teacher, head, loss, weight and the batch keys it needs.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.PredictionTarget`.
    """


@hookspec
def register_mask_policies(register: Register) -> None:
    """Register attention-mask policies: declarative block rules over named token groups.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.MaskPolicy`.
    """


@hookspec
def register_latent_codecs(register: Register) -> None:
    """Register latent codecs (frozen video encoders/decoders, e.g. the Wan2.2 VAE).

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.LatentCodec`.
    """


@hookspec
def register_text_encoders(register: Register) -> None:
    """Register frozen text encoders (umT5, MiniLM...).

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.TextEncoder`.
    """


@hookspec
def register_teachers(register: Register) -> None:
    """Register teachers: frozen extractors that turn raw frames into target tensors
    (point trackers, visual-feature encoders, depth...).

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.Teacher`.
    """


@hookspec
def register_field_producers(register: Register) -> None:
    """Register field producers: components that add per-window batch fields read from the
    dataset (``data.fields`` in a config), for targets whose ``requires`` nothing else produces.

    :param register: call ``register(cls)`` with a subclass of
        :class:`wamkit.core.interfaces.FieldProducer`.
    """


@hookspec
def register_presets(register: Register) -> None:
    """Register presets: named, validated configurations.

    :param register: call ``register(path)`` with the path of a YAML preset file, or
        ``register(mapping, name=...)`` with an already parsed preset. The preset's
        ``name`` field (or the file stem) is its registered name.
    """


@hookspec
def register_commands(register: Register) -> None:
    """Register CLI verbs: ``wamkit <verb> ...``.

    :param register: call ``register(command)`` with a :class:`wamkit.cli.Command`
        (a name, a help line, an ``add_arguments(parser)`` and a ``run(args) -> int``).
    """
