"""The error every contract check raises, and the one way checks word it."""

from __future__ import annotations


class ContractError(AssertionError):
    """A component broke its kind's contract."""


def fail(cls: type, msg: str) -> None:
    """Raise :class:`ContractError` naming ``cls``'s kind, name and class."""
    raise ContractError(f"{cls.kind} {cls.name!r} ({cls.__module__}.{cls.__qualname__}): {msg}")
