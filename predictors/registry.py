"""Registry of reaction predictors: names -> factories, plus third-party entry points.

Built-in names (imported lazily, so ``import predictors`` stays light):

========  ==============================================================
uniform   :class:`predictors.baselines.UniformPredictor`
cv        :class:`predictors.baselines.ConstantVelocityPredictor`
hmm       :class:`predictors.hmm.HMMPredictor` (paper section IV-A)
mdn       :class:`predictors.mdn.MDNPredictor` (paper section IV-B)
irl       :class:`predictors.irl.IRLPredictor` (paper section IV-C)
========  ==============================================================

Family members (:mod:`predictors.family`): ``BASE+TRANSFORM[+TRANSFORM...]`` names a
registered predictor followed by transforms of its probabilities, e.g. ``hmm+shift:-0.3``,
``irl+temp:2``, ``cv+mix_uniform:0.5``; :func:`make` builds the base with the keyword arguments
and wraps it in a :class:`~predictors.family.FamilyMember`.

Third-party packages add predictors through the entry-point group ``mergebench.predictors``
(``name = "package.module:Factory"`` in their metadata); the factory is a callable returning a
:class:`~predictors.base.ReactionPredictor` (usually the class itself). The plug-in contract
(what a subclass implements) is written in ``docs/plugins.md``. Names registered in
code with :func:`register` take precedence over entry points; built-in names cannot be
shadowed by entry points.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from typing import Any

from merge_env.plugins import Registry
from predictors.base import ModelFileError, ReactionPredictor, read_model_header
from predictors.family import FamilyMember, is_member_spec, parse_member

__all__ = [
    "ENTRY_POINT_GROUP",
    "available",
    "check_predictor_class",
    "get_factory",
    "load_model",
    "make",
    "make_seeded",
    "register",
    "unregister",
]

ENTRY_POINT_GROUP = "mergebench.predictors"
"""Entry-point group through which installed packages add predictors."""

Factory = Callable[..., ReactionPredictor]

_REGISTRY: Registry[ReactionPredictor] = Registry("predictor", ENTRY_POINT_GROUP, {
    "uniform": "predictors.baselines:UniformPredictor",
    "cv": "predictors.baselines:ConstantVelocityPredictor",
    "hmm": "predictors.hmm:HMMPredictor",
    "mdn": "predictors.mdn:MDNPredictor",
    "irl": "predictors.irl:IRLPredictor",
})

register = _REGISTRY.register
unregister = _REGISTRY.unregister
available = _REGISTRY.available


def get_factory(name: str) -> Factory:
    """The factory behind ``name``.

    A family member's name (``BASE+TRANSFORM...``) gives a factory that takes the base's
    hyperparameters (its signature is the base's) and returns the wrapped, unfitted member.

    Raises:
        ValueError: no predictor of that name (the message lists the available ones), or a
            family member's transform is malformed.
    """
    if is_member_spec(name):
        return _member_factory(name)
    factory = _REGISTRY.lookup(name)
    if factory is None:
        raise ValueError(f"unknown predictor {name!r}; available: {', '.join(available())}")
    return factory


def _member_factory(name: str) -> Factory:
    base, transforms = parse_member(name)
    base_factory = get_factory(base)
    text = "+".join(map(str, transforms))

    def factory(**kwargs: Any) -> ReactionPredictor:
        return FamilyMember(make(base, **kwargs), text)

    try:
        factory.__signature__ = inspect.signature(base_factory)  # type: ignore[attr-defined]
    except (TypeError, ValueError):  # a factory without a signature: take any keywords
        pass
    return factory


def make(name: str, **kwargs: Any) -> ReactionPredictor:
    """A new, unfitted predictor ``name`` with hyperparameters ``kwargs``.

    Raises:
        ValueError: unknown name, or the factory did not return a ReactionPredictor.
    """
    factory = get_factory(name)
    if isinstance(factory, type):
        check_predictor_class(factory, name)
    obj = factory(**kwargs)
    if not isinstance(obj, ReactionPredictor):
        raise ValueError(
            f"predictor {name!r}: factory returned {type(obj).__name__}, not a ReactionPredictor"
        )
    try:
        obj.get_params()
    except AttributeError as exc:
        raise ValueError(
            f"predictor {name!r}: {type(obj).__name__} does not keep each __init__ argument under "
            f"its own name ({exc}); see docs/plugins.md"
        ) from None
    return obj


def make_seeded(name: str, seed: int | None, **kwargs: Any) -> ReactionPredictor:
    """:func:`make` with ``random_state=seed`` where the factory takes a ``random_state`` (and
    ``kwargs`` do not set one); ``seed=None`` or a factory without a signature: ``make`` as is.

    Raises:
        ValueError: as :func:`make`.
    """
    if seed is not None and "random_state" not in kwargs:
        try:
            if "random_state" in inspect.signature(get_factory(name)).parameters:
                kwargs["random_state"] = seed
        except (TypeError, ValueError):  # no signature to read: the factory gets no seed
            pass
    return make(name, **kwargs)


def check_predictor_class(cls: type, name: str = "") -> None:
    """Raise a clear ``ValueError`` if ``cls`` misses part of the predictor plug-in contract.

    Raises:
        ValueError: not a :class:`~predictors.base.ReactionPredictor` subclass, or abstract
            methods (``_fit``, ``_predict_log_scores``) left unimplemented (the message names them).
    """
    who = f"predictor {name or cls.__name__!r}"
    if not issubclass(cls, ReactionPredictor):
        raise ValueError(
            f"{who}: {cls.__name__} is not a subclass of predictors.base.ReactionPredictor "
            "(see docs/plugins.md)"
        )
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    if missing:
        sigs = {"_fit": "_fit(self, train)", "_predict_log_scores": "_predict_log_scores(self, queries)"}
        raise ValueError(
            f"{who}: {cls.__name__} does not implement {', '.join(sigs.get(m, m) for m in missing)} "
            "(see docs/plugins.md)"
        )


def load_model(path: str | os.PathLike[str]) -> ReactionPredictor:
    """Load a saved model, dispatching on the kind written in the file.

    Raises:
        FileNotFoundError: no such file.
        ModelFileError: corrupt file, other format version, or an unknown kind.
    """
    kind = read_model_header(path)["kind"]
    try:
        factory = get_factory(kind)
    except ValueError as exc:
        raise ModelFileError(f"model file {str(path)!r}: {exc}") from exc
    cls = factory if isinstance(factory, type) else type(factory())
    if not issubclass(cls, ReactionPredictor):
        raise ModelFileError(f"model file {str(path)!r}: kind {kind!r} is not a ReactionPredictor")
    return cls.load(path)
