"""Plug-in plumbing shared by the predictor and planner registries.

Third-party predictors (:mod:`predictors.registry`, group ``mergebench.predictors``) and planners
(:mod:`eval.planners`, group ``mergebench.planners``) are found through entry points and keep
their parameters as scikit-learn estimators do (each ``__init__`` argument under its own name).
This module holds what both registries use: the name table (:class:`Registry`: built-ins,
names registered in code, entry points), the constructor's parameter names and entry-point
loading with a one-line error. The contracts themselves are in ``docs/plugins.md``.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from importlib import metadata
from typing import Any, Generic, TypeVar

__all__ = ["Registry", "constructor_params", "entry_points", "load_entry_point", "resolve_target"]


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


def resolve_target(target: str) -> Any:
    """The object a ``"package.module:Attr.attr"`` string names (the module imported on demand)."""
    module, _, attr = target.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


T = TypeVar("T")


class Registry(Generic[T]):
    """Names -> factories of one kind of plug-in: built-ins, names registered in code, entry points.

    Registered names take precedence over entry points; built-in names can be neither
    registered over (unless ``overwrite``) nor shadowed by entry points.

    Args:
        what: the kind, as error messages name it (``"planner"``, ``"predictor"``).
        group: the entry-point group (``"mergebench.planners"``, ...).
        builtin: built-in names -> factory, or ``"module:Attr"`` imported on first use.

    A registry module exposes the bound methods as its functions
    (``register = REGISTRY.register``, ...).
    """

    def __init__(self, what: str, group: str, builtin: Mapping[str, Callable[..., T] | str]) -> None:
        self.what = what
        self.group = group
        self._builtin = dict(builtin)
        self._registered: dict[str, Callable[..., T]] = {}

    def register(self, name: str, factory: Callable[..., T], *, overwrite: bool = False) -> None:
        """Register ``factory`` (a callable returning the plug-in, usually its class) under ``name``.

        Raises:
            ValueError: ``name`` is empty or already taken (unless ``overwrite``), or ``factory``
                is not callable.
        """
        if not isinstance(name, str) or not name or name != name.strip():
            raise ValueError(f"register: {self.what} name must be a non-empty string, got {name!r}")
        if not callable(factory):
            raise ValueError(f"register: factory for {name!r} must be callable")
        if not overwrite and (name in self._registered or name in self._builtin):
            raise ValueError(f"register: {self.what} name {name!r} is already registered")
        self._registered[name] = factory

    def unregister(self, name: str) -> None:
        """Remove a name added by :meth:`register` (built-ins and entry points stay).

        Raises:
            ValueError: ``name`` was not registered with :meth:`register`.
        """
        if name not in self._registered:
            raise ValueError(f"unregister: {name!r} was not registered with register()")
        del self._registered[name]

    def available(self) -> list[str]:
        """Every name: built-ins, registered ones and entry points, sorted."""
        return sorted({*self._builtin, *self._registered, *entry_points(self.group)})

    def lookup(self, name: str) -> Callable[..., T] | None:
        """The factory behind ``name`` (registered, then built-in, then entry point), or ``None``.

        Raises:
            ValueError: the entry point of that name fails to load (:func:`load_entry_point`).
        """
        if name in self._registered:
            return self._registered[name]
        if name in self._builtin:
            factory = self._builtin[name]
            return resolve_target(factory) if isinstance(factory, str) else factory
        eps = entry_points(self.group)
        if name in eps:
            return load_entry_point(eps[name], self.what)  # type: ignore[no-any-return]
        return None
