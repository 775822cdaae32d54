"""The reaction-predictor interface (docs/DESIGN.md section 7).

A reaction predictor answers, for each of ``N`` queries (history of host, target and front, a
host plan and the ``M`` prototype trajectories of the target built for it), the probabilities of
the ``M`` reaction patterns. Predictors follow scikit-learn's estimator habits:

- ``__init__`` only stores hyperparameters (keyword arguments, listed by :meth:`get_params`);
- ``fit(train: SampleBatch) -> self`` learns state kept in attributes with a trailing underscore;
- ``predict_proba(queries: QueryBatch) -> (N, M)`` rows are non-negative and sum to 1;
- using a predictor before ``fit`` raises :class:`NotFittedError`;
- ``save(path)`` / ``load(path)`` use a ``.npz`` archive read with ``allow_pickle=False`` (it
  cannot execute code), holding a JSON header with the model kind, the format version, the
  hyperparameters and the pattern set the model was trained for.

Subclasses implement :meth:`ReactionPredictor._fit`, :meth:`ReactionPredictor._predict_log_scores`
and the two state hooks :meth:`ReactionPredictor._get_state` / :meth:`ReactionPredictor._set_state`.
"""

from __future__ import annotations

import json
import os
import zipfile
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy.special import logsumexp

from merge_env.io import atomic_path
from merge_env.plugins import constructor_params
from merge_env.samples import QueryBatch, SampleBatch

__all__ = [
    "FORMAT_VERSION",
    "ModelFileError",
    "NotFittedError",
    "PatternMismatchError",
    "ReactionPredictor",
    "fit_temperature",
    "read_model_file",
]

FORMAT_VERSION = 1
"""Version of the model-file layout written by :meth:`ReactionPredictor.save`."""

_META_KEY = "__meta__"


class NotFittedError(ValueError, AttributeError):
    """Raised when a predictor is used before :meth:`ReactionPredictor.fit` (as scikit-learn's)."""


class ModelFileError(ValueError):
    """A model file is corrupt, of an unknown format version, or of another kind."""


class PatternMismatchError(ValueError):
    """Queries use another pattern set (names or M) than the one the model was trained for."""


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (tuple, list)):
        return list(obj)
    raise TypeError(f"hyperparameter of type {type(obj).__name__} is not JSON serialisable")


