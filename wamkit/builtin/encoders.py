"""Built-in frozen encoders: latent codecs (space-to-depth, the data-fitted conv VAE, the
Wan2.2 VAE) and text encoders (MiniLM, umT5)."""

from __future__ import annotations

from ..codecs import SpaceToDepth, Wan22VAE
from ..hookspecs import hookimpl
from ..learned_codec import ConvVAE
from ..text import MiniLMText, UMT5Text


@hookimpl
def register_latent_codecs(register):
    register(SpaceToDepth)
    register(ConvVAE)
    register(Wan22VAE)


@hookimpl
def register_text_encoders(register):
    register(MiniLMText)
    register(UMT5Text)
