"""Plug-in plumbing shared by the predictor and planner registries.

Third-party predictors (:mod:`predictors.registry`, group ``mergebench.predictors``) and planners
(:mod:`eval.planners`, group ``mergebench.planners``) are found through entry points and keep
their parameters as scikit-learn estimators do (each ``__init__`` argument under its own name).
This module holds the two pieces both registries use: the constructor's parameter names and
entry-point loading with a one-line error. The contracts themselves are in ``docs/plugins.md``.
"""

from __future__ import annotations

import inspect
from importlib import metadata
from typing import Any

__all__ = ["constructor_params", "entry_points", "load_entry_point"]


def constructor_params(cls: type) -> list[str]:
    """Names of the named parameters of ``cls.__init__`` (no ``self``, ``*args``, ``**kwargs``)."""
    sig = inspect.signature(cls.__init__)
    return [
        p.name
        for p in sig.parameters.values()
        if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]


def entry_points(group: str) -> dict[str, metadata.EntryPoint]:
    """The installed entry points of ``group`` by name (asked afresh on every call)."""
    return {ep.name: ep for ep in metadata.entry_points(group=group)}


def load_entry_point(ep: metadata.EntryPoint, what: str) -> Any:
    """Load ``ep``; a failure becomes a one-line ``ValueError`` naming ``what``, the entry point
    and its group.

    Raises:
        ValueError: the entry point's module or attribute cannot be loaded, or is not callable.
    """
    try:
        obj = ep.load()
    except Exception as exc:
        raise ValueError(
            f"{what} {ep.name!r}: entry point {ep.value!r} of group {ep.group!r} failed to load: {exc}"
        ) from exc
    if not callable(obj):
        raise ValueError(f"{what} {ep.name!r}: entry point {ep.value!r} is not callable")
    return obj