def read_model_file(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """Read a model file written by :meth:`ReactionPredictor.save` without executing code.

    Args:
        path: the ``.npz`` model file.

    Returns:
        ``(meta, arrays)``: the JSON header (keys ``kind``, ``format_version``, ``params``,
        ``pattern_names``, ``extra``) and the learned arrays.

    Raises:
        FileNotFoundError: the file does not exist.
        ModelFileError: the file is not a readable model file or has another format version.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"model file {str(p)!r} does not exist")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ModelFileError(f"model file {str(p)!r} is corrupt or not a model file: {exc}") from exc
    if _META_KEY not in arrays:
        raise ModelFileError(f"model file {str(p)!r} has no {_META_KEY} header; not a model file")
    try:
        meta = json.loads(str(arrays.pop(_META_KEY)))
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"model file {str(p)!r}: unreadable header: {exc}") from exc
    for key in ("kind", "format_version", "params", "pattern_names"):
        if key not in meta:
            raise ModelFileError(f"model file {str(p)!r}: header lacks {key!r}")
    if meta["format_version"] != FORMAT_VERSION:
        raise ModelFileError(
            f"model file {str(p)!r}: format version {meta['format_version']!r}, this version of "
            f"mergebench reads version {FORMAT_VERSION}"
        )
    meta.setdefault("extra", {})
    return meta, arrays


def fit_temperature(
    log_scores: NDArray[np.float64],
    gt: NDArray[np.int64],
    bounds: tuple[float, float] = (0.05, 1000.0),
) -> float:
    """Temperature ``tau`` minimising the NLL of ``softmax(log_scores / tau)`` at ``gt``.

    Args:
        log_scores: ``(N, M)`` unnormalised log-probabilities (held-out samples).
        gt: ``(N,)`` ground-truth pattern indices.
        bounds: search interval of ``tau``.

    Returns:
        The fitted temperature (> 0; 1 leaves the scores unchanged).
    """
    from scipy.optimize import minimize_scalar

    s = np.asarray(log_scores, dtype=np.float64)
    g = np.asarray(gt, dtype=np.int64)
    if s.ndim != 2 or g.shape != (s.shape[0],) or s.shape[0] == 0:
        raise ValueError(f"fit_temperature: need (N, M) scores and (N,) gt, got {s.shape}, {g.shape}")
    s = np.where(np.isfinite(s), s, -1e12)
    rows = np.arange(s.shape[0])

    def nll(log_tau: float) -> float:
        z = s / np.exp(log_tau)
        return float(np.mean(logsumexp(z, axis=1) - z[rows, g]))

    res = minimize_scalar(nll, bounds=tuple(np.log(bounds)), method="bounded")
    return float(np.exp(res.x))


class ReactionPredictor(ABC):
    """Base class of reaction predictors.

    Attributes (after ``fit``):
        pattern_names_: the ``M`` pattern names the model was trained for.
        n_patterns_: ``M``.
    """

    kind: ClassVar[str] = "base"
    """Model kind written in saved files (the registry name of the predictor)."""

    # ------------------------------------------------------------- parameters
    @classmethod
    def _param_names(cls) -> list[str]:
        return constructor_params(cls)

    def get_params(self) -> dict[str, Any]:
        """The hyperparameters given to ``__init__`` (scikit-learn's ``get_params``)."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> ReactionPredictor:
        """Set hyperparameters; unknown names raise ``ValueError``. Returns ``self``."""
        valid = set(self._param_names())
        for k, v in params.items():
            if k not in valid:
                raise ValueError(f"{type(self).__name__}: unknown hyperparameter {k!r}")
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # ---------------------------------------------------------------- fitting
    def fit(self, train: SampleBatch) -> ReactionPredictor:
        """Learn from labelled samples.

        Args:
            train: the training :class:`SampleBatch` (at least one sample).

        Returns:
            ``self``.

        Raises:
            ValueError: ``train`` is not a non-empty SampleBatch or a hyperparameter is invalid.
        """
        if not isinstance(train, SampleBatch):
            raise ValueError(f"{type(self).__name__}.fit: expected a SampleBatch, got {type(train).__name__}")
        if train.n_samples == 0:
            raise ValueError(f"{type(self).__name__}.fit: the training batch is empty")
        self._validate_params()
        self._fit(train)
        self.pattern_names_ = tuple(train.pattern_names)
        self.n_patterns_ = len(self.pattern_names_)
        return self

    def _validate_params(self) -> None:  # noqa: B027 - optional hook
        """Raise ``ValueError`` for an invalid hyperparameter (override in subclasses)."""

    @abstractmethod
    def _fit(self, train: SampleBatch) -> None:
        """Learn the model's state from ``train`` (set attributes ending in ``_``)."""

    def _check_fitted(self) -> None:
        if not hasattr(self, "pattern_names_"):
            raise NotFittedError(
                f"This {type(self).__name__} is not fitted yet; call fit(train) before using it."
            )

    def _check_queries(self, queries: QueryBatch) -> None:
        self._check_fitted()
        if not isinstance(queries, QueryBatch):
            raise ValueError(
                f"{type(self).__name__}.predict_proba: expected a QueryBatch, got "
                f"{type(queries).__name__}"
            )
        if tuple(queries.pattern_names) != self.pattern_names_:
            raise PatternMismatchError(
                f"{type(self).__name__}: trained for the {self.n_patterns_} patterns "
                f"{self.pattern_names_}, queried with the {queries.n_patterns} patterns "
                f"{tuple(queries.pattern_names)}"
            )

    # -------------------------------------------------------------- inference
    @abstractmethod
    def _predict_log_scores(self, queries: QueryBatch) -> NDArray[np.float64]:
        """Unnormalised log-probabilities ``(N, M)`` of the patterns (may contain ``-inf``)."""

    def predict_log_proba(self, queries: QueryBatch) -> NDArray[np.float64]:
        """Log-probabilities ``(N, M)`` of the M patterns for each query."""
        self._check_queries(queries)
        if queries.n_samples == 0:
            return np.zeros((0, queries.n_patterns))
        s = np.asarray(self._predict_log_scores(queries), dtype=np.float64)
        if s.shape != (queries.n_samples, queries.n_patterns):
            raise RuntimeError(f"{type(self).__name__}: scores of shape {s.shape}, expected (N, M)")
        s = np.where(np.isnan(s), -np.inf, s)
        # a row with every score -inf carries no information: fall back to uniform
        dead = ~np.isfinite(s).any(axis=1) | np.isposinf(s).any(axis=1)
        if dead.any():
            s[dead] = 0.0
        # every row has a finite maximum here; the same operations as scipy's logsumexp,
        # without its per-call overhead (it dominated small what-if queries)
        mx = s.max(axis=1, keepdims=True)
        return s - (np.log(np.sum(np.exp(s - mx), axis=1, keepdims=True)) + mx)

    def predict_proba(self, queries: QueryBatch) -> NDArray[np.float64]:
        """Probabilities ``(N, M)`` of the M patterns; rows are non-negative and sum to 1.

        Raises:
            NotFittedError: before ``fit``.
            PatternMismatchError: the queries use another pattern set than the training data.
        """
        p = np.exp(self.predict_log_proba(queries))
        return p / p.sum(axis=1, keepdims=True)

    # ------------------------------------------------------------ persistence
    def _get_state(self) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        """Learned state as ``(arrays, extra JSON-able values)``; override in subclasses."""
        return {}, {}

    def _set_state(self, arrays: dict[str, NDArray[Any]], extra: dict[str, Any]) -> None:  # noqa: B027
        """Restore the learned state from :meth:`_get_state`'s output; override in subclasses."""

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the fitted model to ``path`` (a ``.npz`` archive), atomically.

        Returns:
            The path written (``.npz`` is appended when missing, as numpy does).
        """
        self._check_fitted()
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_name(p.name + ".npz")
        arrays, extra = self._get_state()
        meta = {
            "kind": self.kind,
            "format_version": FORMAT_VERSION,
            "class": f"{type(self).__module__}.{type(self).__qualname__}",
            "params": self.get_params(),
            "pattern_names": list(self.pattern_names_),
            "extra": extra,
        }
        payload = {k: np.asarray(v) for k, v in arrays.items()}
        if any(v.dtype == object for v in payload.values()):
            raise TypeError(f"{type(self).__name__}: object arrays cannot be saved safely")
        payload[_META_KEY] = np.array(json.dumps(meta, default=_json_default))
        with atomic_path(p, suffix=".npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **payload)
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ReactionPredictor:
        """Read a model saved by :meth:`save` (no code is executed).

        Raises:
            ModelFileError: corrupt file, other format version, or a model of another kind.
        """
        meta, arrays = read_model_file(path)
        if meta["kind"] != cls.kind:
            raise ModelFileError(
                f"model file {str(path)!r} holds a {meta['kind']!r} model, not {cls.kind!r}"
            )
        try:
            obj = cls(**meta["params"])
            obj._set_state(arrays, meta["extra"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ModelFileError(f"model file {str(path)!r}: cannot restore the model: {exc}") from exc
        names = tuple(str(n) for n in meta["pattern_names"])
        if len(names) < 2:
            raise ModelFileError(f"model file {str(path)!r}: pattern set {names} is too small")
        obj.pattern_names_ = names
        obj.n_patterns_ = len(names)
        return obj
