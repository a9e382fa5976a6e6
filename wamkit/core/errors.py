"""The errors wamkit raises for bad input; each names what is wrong and where.

Every command turns these into one line (or one line per problem) and exit status 2.
"""

from __future__ import annotations


class ConfigError(Exception):
    """Invalid configuration; ``lines`` holds one ``path: message`` per problem."""

    def __init__(self, lines: list[str]):
        self.lines = lines
        super().__init__("\n".join(lines))


class PluginError(RuntimeError):
    """A plugin failed to load, raised in a hook, or broke a registration contract."""


class UnknownComponent(KeyError):
    """A name no loaded plugin registered; names the allowed ones and any plugin that failed to load."""

    def __init__(self, kind: str, name: str, allowed: list[str], broken: dict[str, str] | None = None):
        self.kind, self.name, self.allowed = kind, name, allowed
        msg = f"unknown {kind} {name!r} (allowed: {', '.join(allowed) or 'none registered'})"
        if broken:
            msg += "; disabled plugins: " + "; ".join(broken.values())
        super().__init__(msg)

    def __str__(self) -> str:
        return self.args[0]


class CheckpointError(ValueError):
    """A checkpoint that does not match the model: every offending key is named."""
