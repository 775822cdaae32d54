"""merge_env: the ramp-merge road, vehicles, simulator, environments, data and prototypes.

Nothing here imports :mod:`predictors` or :mod:`eval` at module level; the what-if API takes a
predictor object.
"""

import importlib.abc
import importlib.util
import sys

from merge_env.config import DEFAULT_TIME, Mode, Outcome, Role, TimeConfig
from merge_env.road import OFF_ROAD, RoadGeometry
from merge_env.samples import DEFAULT_PATTERNS, QueryBatch, SampleBatch, split_by_case
from merge_env.tracks import Case, Track

__version__ = "0.1.0"

GYM_ENV_ID = "mergebench/RampMerge-v1"
"""The Gymnasium id of the host env (docs/environments/gym.md)."""

GYM_ENV_ID_V0 = "mergebench/RampMerge-v0"
"""The host env before the v1 rewards (kept for earlier results; version history in the docs)."""

PLAN_CHOICE_ENV_ID = "mergebench/PlanChoice-v0"
"""The Gymnasium id of the decision-level plan-choice env (:class:`eval.rl.PlanChoiceEnv`)."""

PLAN_CHOICE_CRITICAL_ENV_ID = "mergebench/PlanChoiceCritical-v0"
"""The plan-choice env on critical scenarios, where predictions matter (:data:`eval.rl.CRITICAL_PRESET`)."""


def _register_gym() -> None:
    """Register the Gymnasium envs (entry point strings: nothing heavy is imported)."""
    # imported here: gymnasium loads only when the registration hook runs
    import gymnasium

    if GYM_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ENV_ID, entry_point="merge_env.envs.gym_env:RampMergeEnv",
                           vector_entry_point="merge_env.envs.gym_env:make_vector")
    if GYM_ENV_ID_V0 not in gymnasium.registry:
        # no vector entry point: make_vec(v0) stays the SyncVectorEnv it was
        gymnasium.register(id=GYM_ENV_ID_V0, entry_point="merge_env.envs.gym_env:RampMergeEnvV0")
    if PLAN_CHOICE_ENV_ID not in gymnasium.registry:
        # an upper bound: the default 40 s time limit over the 0.5 s decision interval (the env
        # truncates itself on its own clock, after 79 decisions at the defaults)
        gymnasium.register(id=PLAN_CHOICE_ENV_ID, entry_point="eval.rl:PlanChoiceEnv",
                           max_episode_steps=80)
    if PLAN_CHOICE_CRITICAL_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=PLAN_CHOICE_CRITICAL_ENV_ID, entry_point="eval.rl:make_critical_env",
                           max_episode_steps=80)


def _install_gym_registration() -> None:
    """Register now if Gymnasium is loaded, else right after it is first imported.

    Importing Gymnasium costs ~0.4 s, so ``import merge_env`` does not do it; a one-shot
    import hook registers the env as soon as anything imports ``gymnasium``.
    """

    if "gymnasium" in sys.modules:
        _register_gym()
        return

    class _GymHook(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):  # type: ignore[no-untyped-def]
            if name != "gymnasium":
                return None
            if self in sys.meta_path:
                sys.meta_path.remove(self)
            spec = importlib.util.find_spec(name)
            if spec is None or spec.loader is None:
                return spec
            loader = spec.loader
            orig = loader.exec_module

            def exec_module(module):  # type: ignore[no-untyped-def]
                orig(module)
                _register_gym()

            loader.exec_module = exec_module  # type: ignore[method-assign]
            return spec

    sys.meta_path.insert(0, _GymHook())


_install_gym_registration()


def __getattr__(name: str):  # type: ignore[no-untyped-def]
    """Lazy exports of the environments (they import PettingZoo / Gymnasium)."""
    if name == "RampMergeParallelEnv":
        # imported here: the envs (PettingZoo, Gymnasium, the kernels) load only when first used
        from merge_env.envs.parallel_env import RampMergeParallelEnv

        return RampMergeParallelEnv
    if name == "RampMergeEnv":
        # imported here, as above
        from merge_env.envs.gym_env import RampMergeEnv

        return RampMergeEnv
    if name == "RampMergeVectorEnv":
        # imported here, as above
        from merge_env.envs.vector_env import RampMergeVectorEnv

        return RampMergeVectorEnv
    raise AttributeError(f"module 'merge_env' has no attribute {name!r}")

__all__ = [
    "DEFAULT_PATTERNS",
    "DEFAULT_TIME",
    "GYM_ENV_ID",
    "GYM_ENV_ID_V0",
    "OFF_ROAD",
    "PLAN_CHOICE_CRITICAL_ENV_ID",
    "PLAN_CHOICE_ENV_ID",
    "Case",
    "Mode",
    "Outcome",
    "QueryBatch",
    "RampMergeEnv",
    "RampMergeParallelEnv",
    "RampMergeVectorEnv",
    "RoadGeometry",
    "Role",
    "SampleBatch",
    "TimeConfig",
    "Track",
    "__version__",
    "split_by_case",
]
