"""Seeding: ``np.random.default_rng(seed)`` for many seeds without building a generator per seed.

:func:`pcg64_states` repeats numpy's ``SeedSequence`` and PCG64 seeding over all seeds at once
(compiled, :func:`merge_env.sim.pcg64.seed_states`);
:func:`scenario_generators` yields one generator per seed (one object re-seeded where
:data:`FAST_SEEDING` confirms the clone reproduces numpy here, else ``default_rng`` per seed).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.sim.pcg64 import seed_states

__all__ = ["FAST_SEEDING", "fast_seeding_ok", "pcg64_states", "scenario_generators"]


def pcg64_states(seeds: NDArray[np.int64]) -> list[tuple[int, int]]:
    """``(state, inc)`` of ``PCG64(SeedSequence(s))`` (``np.random.default_rng(s)``) for every
    non-negative seed ``s`` below ``2**63``, without building the generators: the 128-bit
    words of :func:`merge_env.sim.pcg64.seed_states` (numpy's ``SeedSequence`` hashing and
    PCG64 seeding, compiled) as Python ints. Guarded by :func:`fast_seeding_ok`."""
    with np.errstate(over="ignore"):  # the intended wrap-around, where NUMBA_DISABLE_JIT interprets it
        st = seed_states(np.asarray(seeds, dtype=np.int64).reshape(-1)).tolist()
    return [((sh << 64) | sl, (ih << 64) | il) for sh, sl, ih, il in st]


def fast_seeding_ok() -> bool:
    """Whether :func:`pcg64_states` reproduces ``np.random.default_rng`` here (a numpy with
    another seeding would fail this and keep the per-seed generators)."""
    try:
        seeds = np.array([0, 1, 7, 2**31, 2**32 - 1, 2**32, 12345678901234, 2**62 - 1, 2**63 - 1])
        got = pcg64_states(seeds)
        for s, (st, inc) in zip(seeds.tolist(), got):
            ref = np.random.default_rng(s).bit_generator.state
            if ref["bit_generator"] != "PCG64" or ref["state"] != {"state": st, "inc": inc}:
                return False
        return True
    except Exception:  # pragma: no cover - a numpy without these internals
        return False


FAST_SEEDING = fast_seeding_ok()
"""Whether :func:`scenario_generators` may re-seed one generator (checked once at import)."""


def scenario_generators(seeds: NDArray[np.int64]) -> Iterator[np.random.Generator]:
    """The generator ``np.random.default_rng(s)`` of every seed, in order, lazily.

    Where :data:`FAST_SEEDING` holds this is **one** generator re-seeded before each is yielded
    (the states of :func:`pcg64_states`): use each before taking the next.
    """
    if not FAST_SEEDING:
        for s in np.asarray(seeds).tolist():
            yield np.random.default_rng(s)
        return
    rng = np.random.default_rng(0)
    bg = rng.bit_generator
    st: dict[str, Any] = {"bit_generator": "PCG64", "state": {"state": 0, "inc": 0}, "has_uint32": 0,
                          "uinteger": 0}
    for state, inc in pcg64_states(seeds):
        st["state"]["state"], st["state"]["inc"] = state, inc
        bg.state = st
        yield rng
