"""wamkit: a plugin-based framework for World Action Models.

Public surface: :func:`load_policy` for users, :mod:`wamkit.api` for plugin authors (the
interfaces, the hook markers, the helpers a plugin needs).
"""

import os

# MuJoCo picks its GL platform when it is first imported (by any simulator: Meta-World, LIBERO's
# robosuite, lerobot's env plugins), so headless EGL is the default from the first wamkit import
# on; set MUJOCO_GL yourself (osmesa, glfw) to choose another.
os.environ.setdefault("MUJOCO_GL", "egl")

from wamkit import _moved  # noqa: E402
from wamkit.core import __version__  # noqa: E402
from wamkit.core.hookspecs import hookimpl, hookspec  # noqa: E402

_moved.install()  # `import wamkit.config` (a pre-0.1 path) names wamkit.api instead of failing bare

__all__ = ["__version__", "hookimpl", "hookspec", "load_policy"]


def load_policy(path, **kwargs):
    """A trained run or checkpoint as a closed-loop policy (see :mod:`wamkit.runtime.eval.policy`):
    ``wamkit.load_policy("runs/mt-wam").act(observation)``."""
    from wamkit.runtime.eval.policy import load_policy as _load

    return _load(path, **kwargs)
