"""numpy's ``default_rng(seed)`` streams in numba: many seeds' draws in one compiled call.

The scene sampler draws every scenario from its own ``np.random.default_rng(seed)``
(:mod:`merge_env.sim.draws`, per-scenario layout). Through numpy that is a few generator calls
per scenario, each with a fixed cost of about a microsecond, plus re-seeding the generator; here
the same arithmetic runs in one ``@njit`` loop over the seeds:

* *seeding* (:func:`seed_states`): ``SeedSequence(seed).generate_state(4, uint64)`` (the
  entropy's two 32-bit words hashed into a pool of 4 and mixed, then 8 output words) and
  PCG64's ``pcg_setseq_128_srandom_r`` on 128-bit integers kept as ``(hi, lo)`` uint64 pairs;
* *draws* (:func:`draw_rows`): PCG64's step (128-bit LCG, XSL-RR output), ``random()``
  (``(next64 >> 11) * 2**-53``) and ``standard_normal()`` (numpy's 256-layer ziggurat,
  ``random_standard_normal`` of ``distributions.c``, with its own tables as numba ships them,
  ``numba.np.random._constants``, copied from numpy's ``ziggurat_constants.h``).

numpy stays the reference: :data:`NUMBA_STREAMS` holds only where this reproduces
``default_rng`` bit for bit on a set of seeds and draws (checked once at import, rejection paths
of the ziggurat included); where it does not (another numpy, a libm whose ``exp`` / ``log1p``
round differently, or ``NUMBA_DISABLE_JIT=1``), :mod:`merge_env.sim.draws` keeps numpy's
generators. The tests compare the
two on many seeds and every preset.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit
from numpy.typing import NDArray

try:  # numpy's ziggurat tables, as numba's own Generator support carries them
    from numba.np.random._constants import (
        fi_double,
        ki_double,
        wi_double,
        ziggurat_nor_inv_r,
        ziggurat_nor_r,
    )
except ImportError:  # pragma: no cover - a numba without them: numpy's generators are used
    ki_double = np.zeros(256, np.uint64)
    wi_double = fi_double = np.zeros(256)
    ziggurat_nor_r = ziggurat_nor_inv_r = 0.0

__all__ = [
    "NORMAL",
    "NUMBA_STREAMS",
    "UNIFORM",
    "draw_rows",
    "generator_words",
    "numba_streams_ok",
    "seed_states",
    "standard_normals",
]

NORMAL = 0
"""Group kind of :func:`draw_rows`: standard normals (``Generator.standard_normal``)."""
UNIFORM = 1
"""Group kind of :func:`draw_rows`: uniforms on ``[0, 1)`` (``Generator.random``)."""

_KI = np.ascontiguousarray(ki_double, np.uint64)
_WI = np.ascontiguousarray(wi_double, np.float64)
_FI = np.ascontiguousarray(fi_double, np.float64)
_NOR_R = float(ziggurat_nor_r)
_NOR_INV_R = float(ziggurat_nor_inv_r)

_U = np.uint64
_M32 = _U(0xFFFFFFFF)
_S16, _S32, _S11, _S8, _S1, _S58 = _U(16), _U(32), _U(11), _U(8), _U(1), _U(58)
_MULT_HI, _MULT_LO = _U(0x2360ED051FC65DA4), _U(0x4385DF649FCCF645)
"""PCG64's 128-bit LCG multiplier (``PCG_DEFAULT_MULTIPLIER_128``), high and low words."""
# SeedSequence's hash constants (numpy/random/bit_generator.pyx)
_INIT_A, _MULT_A = _U(0x43B0D7E5), _U(0x931E8875)
_INIT_B, _MULT_B = _U(0x8B51F9DD), _U(0x58F38DED)
_MIX_L, _MIX_R = _U(0xCA01F9DD), _U(0x4973F715)
_TWO_M53 = 1.0 / 9007199254740992.0


@njit(cache=True, inline="always")
def _mul64(a: np.uint64, b: np.uint64) -> tuple[np.uint64, np.uint64]:
    """The 128-bit product ``a * b`` of two uint64 as ``(hi, lo)`` (32-bit halves)."""
    a0, a1, b0, b1 = a & _M32, a >> _S32, b & _M32, b >> _S32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> _S32) + (p01 & _M32) + (p10 & _M32)
    return p11 + (p01 >> _S32) + (p10 >> _S32) + (mid >> _S32), (p00 & _M32) | (mid << _S32)


