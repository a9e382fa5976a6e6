"""wamkit: a plugin-based framework for World Action Models.

Public surface: ``hookimpl`` / ``hookspec`` for plugin authors, the component
interfaces in :mod:`wamkit.interfaces`, config resolution in :mod:`wamkit.config`.
"""

from .hookspecs import hookimpl, hookspec

__version__ = "0.1.0"

__all__ = ["__version__", "hookimpl", "hookspec"]
