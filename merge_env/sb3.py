"""stable-baselines3 integration, at the import path users look for: ``merge_env.sb3.SB3VecEnv``.

The adapter lives with the environments (:mod:`merge_env.envs.sb3`, one module per env shell);
this module only re-exports it.
"""

from merge_env.envs.sb3 import SB3VecEnv

__all__ = ["SB3VecEnv"]