@njit(cache=True, inline="always")
def _lcg(hi: np.uint64, lo: np.uint64, inc_hi: np.uint64, inc_lo: np.uint64
         ) -> tuple[np.uint64, np.uint64]:
    """One PCG64 step ``state * MULT + inc`` mod ``2**128`` (``pcg_setseq_128_step_r``)."""
    ph, pl = _mul64(lo, _MULT_LO)
    ph = ph + lo * _MULT_HI + hi * _MULT_LO
    nl = pl + inc_lo
    return ph + inc_hi + (_U(1) if nl < pl else _U(0)), nl


@njit(cache=True, inline="always")
def _next64(st: NDArray[np.uint64]) -> np.uint64:
    """PCG64's ``next64``: step ``st = [hi, lo, inc_hi, inc_lo]`` in place, XSL-RR output."""
    hi, lo = _lcg(st[0], st[1], st[2], st[3])
    st[0], st[1] = hi, lo
    v, rot = hi ^ lo, hi >> _S58
    return (v >> rot) | (v << ((_U(64) - rot) & _U(63)))


@njit(cache=True, inline="always")
def _next_double(st: NDArray[np.uint64]) -> float:
    """``Generator.random()``: ``(next64 >> 11) * 2**-53``."""
    return float(_next64(st) >> _S11) * _TWO_M53


@njit(cache=True, error_model="numpy", inline="always")
def _standard_normal(st: NDArray[np.uint64]) -> float:
    """``Generator.standard_normal()``: numpy's ``random_standard_normal`` (ziggurat), line by line."""
    while True:
        r = _next64(st)
        idx = np.intp(r & _U(0xFF))
        r = r >> _S8
        rabs = (r >> _S1) & _U(0x000FFFFFFFFFFFFF)
        x = float(rabs) * _WI[idx]
        if r & _S1:
            x = -x
        if rabs < _KI[idx]:
            return x  # 99.3% of the draws
        if idx == 0:  # the tail beyond the base layer
            while True:
                xx = -_NOR_INV_R * np.log1p(-_next_double(st))
                yy = -np.log1p(-_next_double(st))
                if yy + yy > xx * xx:
                    return -(_NOR_R + xx) if (rabs >> _S8) & _S1 else _NOR_R + xx
        elif (_FI[idx - 1] - _FI[idx]) * _next_double(st) + _FI[idx] < np.exp(-0.5 * x * x):
            return x


@njit(cache=True, inline="always")
def _hashmix(value: np.uint64, hc: np.uint64) -> tuple[np.uint64, np.uint64]:
    """SeedSequence's ``hashmix`` of a 32-bit ``value`` with hash constant ``hc``: ``(out, next hc)``."""
    value = value ^ hc
    hc = (hc * _MULT_A) & _M32
    value = (value * hc) & _M32
    return value ^ (value >> _S16), hc


@njit(cache=True, inline="always")
def _mix(x: np.uint64, y: np.uint64) -> np.uint64:
    r = ((_MIX_L * x) & _M32) - ((_MIX_R * y) & _M32)
    r = r & _M32
    return r ^ (r >> _S16)


@njit(cache=True)
def seed_states(seeds: NDArray[np.int64]) -> NDArray[np.uint64]:
    """PCG64 states of ``np.random.default_rng(s)`` for non-negative seeds ``s < 2**63``.

    Returns:
        ``(B, 4)`` uint64: ``state_hi, state_lo, inc_hi, inc_lo`` of each seed's generator.
    """
    B = seeds.shape[0]
    out = np.empty((B, 4), np.uint64)
    pool = np.empty(4, np.uint64)
    for b in range(B):
        s = _U(seeds[b])
        hc = _INIT_A
        for i in range(4):  # entropy: the seed's two 32-bit words (the high one 0 below 2**32)
            word = s & _M32 if i == 0 else (s >> _S32 if i == 1 else _U(0))
            pool[i], hc = _hashmix(word, hc)
        for i_src in range(4):
            for i_dst in range(4):
                if i_src != i_dst:
                    h, hc = _hashmix(pool[i_src], hc)
                    pool[i_dst] = _mix(pool[i_dst], h)
        hb = _INIT_B
        w = np.empty(4, np.uint64)
        for k in range(4):  # generate_state(4, uint64): 8 words, little-endian pairs
            half = np.empty(2, np.uint64)
            for j in range(2):
                val = pool[(2 * k + j) % 4] ^ hb
                hb = (hb * _MULT_B) & _M32
                val = (val * hb) & _M32
                half[j] = val ^ (val >> _S16)
            w[k] = (half[1] << _S32) | half[0]
        # pcg_setseq_128_srandom_r(initstate = w0:w1, initseq = w2:w3)
        inc_hi = (w[2] << _S1) | (w[3] >> _U(63))
        inc_lo = (w[3] << _S1) | _U(1)
        hi, lo = _lcg(_U(0), _U(0), inc_hi, inc_lo)
        nl = lo + w[1]
        hi, lo = hi + w[0] + (_U(1) if nl < lo else _U(0)), nl
        hi, lo = _lcg(hi, lo, inc_hi, inc_lo)
        out[b, 0], out[b, 1], out[b, 2], out[b, 3] = hi, lo, inc_hi, inc_lo
    return out


