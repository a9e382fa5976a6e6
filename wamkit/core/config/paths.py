"""The one type of every local path a user types into a config (``LocalPath``): ``~`` and
``$VAR`` / ``${VAR}`` are expanded the same way for every field, and a path naming an unset
variable, or an empty one, is refused — no folder literally named ``~`` or ``${HOME}``."""

from __future__ import annotations

import os
import re
from typing import Annotated

from pydantic import AfterValidator

_LEFT = re.compile(r"\$(\{[A-Za-z_][A-Za-z0-9_]*\}|[A-Za-z_][A-Za-z0-9_]*)")


def expand_path(value: str) -> str:
    """``value`` with ``~`` and environment variables expanded (``ValueError`` for an unset one)."""
    if not value.strip():
        raise ValueError("an empty path (leave the field out, or name a folder or file)")
    if "\0" in value:
        raise ValueError("holds a NUL character")
    out = os.path.expandvars(os.path.expanduser(value))
    left = _LEFT.search(out)
    if left:
        name = left.group(1).strip("{}")
        raise ValueError(f"names the environment variable {name}, which is not set")
    return out


LocalPath = Annotated[str, AfterValidator(expand_path)]
"""A local file or folder path in a config: expanded by :func:`expand_path` when validated."""
