"""Random draws declared by metadata: the laws of the sampled quantities and the one batched sampler.

A sampled quantity is declared once, as a :class:`Sampled` (its law, how many values a scenario
draws); :func:`draw` draws a tuple of declarations in declaration order for ``B`` scenarios. The
driver parameters declare theirs on the fields of :class:`merge_env.sim.drivers.DriverParams`
(``field(metadata=sampled(...))``), the scene sampler (:mod:`merge_env.sim.sampling`) adds the
scene's own (lengths, initial placement, noise); adding a sampled parameter is one declaration.

Two stream layouts of the same declarations (:class:`Layout`):

* ``PER_SCENARIO``: one generator per scenario (the simulator's, so that a scenario depends only
  on its seed); each draws its values declaration by declaration. Given the seeds, every
  scenario's ``np.random.default_rng(seed)`` stream is drawn in one compiled call
  (:func:`merge_env.sim.pcg64.draw_rows`, where :data:`merge_env.sim.pcg64.NUMBA_STREAMS`
  confirms it is numpy's stream bit for bit; else numpy's generators).
* ``FIELD_MAJOR``: one generator for the whole batch; each declaration draws its ``B x count``
  values at once (:func:`merge_env.sim.drivers.sample_driver_params`).

With ``B = 1`` both are the same stream. Consecutive declarations of the same kind (standard
normal, uniform) are drawn in one call: the stream equals one call per value (consecutive
standard normals of a ``Generator`` concatenate; ``uniform`` with array bounds draws element by
element through the C routine of scalar bounds), so the values are the same bit for bit. In the
per-scenario layout uniforms are drawn as ``random()`` and scaled as ``lo + (hi - lo) * u``,
numpy's own formula, where :data:`AFFINE_UNIFORM` confirms that equals ``uniform`` here.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from merge_env.sim.pcg64 import NORMAL, NUMBA_STREAMS, UNIFORM, draw_rows
from merge_env.sim.seeding import scenario_generators

__all__ = [
    "AFFINE_UNIFORM",
    "ClippedLogNormal",
    "ClippedNormal",
    "Dims",
    "Kind",
    "Layout",
    "Per",
    "Sampled",
    "ScaledNormal",
    "StandardNormal",
    "Uniform",
    "draw",
    "sampled",
]


class Kind(enum.Enum):
    """What a law consumes from the generator."""

    NORMAL = "standard_normal"
    UNIFORM = "uniform"


class Per(enum.Enum):
    """How many values one scenario draws for a declaration."""

    SCENARIO = "scenario"
    """One value: an array ``(B,)``."""
    VEHICLE = "vehicle"
    """One per vehicle slot: ``(B, V)``."""
    LANE = "lane"
    """One per main lane: ``(B, L)``."""
    GIVEN = "given"
    """A count given at draw time (``sizes[name]``): ``(B, count)``."""


class Layout(enum.Enum):
    """Which generator draws which values (module docstring)."""

    PER_SCENARIO = "per_scenario"
    FIELD_MAJOR = "field_major"


@dataclass(frozen=True)
class Dims:
    """Batch ``B``, vehicle slots ``V``, main lanes ``L``, and the counts of ``Per.GIVEN``
    declarations by name."""

    B: int
    V: int
    L: int
    sizes: Mapping[str, int] | None = None

    def count(self, name: str, per: Per) -> int:
        """Values one scenario draws for declaration ``name``."""
        if per is Per.SCENARIO:
            return 1
        if per is Per.VEHICLE:
            return self.V
        if per is Per.LANE:
            return self.L
        return int((self.sizes or {})[name])


# ----------------------------------------------------------------------------- laws
@dataclass(frozen=True)
class ClippedNormal:
    """``min(max(mean + sd z, lo), hi)``, ``z`` standard normal; ``params(preset) -> (mean, sd,
    lo, hi)`` in the quantity's unit."""

    params: Callable[[Any], tuple[float, float, float, float]]
    kind: ClassVar[Kind] = Kind.NORMAL

    def apply(self, z: NDArray[np.float64], preset: Any) -> NDArray[np.float64]:
        """The values of standard-normal draws ``z`` (any shape) for ``preset``."""
        mean, sd, lo, hi = self.params(preset)
        return np.minimum(np.maximum(mean + sd * z, lo), hi)


@dataclass(frozen=True)
class ClippedLogNormal:
    """``min(max(median exp(log_sd z), lo), hi)``; ``params(preset) -> (median, log_sd, (lo,
    hi))``."""

    params: Callable[[Any], tuple[float, float, tuple[float, float]]]
    kind: ClassVar[Kind] = Kind.NORMAL

    def apply(self, z: NDArray[np.float64], preset: Any) -> NDArray[np.float64]:
        """The values of standard-normal draws ``z`` (any shape) for ``preset``."""
        median, log_sd, (lo, hi) = self.params(preset)
        return np.minimum(np.maximum(median * np.exp(log_sd * z), lo), hi)


