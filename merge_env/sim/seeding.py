"""Seeding: ``np.random.default_rng(seed)`` for many seeds without building a generator per seed.

:func:`pcg64_states` repeats numpy's ``SeedSequence`` and PCG64 seeding over all seeds at once;
:func:`scenario_generators` yields one generator per seed (one object re-seeded where
:data:`FAST_SEEDING` confirms the clone reproduces numpy here, else ``default_rng`` per seed).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["FAST_SEEDING", "fast_seeding_ok", "pcg64_states", "scenario_generators"]

_M32 = 0xFFFFFFFF
_PCG_MULT = (0x2360ED051FC65DA4 << 64) + 0x4385DF649FCCF645
_M128 = (1 << 128) - 1


def pcg64_states(seeds: NDArray[np.int64]) -> list[tuple[int, int]]:
    """``(state, inc)`` of ``PCG64(SeedSequence(s))`` (``np.random.default_rng(s)``) for every
    non-negative seed ``s`` below ``2**64``, without building the generators.

    Repeats numpy's ``SeedSequence`` (pool of 4 32-bit words mixed from the seed's two 32-bit
    words, ``generate_state(4, uint64)``) over all seeds at once on uint32 arrays (wrapping
    arithmetic, the hash constants do not depend on the data), then PCG64's seeding
    (``pcg_setseq_128_srandom_r``) on Python ints. Guarded by :func:`fast_seeding_ok`."""
    u = np.asarray(seeds).astype(np.uint64)
    ent = [(u & np.uint64(_M32)).astype(np.uint32), (u >> np.uint64(32)).astype(np.uint32)]
    hc = [0x43B0D7E5]

    def hashmix(val: NDArray[np.uint32]) -> NDArray[np.uint32]:
        val = val ^ np.uint32(hc[0])
        hc[0] = (hc[0] * 0x931E8875) & _M32
        val = val * np.uint32(hc[0])
        return val ^ (val >> np.uint32(16))

    def mix(x: NDArray[np.uint32], y: NDArray[np.uint32]) -> NDArray[np.uint32]:
        r = np.uint32(0xCA01F9DD) * x - np.uint32(0x4973F715) * y
        return r ^ (r >> np.uint32(16))

    zero = np.zeros_like(ent[0])
    pool = [hashmix(ent[i] if i < 2 else zero) for i in range(4)]
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                pool[i_dst] = mix(pool[i_dst], hashmix(pool[i_src]))
    hb = 0x8B51F9DD
    words = []
    for i in range(8):
        val = pool[i % 4] ^ np.uint32(hb)
        hb = (hb * 0x58F38DED) & _M32
        val = val * np.uint32(hb)
        words.append((val ^ (val >> np.uint32(16))).astype(np.uint64))
    w64 = [(words[2 * k + 1] << np.uint64(32)) | words[2 * k] for k in range(4)]
    out = []
    for v0, v1, v2, v3 in zip(*(w.tolist() for w in w64)):
        initstate, initseq = (v0 << 64) | v1, (v2 << 64) | v3
        inc = ((initseq << 1) | 1) & _M128
        st = (inc * 1) & _M128  # state 0, one step: 0 * mult + inc
        st = ((st + initstate) * _PCG_MULT + inc) & _M128
        out.append((st, inc))
    return out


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
