"""Registry of reaction predictors: names -> factories, plus third-party entry points.

Built-in names (imported lazily, so ``import predictors`` stays light):

========  ==============================================================
uniform   :class:`predictors.baselines.UniformPredictor`
cv        :class:`predictors.baselines.ConstantVelocityPredictor`
hmm       :class:`predictors.hmm.HMMPredictor` (paper section IV-A)
mdn       :class:`predictors.mdn.MDNPredictor` (paper section IV-B)
irl       :class:`predictors.irl.IRLPredictor` (paper section IV-C)
========  ==============================================================

Third-party packages add predictors through the entry-point group ``mergebench.predictors``
(``name = "package.module:Factory"`` in their metadata); the factory is a callable returning a
:class:`~predictors.base.ReactionPredictor` (usually the class itself). Names registered in
code with :func:`register` take precedence over entry points; built-in names cannot be
shadowed by entry points.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from importlib import metadata
from typing import Any

from predictors.base import ModelFileError, ReactionPredictor, read_model_header

__all__ = [
    "ENTRY_POINT_GROUP",
    "available",
    "get_factory",
    "load_model",
    "make",
    "register",
    "unregister",
]

ENTRY_POINT_GROUP = "mergebench.predictors"
"""Entry-point group through which installed packages add predictors."""

Factory = Callable[..., ReactionPredictor]

_BUILTIN: dict[str, str] = {
    "uniform": "predictors.baselines:UniformPredictor",
    "cv": "predictors.baselines:ConstantVelocityPredictor",
    "hmm": "predictors.hmm:HMMPredictor",
    "mdn": "predictors.mdn:MDNPredictor",
    "irl": "predictors.irl:IRLPredictor",
}
_REGISTERED: dict[str, Factory] = {}


def _resolve(target: str) -> Factory:
    module, _, attr = target.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj  # type: ignore[no-any-return]


def _entry_points() -> dict[str, metadata.EntryPoint]:
    eps = metadata.entry_points(group=ENTRY_POINT_GROUP)
    return {ep.name: ep for ep in eps}


def register(name: str, factory: Factory, *, overwrite: bool = False) -> None:
    """Register ``factory`` (a callable returning a ReactionPredictor) under ``name``.

    Raises:
        ValueError: ``name`` is empty or already taken (unless ``overwrite``), or ``factory`` is
            not callable.
    """
    if not isinstance(name, str) or not name or name != name.strip():
        raise ValueError(f"register: predictor name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"register: factory for {name!r} must be callable")
    if not overwrite and (name in _REGISTERED or name in _BUILTIN):
        raise ValueError(f"register: predictor name {name!r} is already registered")
    _REGISTERED[name] = factory


def unregister(name: str) -> None:
    """Remove a name added by :func:`register` (built-ins and entry points stay)."""
    if name not in _REGISTERED:
        raise ValueError(f"unregister: {name!r} was not registered with register()")
    del _REGISTERED[name]


def available() -> list[str]:
    """Every predictor name: built-ins, registered ones and entry points, sorted."""
    return sorted({*_BUILTIN, *_REGISTERED, *_entry_points()})


def get_factory(name: str) -> Factory:
    """The factory behind ``name``.

    Raises:
        ValueError: no predictor of that name (the message lists the available ones).
    """
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name in _BUILTIN:
        return _resolve(_BUILTIN[name])
    eps = _entry_points()
    if name in eps:
        try:
            factory = eps[name].load()
        except Exception as exc:
            raise ValueError(
                f"predictor {name!r}: entry point {eps[name].value!r} of group "
                f"{ENTRY_POINT_GROUP!r} failed to load: {exc}"
            ) from exc
        if not callable(factory):
            raise ValueError(f"predictor {name!r}: entry point {eps[name].value!r} is not callable")
        return factory  # type: ignore[no-any-return]
    raise ValueError(f"unknown predictor {name!r}; available: {', '.join(available())}")


def make(name: str, **kwargs: Any) -> ReactionPredictor:
    """A new, unfitted predictor ``name`` with hyperparameters ``kwargs``.

    Raises:
        ValueError: unknown name, or the factory did not return a ReactionPredictor.
    """
    obj = get_factory(name)(**kwargs)
    if not isinstance(obj, ReactionPredictor):
        raise ValueError(
            f"predictor {name!r}: factory returned {type(obj).__name__}, not a ReactionPredictor"
        )
    return obj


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