@njit(cache=True, error_model="numpy")
def standard_normals(st: NDArray[np.uint64], out: NDArray[np.float64]) -> None:
    """``Generator.standard_normal(out=out)`` for a 1-D ``out`` of the generator whose PCG64 words
    are ``st`` (:func:`generator_words`): the same values in the same order, ``st`` stepped in
    place (about 4 ns a value here against numpy's 10-13, for the vector env's innovations)."""
    for i in range(out.shape[0]):
        out[i] = _standard_normal(st)


@njit(cache=True, error_model="numpy")
def draw_rows(seeds: NDArray[np.int64], kinds: NDArray[np.int64], counts: NDArray[np.int64]
              ) -> NDArray[np.float64]:
    """Each seed's ``default_rng`` drawing groups of values in order.

    Args:
        seeds: ``(B,)`` non-negative seeds below ``2**63``.
        kinds, counts: ``(G,)`` the groups: :data:`NORMAL` (``standard_normal(count)``) or
            :data:`UNIFORM` (``random(count)``).

    Returns:
        ``(B, counts.sum())``: row ``b`` the groups' values of seed ``b``'s generator, group by
        group (what those calls on ``np.random.default_rng(seeds[b])`` return, concatenated).
    """
    states = seed_states(seeds)
    B, n = seeds.shape[0], 0
    for g in range(counts.shape[0]):
        n += counts[g]
    out = np.empty((B, n))
    st = np.empty(4, np.uint64)
    for b in range(B):
        for k in range(4):
            st[k] = states[b, k]
        j = 0
        for g in range(kinds.shape[0]):
            if kinds[g] == NORMAL:
                standard_normals(st, out[b, j:j + counts[g]])
                j += counts[g]
            else:
                for _ in range(counts[g]):
                    out[b, j] = _next_double(st)
                    j += 1
    return out


def generator_words(rng: np.random.Generator) -> NDArray[np.uint64] | None:
    """The state of ``rng``'s PCG64 as the words ``[state_hi, state_lo, inc_hi, inc_lo]`` that
    :func:`standard_normals` steps (a new array; ``rng`` itself is not advanced by it), or
    ``None`` where its bit generator is not numpy's ``PCG64`` or :data:`NUMBA_STREAMS` does not
    hold (then draw from ``rng`` itself)."""
    if not NUMBA_STREAMS or type(rng.bit_generator) is not np.random.PCG64:
        return None
    st = rng.bit_generator.state["state"]
    m = (1 << 64) - 1
    return np.array([st["state"] >> 64, st["state"] & m, st["inc"] >> 64, st["inc"] & m], np.uint64)


def numba_streams_ok() -> bool:
    """Whether :func:`draw_rows` reproduces numpy's ``default_rng`` here: seeds at the word
    boundaries and 200 others, 4,000 normals each (about 200 ziggurat rejections, a few in the
    tail) between uniforms."""
    if numba.config.DISABLE_JIT:  # interpreted, these loops are far slower than numpy's generators
        return False
    try:
        if _KI.shape != (256,) or not _KI.any():
            return False
        seeds = np.concatenate([[0, 1, 7, 2**31, 2**32 - 1, 2**32, 12345678901234, 2**62 - 1,
                                 2**63 - 1], np.random.default_rng(2024).integers(0, 2**62, 200)])
        kinds, counts = np.array([UNIFORM, NORMAL, UNIFORM, NORMAL]), np.array([3, 2000, 1, 2000])
        got = draw_rows(seeds.astype(np.int64), kinds, counts)
        for b, s in enumerate(seeds.tolist()):
            rng = np.random.default_rng(s)
            ref = np.concatenate([rng.random(3), rng.standard_normal(2000), rng.random(1),
                                  rng.standard_normal(2000)])
            if not np.array_equal(got[b], ref):
                return False
        return True
    except Exception:  # pragma: no cover - a numpy / numba without these internals
        return False


NUMBA_STREAMS = numba_streams_ok()
"""Whether the scene sampler may draw through :func:`draw_rows` (checked once at import)."""
