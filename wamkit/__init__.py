"""wamkit: a plugin-based framework for World Action Models.

Public surface: ``hookimpl`` / ``hookspec`` for plugin authors, the component
interfaces in :mod:`wamkit.interfaces`, config resolution in :mod:`wamkit.config`.
"""

from .hookspecs import hookimpl, hookspec

__version__ = "0.1.0"

__all__ = ["__version__", "hookimpl", "hookspec", "load_policy"]


def load_policy(path, **kwargs):
    """A trained run or checkpoint as a closed-loop policy (see :mod:`wamkit.eval.policy`):
    ``wamkit.load_policy("runs/mt-wam").act(observation)``."""
    from .eval.policy import load_policy as _load

    return _load(path, **kwargs)
