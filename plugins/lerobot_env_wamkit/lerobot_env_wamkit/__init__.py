"""wamkit's Meta-World robustness suite as a lerobot env plugin.

lerobot's CLIs (``lerobot-eval``, ``lerobot-train``, ...) import every installed distribution
whose name starts with ``lerobot_env_`` (``register_third_party_plugins``); importing this package
registers the env config ``wamkit_metaworld`` (:class:`~lerobot_env_wamkit.config.WamkitMetaWorldEnv`)::

    lerobot-eval --policy.path=<pretrained_model> --env.type=wamkit_metaworld --env.task=push-v3 \\
        --env.axis=lighting --env.level=2 --seed=0 --eval.n_episodes=10 --eval.batch_size=5

The envs are :class:`~lerobot_env_wamkit.env.WamkitSuiteEnv` (wamkit's
``MetaWorldGymEnv``, seeded so that lerobot's episode seeds are wamkit's episode indices). See
``docs/lerobot-env.md``. Importing this package is light: Meta-World and MuJoCo load when a
config is built.
"""

from lerobot_env_wamkit.config import DEMO_TASKS, ENV_TYPE, WamkitEnvConfigError, WamkitMetaWorldEnv

__version__ = "0.1.0"
__all__ = ["DEMO_TASKS", "ENV_TYPE", "WamkitEnvConfigError", "WamkitMetaWorldEnv"]