@dataclass(frozen=True)
class ScaledNormal:
    """``sd z`` (a zero-mean normal); ``sd(preset)``."""

    sd: Callable[[Any], float]
    kind: ClassVar[Kind] = Kind.NORMAL

    def apply(self, z: NDArray[np.float64], preset: Any) -> NDArray[np.float64]:
        """The values of standard-normal draws ``z`` (any shape) for ``preset``."""
        return self.sd(preset) * z


@dataclass(frozen=True)
class StandardNormal:
    """``z`` itself (innovations)."""

    kind: ClassVar[Kind] = Kind.NORMAL

    def apply(self, z: NDArray[np.float64], preset: Any) -> NDArray[np.float64]:
        """The draws ``z`` unchanged (``preset`` unused)."""
        return z


@dataclass(frozen=True)
class Uniform:
    """Uniform on ``[lo, hi)``; ``bounds(preset) -> (lo, hi)``, each a number or a sequence of
    one bound per value of a scenario (drawn by :func:`draw`, which needs the bounds first)."""

    bounds: Callable[[Any], tuple[Any, Any]]
    kind: ClassVar[Kind] = Kind.UNIFORM

    def apply(self, u: NDArray[np.float64], preset: Any) -> NDArray[np.float64]:
        """The uniform draws ``u`` unchanged: :func:`draw` already scaled them to the bounds."""
        return u


Law = ClippedNormal | ClippedLogNormal | ScaledNormal | StandardNormal | Uniform


@dataclass(frozen=True)
class Sampled:
    """One sampled quantity: its law, how many values a scenario draws (:class:`Per`), and
    ``scale``: the name of an earlier declaration it is multiplied by (a speed drawn relative to
    the scenario's traffic speed), or None."""

    law: Law
    per: Per = Per.SCENARIO
    scale: str | None = None


def sampled(law: Law, per: Per = Per.SCENARIO, scale: str | None = None) -> dict[str, Sampled]:
    """Dataclass-field metadata declaring a sampled field: ``field(metadata=sampled(...))``."""
    return {"sampled": Sampled(law, per, scale)}


# ----------------------------------------------------------------------------- sampler
def _uniform_is_affine() -> bool:
    """Whether ``rng.uniform(lo, hi)`` equals ``lo + (hi - lo) * rng.random()`` bit for bit here
    (numpy's C routine computes exactly that; a build that fused it into an FMA would differ)."""
    lo = np.tile([0.95, 1.2, -2.0, 5.0, 0.0, 30.0, 0.2, 0.6], 128)
    hi = np.tile([1.05, 2.2, 16.0, 20.0, 2 * np.pi, 60.0, 0.9, 0.95], 128)
    a = np.random.default_rng(12345).uniform(lo, hi)
    return bool(np.array_equal(a, lo + (hi - lo) * np.random.default_rng(12345).random(lo.size)))


AFFINE_UNIFORM = _uniform_is_affine()
"""Whether uniforms may be drawn as ``random()`` and scaled (checked once at import)."""


@dataclass(frozen=True)
class _Group:
    """Consecutive declarations of one kind, drawn in one call: ``(name, spec, count, offset)``
    per declaration, ``n`` values per scenario, the bounds of a uniform group (per scenario, and
    tiled over the batch for the field-major layout)."""

    kind: Kind
    items: tuple[tuple[str, Sampled, int, int], ...]
    n: int
    lo: NDArray[np.float64] | None
    hi: NDArray[np.float64] | None
    lo_fm: NDArray[np.float64] | None
    hi_fm: NDArray[np.float64] | None


def _groups(specs: Sequence[tuple[str, Sampled]], preset: Any, dims: Dims) -> tuple[_Group, ...]:
    """The draw plan of ``specs`` for ``preset`` and ``dims`` (cached: the same every call).

    Keyed by the identity of ``specs`` and ``preset`` (hashing a preset costs more than the
    draws); an entry holds both objects, so their ids cannot be reused while it is cached."""
    key = (id(specs), id(preset), dims.B, dims.V, dims.L, tuple(sorted((dims.sizes or {}).items())))
    got = _PLANS.get(key)
    if got is not None and got[0] is specs and got[1] is preset:
        return got[2]
    plan = _plan(specs, preset, dims)
    if len(_PLANS) >= 64:
        _PLANS.clear()
    _PLANS[key] = (specs, preset, plan)
    return plan


_PLANS: dict[tuple[Any, ...], tuple[Any, Any, tuple[_Group, ...]]] = {}


