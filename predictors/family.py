"""A predictor family: transforms of any fitted predictor that move C and D on purpose.

docs/DESIGN.md section 10b: to test whether the offline metrics predict closed-loop outcomes,
the study needs predictors that differ in *known directions*: over- or under-estimating the
threat (C or D), sharper or flatter, closer to or further from the truth. A family member is a
base predictor followed by one or more transforms of its ``(N, M)`` probabilities; the
criticality-dependent ones read the queries' per-pattern criticality ``Cr (N, M)`` [1/s].

Transforms (``u_j`` is the pattern's criticality rescaled within its row to ``[0, 1]``:
``(Cr_j - min Cr) / (max Cr - min Cr)``, 0 when every pattern has the same criticality):

=================  ========================================================================
``temp:T``         temperature: ``p_j ∝ p_j^(1/T)``, ``T > 0`` (1: identity; > 1 flatter)
``shift:s``        move the share ``|s|`` of the mass (``-1 <= s <= 1``) to the row's most
                   critical patterns (``s > 0``: over-estimating the threat, raises C) or its
                   least critical ones (``s < 0``: under-estimating it, raises D); ties share
                   equally
``bias:b``         criticality-dependent bias: ``p_j ∝ p_j exp(b u_j)`` (``b > 0`` toward more
                   critical patterns, the more so the more critical; any real ``b``)
``mix_uniform:w``  ``(1 - w) p + w / M``, ``0 <= w <= 1``
``mix_oracle:w``   ``(1 - w) p + w onehot(truth)``, ``0 <= w <= 1``: needs the truth, so it is
                   scored with :func:`predict_with_truth` (offline: the ground-truth pattern;
                   closed loop, simulate mode: the branch truth); it must be the last transform
=================  ========================================================================

A member is named ``BASE+TRANSFORM[+TRANSFORM...]``, e.g. ``hmm+shift:-0.3``, ``irl+temp:2``,
``cv+mix_uniform:0.5``, ``hmm+bias:2+mix_oracle:0.25``; :func:`predictors.registry.make`
builds one from such a name (the keyword arguments go to the base). Transforms apply left to
right. :class:`FamilyMember` follows the estimator habits of :mod:`predictors.base`:
``get_params`` lists ``estimator`` and ``transforms``, ``fit`` fits the wrapped estimator.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.samples import QueryBatch, SampleBatch
from predictors.base import NotFittedError, ReactionPredictor, header_number

__all__ = [
    "MEMBER_SEP",
    "STANDARD_TRANSFORMS",
    "FamilyMember",
    "Transform",
    "TransformKind",
    "TruthRequiredError",
    "apply_transform",
    "criticality_rank",
    "family_specs",
    "is_member_spec",
    "mix_truth",
    "parse_member",
    "parse_transforms",
    "predict_with_truth",
    "truth_free",
    "truth_weight",
]

MEMBER_SEP = "+"
"""Separator between a member's base predictor and its transforms (``hmm+shift:-0.3``)."""


class TransformKind(str, enum.Enum):
    """The transforms of a family member (see the module docstring)."""

    TEMP = "temp"
    SHIFT = "shift"
    BIAS = "bias"
    MIX_UNIFORM = "mix_uniform"
    MIX_ORACLE = "mix_oracle"


class TruthRequiredError(ValueError):
    """A member that mixes with the truth (``mix_oracle``) was asked without the truth."""


