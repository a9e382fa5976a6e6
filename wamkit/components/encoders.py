"""Built-in frozen encoders: latent codecs (space-to-depth, the data-fitted conv VAE, the
Wan2.2 VAE) and text encoders (MiniLM, umT5)."""

from __future__ import annotations

from wamkit.components.codecs.conv_vae import ConvVAE
from wamkit.components.codecs.fixed import SpaceToDepth, Wan22VAE
from wamkit.components.text import MiniLMText, UMT5Text
from wamkit.core.hookspecs import hookimpl


@hookimpl
def register_latent_codecs(register):
    register(SpaceToDepth)
    register(ConvVAE)
    register(Wan22VAE)


@hookimpl
def register_text_encoders(register):
    register(MiniLMText)
    register(UMT5Text)
