"""The core: interfaces, hook specifications, registry, config, plan, tokens, masks, MoT, flow.
It imports nothing else of wamkit; everything else is built on it."""

__version__ = "0.1.0"