@dataclass(frozen=True)
class Transform:
    """One transform of a member's probabilities.

    Attributes:
        kind: the transform.
        value: its parameter (``T``, ``s``, ``b`` or ``w``; dimensionless).
    """

    kind: TransformKind
    value: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", TransformKind(self.kind))
        v = header_number(self.value, f"transform {self.kind.value}")
        k = self.kind
        if k is TransformKind.TEMP and not v > 0:
            raise ValueError(f"transform temp: the temperature must be > 0, got {self.value!r}")
        if k is TransformKind.SHIFT and not -1.0 <= v <= 1.0:
            raise ValueError(f"transform shift: the share must lie in [-1, 1], got {self.value!r}")
        if k in (TransformKind.MIX_UNIFORM, TransformKind.MIX_ORACLE) and not 0.0 <= v <= 1.0:
            raise ValueError(f"transform {k.value}: the weight must lie in [0, 1], got {self.value!r}")
        object.__setattr__(self, "value", v)

    def __str__(self) -> str:
        return f"{self.kind.value}:{self.value:g}"

    @classmethod
    def parse(cls, text: str) -> Transform:
        """``"KIND:VALUE"`` -> :class:`Transform` (``ValueError`` naming the text)."""
        kind, sep, value = text.partition(":")
        known = ", ".join(k.value for k in TransformKind)
        if not sep:
            raise ValueError(f"transform {text!r}: expected KIND:VALUE with KIND one of {known}")
        try:
            tk = TransformKind(kind.strip())
        except ValueError:
            raise ValueError(f"transform {text!r}: unknown kind {kind!r}; known: {known}") from None
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"transform {text!r}: {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"transform {text!r}: the value must be finite")
        return cls(tk, v)


def parse_transforms(text: str | Sequence[Transform]) -> tuple[Transform, ...]:
    """``"shift:-0.3+temp:2"`` (or a sequence of :class:`Transform`) -> transforms, checked:
    at least one, and ``mix_oracle`` only last."""
    if isinstance(text, str):
        parts = [p for p in text.split(MEMBER_SEP)]
        if not text or any(not p.strip() for p in parts):
            raise ValueError(f"transforms {text!r}: expected KIND:VALUE[+KIND:VALUE...]")
        out = tuple(Transform.parse(p.strip()) for p in parts)
    else:
        out = tuple(t if isinstance(t, Transform) else Transform.parse(str(t)) for t in text)
    if not out:
        raise ValueError("transforms: need at least one")
    if any(t.kind is TransformKind.MIX_ORACLE for t in out[:-1]):
        raise ValueError(f"transforms {'+'.join(map(str, out))!r}: mix_oracle must be the last transform")
    return out


def is_member_spec(name: str) -> bool:
    """Whether a predictor name is a family member's (``BASE+TRANSFORM...``)."""
    return isinstance(name, str) and MEMBER_SEP in name


def parse_member(name: str) -> tuple[str, tuple[Transform, ...]]:
    """``"hmm+shift:-0.3+temp:2"`` -> ``("hmm", (shift:-0.3, temp:2))`` (``ValueError`` naming the
    name for a missing base or a bad transform)."""
    base, sep, rest = name.partition(MEMBER_SEP)
    if not sep or not base.strip():
        raise ValueError(f"predictor {name!r}: a family member is BASE+KIND:VALUE[+KIND:VALUE...]")
    try:
        return base.strip(), parse_transforms(rest)
    except ValueError as exc:
        raise ValueError(f"predictor {name!r}: {exc}") from None


# ----------------------------------------------------------------------------- pure core
def criticality_rank(criticality: ArrayLike) -> NDArray[np.float64]:
    """``u (N, M)``: each row's criticality rescaled to ``[0, 1]`` (0 at the least critical
    pattern, 1 at the most critical; all 0 when the row's criticalities are equal)."""
    cr = np.asarray(criticality, dtype=np.float64)
    lo = cr.min(axis=-1, keepdims=True)
    span = cr.max(axis=-1, keepdims=True) - lo
    return np.divide(cr - lo, span, out=np.zeros_like(cr), where=span > 0)


def _normalise(p: NDArray[np.float64]) -> NDArray[np.float64]:
    p = np.clip(p, 0.0, None)
    return p / p.sum(axis=-1, keepdims=True)