def _plan(specs: Sequence[tuple[str, Sampled]], preset: Any, dims: Dims) -> tuple[_Group, ...]:
    out: list[_Group] = []
    run: list[tuple[str, Sampled, int]] = []

    def close() -> None:
        if not run:
            return
        kind = run[0][1].law.kind
        items, off, lo, hi = [], 0, [], []
        for name, spec, c in run:
            items.append((name, spec, c, off))
            off += c
            if kind is Kind.UNIFORM:
                b0, b1 = spec.law.bounds(preset)  # type: ignore[union-attr]
                lo.append(np.broadcast_to(np.asarray(b0, np.float64), (c,)))
                hi.append(np.broadcast_to(np.asarray(b1, np.float64), (c,)))
        if kind is Kind.UNIFORM:
            fm = (np.concatenate([np.tile(v, dims.B) for v in lo]),
                  np.concatenate([np.tile(v, dims.B) for v in hi]))
            bounds = (np.concatenate(lo), np.concatenate(hi), *fm)
        else:
            bounds = (None, None, None, None)
        out.append(_Group(kind, tuple(items), off, *bounds))
        run.clear()

    for name, spec in specs:
        if run and spec.law.kind is not run[0][1].law.kind:
            close()
        run.append((name, spec, dims.count(name, spec.per)))
    close()
    return tuple(out)


def _per_scenario(groups: tuple[_Group, ...], gens: Any, B: int) -> list[NDArray[np.float64]]:
    """The raw values ``(B, g.n)`` of every group, scenario by scenario (uniforms unscaled where
    :data:`AFFINE_UNIFORM`): from the seeds' streams in one compiled call
    (:func:`merge_env.sim.pcg64.draw_rows`) where :data:`merge_env.sim.pcg64.NUMBA_STREAMS`
    holds, else from each scenario's numpy generator."""
    if isinstance(gens, np.ndarray):  # the seeds
        if gens.shape != (B,):
            raise ValueError(f"draw.gens: expected {B} seeds, got shape {gens.shape}")
        if NUMBA_STREAMS and AFFINE_UNIFORM:
            kinds = np.array([NORMAL if g.kind is Kind.NORMAL else UNIFORM for g in groups], np.int64)
            flat = draw_rows(gens.astype(np.int64, copy=False), kinds,
                             np.array([g.n for g in groups], np.int64))
            ends = np.cumsum([0] + [g.n for g in groups])
            return [flat[:, ends[k]:ends[k + 1]] for k in range(len(groups))]
        gens = scenario_generators(gens)
    bufs = [np.empty((B, g.n)) for g in groups]
    b = -1
    for b, rng in enumerate(gens):  # b: the count, checked below
        for g, buf in zip(groups, bufs):
            if g.kind is Kind.NORMAL:
                rng.standard_normal(out=buf[b])
            elif AFFINE_UNIFORM:
                rng.random(out=buf[b])
            else:
                buf[b] = rng.uniform(g.lo, g.hi)
    if b != B - 1:
        raise ValueError(f"draw.gens: expected {B} generators, got {b + 1}")
    return bufs


def draw(
    specs: Sequence[tuple[str, Sampled]],
    preset: Any,
    dims: Dims,
    gens: np.random.Generator | Iterable[np.random.Generator] | NDArray[np.integer],
    layout: Layout,
) -> dict[str, NDArray[np.float64]]:
    """Draw every declaration of ``specs`` (in order) for ``dims.B`` scenarios.

    Args:
        specs: ``(name, Sampled)`` in draw order. preset: what the laws read their parameters
            from. dims: sizes.
        gens: ``PER_SCENARIO``: the ``(B,)`` integer seeds of the scenarios (scenario ``b``'s
            generator is ``np.random.default_rng(gens[b])``, run in numba where it is the same
            stream), or ``B`` generators (an iterable; each may be the same object, re-seeded
            between scenarios by the caller's iterator); ``FIELD_MAJOR``: one generator.
        layout: :class:`Layout`.

    Returns:
        ``{name: values}``: ``(B,)`` for ``Per.SCENARIO``, else ``(B, count)`` (contiguous), after
        the law and the ``scale`` factor.
    """
    B = dims.B
    groups = _groups(specs, preset, dims)
    raw: list[NDArray[np.float64]] = []
    if layout is Layout.PER_SCENARIO:
        bufs = _per_scenario(groups, gens, B)
        for g, buf in zip(groups, bufs):
            if g.kind is Kind.UNIFORM and AFFINE_UNIFORM:
                buf = g.lo + (g.hi - g.lo) * buf
            raw.append(buf)
        cols = [[np.ascontiguousarray(buf[:, off:off + c]) for _, _, c, off in g.items]
                for g, buf in zip(groups, raw)]
    else:
        rng = gens if isinstance(gens, np.random.Generator) else None
        if rng is None:
            raise ValueError("draw.gens: the field-major layout takes one Generator")
        cols = []
        for g in groups:
            if g.kind is Kind.NORMAL:
                flat = rng.standard_normal(B * g.n)
            else:
                flat = rng.uniform(g.lo_fm, g.hi_fm)
            cols.append([flat[B * off:B * (off + c)].reshape(B, c) for _, _, c, off in g.items])
    out: dict[str, NDArray[np.float64]] = {}
    for g, gcols in zip(groups, cols):
        for (name, spec, _, _), col in zip(g.items, gcols):
            val = spec.law.apply(col[:, 0] if spec.per is Per.SCENARIO else col, preset)
            if spec.scale is not None:
                s = out[spec.scale]
                val = (s[:, None] if val.ndim == 2 else s) * val
            out[name] = val
    return out
