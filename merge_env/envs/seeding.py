"""Episode seeds of the environments, per the Gymnasium and PettingZoo seeding contracts.

``reset(seed=s)`` re-seeds the env's generator ``np_random`` and runs the episode of seed ``s``
(exactly as before this contract was implemented: explicitly seeded episodes are unchanged);
``reset()`` without a seed continues from ``np_random``: it draws the next episode seed from it.
So ``reset(seed=s)`` followed by any number of ``reset()`` calls gives the same episodes every
time, and an env that was never seeded draws its generator from OS entropy once (Gymnasium's
lazy ``np_random``).

The scenario of an episode seed ``s``: ``SeedSequence(s).spawn(2)`` gives a scenario sequence and
a run sequence (the per-step innovations); the scenario seeds are :func:`scenario_seeds` of a
generator on the scenario sequence. The single-agent / parallel envs take the first for their
episode; :class:`merge_env.envs.vector_env.RampMergeVectorEnv` takes the whole stream (initial and
autoreset scenarios) and draws its innovations from the run sequence, so
``RampMergeVectorEnv(1).reset(seed=s)`` starts the episode of ``RampMergeEnv().reset(seed=s)``
(the same scenario and, while it lasts, the same trajectory under the same actions).
``mergebench/RampMerge-v0`` keeps its earlier scenario seed (:func:`legacy_scenario_seed`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["SCENARIO_SEED_HIGH", "SEED_HIGH", "check_options", "check_seed", "episode_sequences",
           "legacy_scenario_seed", "next_episode_seed", "scenario_seeds"]

SEED_HIGH = 2**63 - 1
"""Episode seeds drawn from ``np_random`` lie in ``[0, SEED_HIGH)``."""

SCENARIO_SEED_HIGH = 2**62
"""Scenario seeds (:func:`merge_env.sim.simulator.sample_scenarios`) lie in ``[0, SCENARIO_SEED_HIGH)``."""


def check_seed(seed: object) -> None:
    """Raise ``ValueError`` unless ``seed`` is ``None`` or an int in ``[0, SEED_HIGH]`` (the
    episode seed is an int64)."""
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                             or not 0 <= seed <= SEED_HIGH):
        shown = "a huge int" if isinstance(seed, int) and abs(seed) > 10**30 else repr(seed)
        raise ValueError(f"seed: must be a non-negative int (at most 2**63 - 1) or None, got {shown}")


def check_options(options: object) -> dict[str, Any]:
    """``reset``'s ``options`` as a dict (``None``: empty).

    Raises:
        ValueError: for anything but a mapping or ``None`` (``options=[1, 2]``).
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"options: expected a dict (e.g. {{'case': case}}) or None, got "
                         f"{type(options).__name__}")
    return dict(options)


def next_episode_seed(seed: int | None, np_random: np.random.Generator) -> int:
    """The seed of the episode a ``reset(seed=seed)`` starts: ``seed`` itself when given, else
    the next draw of ``np_random`` (the generator that the last seeded reset re-seeded)."""
    check_seed(seed)
    if seed is not None:
        return int(seed)
    return int(np_random.integers(0, SEED_HIGH))


def episode_sequences(seed: int | None) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """``(scenario, run)`` seed sequences of episode seed ``seed`` (``None``: OS entropy)."""
    s_scn, s_run = np.random.SeedSequence(seed).spawn(2)
    return s_scn, s_run


def scenario_seeds(rng: np.random.Generator, n: int) -> NDArray[np.int64]:
    """The next ``n`` scenario seeds ``(n,)`` of a stream (a generator on the scenario sequence).

    One 64-bit draw per value (``integers`` over a power-of-two range), so drawing ``n`` at a
    time or all at once gives the same seeds."""
    return rng.integers(0, SCENARIO_SEED_HIGH, n)


def legacy_scenario_seed(s_scn: np.random.SeedSequence) -> int:
    """The scenario seed that ``mergebench/RampMerge-v0`` (and every single / parallel env before
    v1) used for scenario sequence ``s_scn``."""
    return int(s_scn.generate_state(1, np.uint32)[0])