def apply_transform(probs: ArrayLike, criticality: ArrayLike, t: Transform) -> NDArray[np.float64]:
    """One truth-free transform of ``probs (N, M)`` (rows on the simplex) with the patterns'
    criticality ``(N, M)`` [1/s]; returns ``(N, M)`` rows on the simplex.

    Raises:
        TruthRequiredError: for ``mix_oracle`` (use :func:`mix_truth`).
    """
    p = np.asarray(probs, dtype=np.float64)
    k, v = t.kind, t.value
    if k is TransformKind.TEMP:
        with np.errstate(divide="ignore"):
            z = np.log(p) / v
        z = z - z.max(axis=-1, keepdims=True)
        return _normalise(np.exp(z))
    if k is TransformKind.MIX_UNIFORM:
        return (1.0 - v) * p + v / p.shape[-1]
    if k is TransformKind.MIX_ORACLE:
        raise TruthRequiredError("mix_oracle needs the truth (mix_truth)")
    u = criticality_rank(criticality)
    if k is TransformKind.BIAS:
        with np.errstate(divide="ignore"):
            z = np.log(p) + v * u
        z = z - z.max(axis=-1, keepdims=True)
        return _normalise(np.exp(z))
    # shift: |s| of the mass to the most (s > 0) or least (s < 0) critical patterns of the row
    cr = np.asarray(criticality, dtype=np.float64)
    ext = cr.max(axis=-1, keepdims=True) if v > 0 else cr.min(axis=-1, keepdims=True)
    dest = (cr == ext).astype(np.float64)
    dest /= dest.sum(axis=-1, keepdims=True)
    flat = (criticality_rank(cr).max(axis=-1, keepdims=True) == 0)  # no direction in this row
    out = (1.0 - abs(v)) * p + abs(v) * dest
    return np.where(flat, p, out)


def mix_truth(probs: ArrayLike, truth: ArrayLike, weight: float) -> NDArray[np.float64]:
    """``(1 - weight) probs + weight onehot(truth)``: ``probs (N, M)``, ``truth (N,)`` pattern
    indices, ``0 <= weight <= 1``."""
    p = np.asarray(probs, dtype=np.float64)
    g = np.asarray(truth, dtype=np.int64)
    if g.shape != p.shape[:-1]:
        raise ValueError(f"mix_truth: truth of shape {g.shape} for probabilities {p.shape}")
    onehot = np.zeros_like(p)
    np.put_along_axis(onehot, g[..., None], 1.0, axis=-1)
    return (1.0 - weight) * p + weight * onehot


