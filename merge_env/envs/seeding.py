"""Episode seeds of the environments, per the Gymnasium and PettingZoo seeding contracts.

``reset(seed=s)`` re-seeds the env's generator ``np_random`` and runs the episode of seed ``s``
(exactly as before this contract was implemented: explicitly seeded episodes are unchanged);
``reset()`` without a seed continues from ``np_random``: it draws the next episode seed from it.
So ``reset(seed=s)`` followed by any number of ``reset()`` calls gives the same episodes every
time, and an env that was never seeded draws its generator from OS entropy once (Gymnasium's
lazy ``np_random``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["SEED_HIGH", "check_options", "check_seed", "next_episode_seed"]

SEED_HIGH = 2**63 - 1
"""Episode seeds drawn from ``np_random`` lie in ``[0, SEED_HIGH)``."""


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