# ----------------------------------------------------------------------------- estimator
class FamilyMember(ReactionPredictor):
    """A fitted predictor's probabilities passed through transforms (:class:`Transform`).

    Args:
        estimator: the base predictor (fitted by :meth:`fit`, or already fitted).
        transforms: ``"KIND:VALUE[+KIND:VALUE...]"`` (see the module docstring).

    Attributes:
        transforms_: the parsed transforms (after ``fit``, or at once for a fitted estimator).
    """

    kind = "family"

    def __init__(self, estimator: ReactionPredictor | None = None, transforms: str = "temp:1") -> None:
        self.estimator = estimator
        self.transforms = transforms

    # ------------------------------------------------------------- parameters
    def _validate_params(self) -> None:
        if not isinstance(self.estimator, ReactionPredictor):
            raise ValueError(
                f"FamilyMember.estimator: must be a ReactionPredictor, got {type(self.estimator).__name__}"
            )
        self.transforms_ = parse_transforms(self.transforms)

    def _active(self) -> tuple[Transform, ...]:
        """The transforms predictions use: those parsed at ``fit`` (as scikit-learn, a
        ``set_params`` after ``fit`` takes effect at the next ``fit``), else the parameter's."""
        return getattr(self, "transforms_", None) or parse_transforms(self.transforms)

    @property
    def name(self) -> str:
        """``BASE+TRANSFORMS``: the name :func:`predictors.registry.make` builds it from."""
        base = getattr(self.estimator, "kind", type(self.estimator).__name__)
        return f"{base}{MEMBER_SEP}{MEMBER_SEP.join(map(str, self._active()))}"

    @property
    def truth_weight(self) -> float:
        """The ``mix_oracle`` weight (0 when the member does not mix with the truth)."""
        last = self._active()[-1]
        return last.value if last.kind is TransformKind.MIX_ORACLE else 0.0

    @classmethod
    def from_fitted(cls, estimator: ReactionPredictor, transforms: str | Sequence[Transform]) -> FamilyMember:
        """A member over an already fitted estimator (shared, not copied): ready to predict."""
        text = transforms if isinstance(transforms, str) else MEMBER_SEP.join(map(str, transforms))
        obj = cls(estimator, text)
        obj._validate_params()
        obj._adopt_patterns()
        return obj

    def _adopt_patterns(self) -> None:
        est = self.estimator
        if not hasattr(est, "pattern_names_"):
            raise NotFittedError(f"FamilyMember: the estimator {type(est).__name__} is not fitted")
        self.pattern_names_ = tuple(est.pattern_names_)
        self.n_patterns_ = len(self.pattern_names_)

    # ---------------------------------------------------------------- fitting
    def _fit(self, train: SampleBatch) -> None:
        assert self.estimator is not None  # checked by _validate_params
        self.estimator.fit(train)

    # -------------------------------------------------------------- inference
    def _transformed(self, queries: QueryBatch, truth: ArrayLike | None) -> NDArray[np.float64]:
        self._check_queries(queries)
        assert self.estimator is not None
        p = np.asarray(self.estimator.predict_proba(queries), dtype=np.float64)
        for t in self.transforms_:
            if t.kind is TransformKind.MIX_ORACLE:
                if truth is None:
                    raise TruthRequiredError(
                        f"predictor {self.name!r} mixes with the truth (mix_oracle): it is scored with "
                        "predictors.family.predict_with_truth (evaluate, bench, study, closed-loop "
                        "in simulate mode)"
                    )
                p = mix_truth(p, truth, t.value)
            else:
                p = apply_transform(p, queries.criticality, t)
        return p

    def _predict_log_scores(self, queries: QueryBatch) -> NDArray[np.float64]:
        with np.errstate(divide="ignore"):
            return np.log(self._transformed(queries, None))

    def predict_proba_with_truth(self, queries: QueryBatch, truth: ArrayLike) -> NDArray[np.float64]:
        """Probabilities ``(N, M)`` given the true pattern ``truth (N,)`` of each query (used
        only by ``mix_oracle``)."""
        if queries.n_samples == 0:
            self._check_queries(queries)
            return np.zeros((0, queries.n_patterns))
        return _normalise(self._transformed(queries, truth))

    def truth_free(self) -> FamilyMember | ReactionPredictor:
        """The member without its final ``mix_oracle`` (the estimator itself when nothing is left)."""
        ts = self.transforms_[:-1] if self.truth_weight > 0 else self.transforms_
        if not ts:
            assert self.estimator is not None
            return self.estimator
        return FamilyMember.from_fitted(self.estimator, ts) if ts != self.transforms_ else self

    # ------------------------------------------------------------ persistence
    def save(self, path: Any) -> Any:
        """Family members are not saved: save the base model and name the transforms."""
        raise ValueError(
            f"predictor {self.name!r}: a family member is not saved; save its base predictor and "
            "name the member BASE+TRANSFORM when using it"
        )


def truth_weight(model: Any) -> float:
    """The weight a predictor puts on the truth (``mix_oracle``); 0 for any other predictor."""
    return float(model.truth_weight) if isinstance(model, FamilyMember) else 0.0


def truth_free(model: Any) -> Any:
    """``model`` without its ``mix_oracle`` part (:meth:`FamilyMember.truth_free`); ``model``
    itself when it does not mix with the truth."""
    return model.truth_free() if truth_weight(model) > 0 else model


def predict_with_truth(model: Any, queries: QueryBatch, truth: ArrayLike) -> NDArray[np.float64]:
    """``model``'s probabilities ``(N, M)``; a member that mixes with the truth gets it
    (``truth (N,)`` pattern indices), any other predictor ignores it."""
    if truth_weight(model) > 0:
        return model.predict_proba_with_truth(queries, truth)
    return np.asarray(model.predict_proba(queries), dtype=np.float64)


STANDARD_TRANSFORMS: tuple[str, ...] = (
    "temp:1", "temp:0.5", "temp:3", "shift:-0.6", "shift:-0.3", "shift:0.3", "shift:0.6",
    "bias:-3", "bias:3", "mix_uniform:0.6", "mix_oracle:0.6",
)  # fmt: skip
"""The transforms of the standard family, applied to every base (11 members per base)."""


def family_specs(bases: Sequence[str], transforms: Sequence[str] = STANDARD_TRANSFORMS) -> list[str]:
    """Member names ``BASE+TRANSFORM`` for every base and transform (base-major)."""
    for t in transforms:
        parse_transforms(t)
    return [f"{b}{MEMBER_SEP}{t}" for b in bases for t in transforms]
