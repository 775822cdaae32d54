"""The reaction-predictor interface (docs/DESIGN.md section 7).

A reaction predictor answers, for each of ``N`` queries (history of host, target and front, a
host plan and the ``M`` prototype trajectories of the target built for it), the probabilities of
the ``M`` reaction patterns. Predictors follow scikit-learn's estimator habits:

- ``__init__`` only stores hyperparameters (keyword arguments, listed by :meth:`get_params`);
- ``fit(train: SampleBatch) -> self`` learns state kept in attributes with a trailing underscore;
- ``predict_proba(queries: QueryBatch) -> (N, M)`` rows are non-negative and sum to 1;
- using a predictor before ``fit`` raises :class:`NotFittedError`;
- ``save(path)`` / ``load(path)`` use a ``.npz`` archive (written to exactly ``path``) holding a
  JSON header with the model kind, the format version, the hyperparameters and the pattern set
  the model was trained for, and one ``.npy`` member per learned array.

Model files are untrusted input. :meth:`ReactionPredictor.load` checks them against their
header before anything is used: the archive's directory first (member names, declared sizes,
bounded by :data:`MAX_HEADER_BYTES` / :data:`MAX_MODEL_BYTES` before any decompression), then
the header (a JSON object with the expected keys and types), then each member's ``.npy`` header
against the shape and dtype the predictor expects (:meth:`ReactionPredictor._state_spec`), and
last its values (finite, positive or on the simplex where the model needs it). Nothing is
unpickled. Every problem raises :class:`ModelFileError` naming the file.

Subclasses implement :meth:`ReactionPredictor._fit`, :meth:`ReactionPredictor._predict_log_scores`
and the two state hooks :meth:`ReactionPredictor._get_state` / :meth:`ReactionPredictor._set_state`.
"""

from __future__ import annotations

import json
import math
import os
import struct
import zipfile
import zlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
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
    "MAX_HEADER_BYTES",
    "MAX_MODEL_BYTES",
    "ArraySpec",
    "ModelFileError",
    "NotFittedError",
    "PatternMismatchError",
    "ReactionPredictor",
    "bounded_count",
    "fit_temperature",
    "header_number",
    "positive_number",
    "read_model_file",
    "read_model_header",
]

FORMAT_VERSION = 1
"""Version of the model-file layout written by :meth:`ReactionPredictor.save`."""

MAX_HEADER_BYTES = 1 << 20
"""Largest JSON header accepted [bytes] (a real one is a few kB)."""

MAX_MODEL_BYTES = 1 << 28
"""Largest total uncompressed size of a model file's members accepted [bytes], checked from
the archive's directory before anything is decompressed."""

_META_KEY = "__meta__"
_MAX_MEMBERS = 10_000
_FLOAT_DTYPES = (np.dtype("<f4"), np.dtype("<f8"))
_HEADER_TYPES: dict[str, tuple[type, ...]] = {
    "kind": (str,), "format_version": (int,), "params": (dict,), "pattern_names": (list,),
    "extra": (dict,), "class": (str,),
}  # fmt: skip
# what a damaged archive or .npy header can raise while being read (converted to ModelFileError)
_READ_ERRORS = (
    OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError,
    RuntimeError, struct.error, SyntaxError, TypeError, KeyError, MemoryError, OverflowError,
)  # fmt: skip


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


@dataclass(frozen=True)
class ArraySpec:
    """What one learned array of a model file must look like (see
    :meth:`ReactionPredictor._state_spec`).

    Attributes:
        shape: the exact shape.
        dtypes: accepted dtypes (default float32 / float64, little-endian).
        positive: every value ``> 0`` (scales, variances).
        nonnegative: every value ``>= 0`` (probabilities, mixing weights).

    Every value must be finite.
    """

    shape: tuple[int, ...]
    dtypes: tuple[np.dtype[Any], ...] = _FLOAT_DTYPES
    positive: bool = False
    nonnegative: bool = False


def header_number(
    value: Any, name: str, *, integer: bool = False, positive: bool = False, finite: bool = True
) -> float:
    """Check a number read from a JSON header (or given as a hyperparameter).

    Args:
        value: the value; ``bool`` is not a number here, and an integer must be an ``int``.
        name: what it is, for the message.
        integer: require an ``int``.
        positive: require ``> 0``.
        finite: require a finite value.

    Returns:
        ``value`` as a float.

    Raises:
        ValueError: naming ``name`` and the value.
    """
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type:
        want = "an integer" if integer else "a real number"
        raise ValueError(f"{name}: must be {want}, got {value!r}")
    try:
        f = float(value)
    except OverflowError:
        raise ValueError(f"{name}: {value!r} is out of range") from None
    if finite and not math.isfinite(f):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    if positive and not f > 0:
        raise ValueError(f"{name}: must be positive, got {value!r}")
    return f


def bounded_count(value: Any, name: str, hi: int, lo: int = 1) -> int:
    """``value`` as an int in ``[lo, hi]``: a size-like hyperparameter (states, widths, epochs)
    with its documented upper bound (memory and time grow with it).

    Raises:
        ValueError: naming ``name`` and the bounds.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        shown = "a huge number" if isinstance(value, int) and abs(value) > 10**30 else repr(value)
        raise ValueError(f"{name}: must be an integer in [{lo}, {hi}], got {shown}")
    return int(value)


def positive_number(value: Any, name: str) -> float:
    """``value`` as a float if it is a positive, finite real number (not a bool), else
    ``ValueError`` naming ``name`` (e.g. a temperature or a scale)."""
    return header_number(value, name, positive=True)


class _Archive:
    """A model file opened for checked reading: the zip directory is checked on opening."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.label = f"model file {str(self.path)!r}"
        if not self.path.is_file():
            if self.path.exists():
                raise ModelFileError(f"{self.label} is not a file")
            raise FileNotFoundError(f"model file {str(self.path)!r} does not exist")
        try:
            if not zipfile.is_zipfile(self.path):
                raise ModelFileError(f"{self.label} is not a model file (not an .npz archive)")
            self.zf = zipfile.ZipFile(self.path)
            infos = self.zf.infolist()
        except ModelFileError:
            raise
        except _READ_ERRORS as exc:
            raise ModelFileError(f"{self.label} is corrupt or not a model file: {exc}") from exc
        try:
            self.members = self._check_directory(infos)
        except BaseException:
            self.zf.close()
            raise

    def _check_directory(self, infos: list[zipfile.ZipInfo]) -> dict[str, zipfile.ZipInfo]:
        if len(infos) > _MAX_MEMBERS:
            raise ModelFileError(f"{self.label}: {len(infos)} members, more than a model has")
        members: dict[str, zipfile.ZipInfo] = {}
        total = 0
        for info in infos:
            if not info.filename.endswith(".npy"):
                raise ModelFileError(f"{self.label}: unexpected member {info.filename!r} (not .npy)")
            name = info.filename[: -len(".npy")]
            if name in members:
                raise ModelFileError(f"{self.label}: member {info.filename!r} appears twice")
            members[name] = info
            total += info.file_size
        if _META_KEY not in members:
            raise ModelFileError(f"{self.label} has no {_META_KEY} header; not a model file")
        if members[_META_KEY].file_size > MAX_HEADER_BYTES:
            raise ModelFileError(
                f"{self.label}: header of {members[_META_KEY].file_size} bytes, more than "
                f"{MAX_HEADER_BYTES}"
            )
        if total > MAX_MODEL_BYTES:
            raise ModelFileError(
                f"{self.label}: members of {total} bytes uncompressed, more than the "
                f"{MAX_MODEL_BYTES} bytes a model file may hold"
            )
        return members

    def close(self) -> None:
        self.zf.close()

    def __enter__(self) -> _Archive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def read(self, name: str, spec: ArraySpec | None = None) -> NDArray[Any]:
        """Member ``name``, its ``.npy`` header checked against ``spec`` before its data is read
        (without ``spec``: any non-object array), then its values."""
        info = self.members[name]
        what = f"{self.label}, member {name!r}"
        try:
            with self.zf.open(info) as fh:
                major, _ = np.lib.format.read_magic(fh)
                if major == 1:
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                elif major == 2:
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
                else:
                    raise ModelFileError(f"{what}: unsupported .npy format version {major}")
                if dtype.hasobject:
                    raise ModelFileError(f"{what}: holds Python objects, which model files never do")
                if spec is not None and tuple(shape) != spec.shape:
                    raise ModelFileError(f"{what}: shape {tuple(shape)}, expected {spec.shape}")
                if spec is not None and dtype not in spec.dtypes:
                    raise ModelFileError(
                        f"{what}: dtype {dtype}, expected {' or '.join(str(d) for d in spec.dtypes)}"
                    )
                nbytes = math.prod(shape) * dtype.itemsize
                if nbytes != info.file_size - fh.tell():
                    raise ModelFileError(
                        f"{what}: {nbytes} bytes of data declared, the archive holds "
                        f"{info.file_size - fh.tell()}"
                    )
                data = fh.read(nbytes)
        except ModelFileError:
            raise
        except _READ_ERRORS as exc:
            raise ModelFileError(f"{what} is corrupt: {exc}") from exc
        if len(data) != nbytes:
            raise ModelFileError(f"{what} is truncated")
        try:
            arr = np.frombuffer(data, dtype=dtype).reshape(shape, order="F" if fortran else "C").copy()
        except _READ_ERRORS as exc:
            raise ModelFileError(f"{what} is corrupt: {exc}") from exc
        if spec is not None:
            _check_values(arr, spec, what)
        return arr

    def header(self) -> dict[str, Any]:
        """The JSON header, checked: an object with the expected keys of the expected types."""
        raw = self.read(_META_KEY)
        if raw.dtype.kind != "U" or raw.shape != ():
            raise ModelFileError(f"{self.label}: header is not a JSON string")
        try:
            meta = json.loads(str(raw))
        except (ValueError, RecursionError) as exc:
            raise ModelFileError(f"{self.label}: unreadable header: {exc}") from exc
        if not isinstance(meta, dict):
            raise ModelFileError(
                f"{self.label}: header is a JSON {type(meta).__name__}, not an object; not a model file"
            )
        for key in ("kind", "format_version", "params", "pattern_names"):
            if key not in meta:
                raise ModelFileError(f"{self.label}: header lacks {key!r}")
        meta.setdefault("extra", {})
        for key, types in _HEADER_TYPES.items():
            if key in meta and (not isinstance(meta[key], types) or isinstance(meta[key], bool)):
                raise ModelFileError(
                    f"{self.label}: header field {key!r} is {meta[key]!r}, expected "
                    f"{' or '.join(t.__name__ for t in types)}"
                )
        if meta["format_version"] != FORMAT_VERSION:
            raise ModelFileError(
                f"{self.label}: format version {meta['format_version']!r}, this version of "
                f"mergebench reads version {FORMAT_VERSION}"
            )
        names = meta["pattern_names"]
        if not all(isinstance(n, str) for n in names) or len(set(names)) != len(names) or len(names) < 2:
            raise ModelFileError(
                f"{self.label}: header field 'pattern_names' must be 2 or more distinct names, "
                f"got {names!r}"
            )
        return meta


def _check_values(arr: NDArray[Any], spec: ArraySpec, what: str) -> None:
    if arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{what}: holds NaN or infinite values")
    if spec.positive and not np.all(arr > 0):
        raise ModelFileError(f"{what}: values must be positive, found {float(arr.min())!r}")
    if spec.nonnegative and not np.all(arr >= 0):
        raise ModelFileError(f"{what}: values must be >= 0, found {float(arr.min())!r}")


def read_model_header(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The checked JSON header of a model file (no array is read).

    Returns:
        The header: ``kind`` (str), ``format_version`` (int), ``params`` (dict),
        ``pattern_names`` (list of str), ``extra`` (dict), maybe ``class``.

    Raises:
        FileNotFoundError: the file does not exist.
        ModelFileError: not a model file, a damaged or oversized one, or another format version.
    """
    with _Archive(path) as ar:
        return ar.header()


def read_model_file(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """Read a model file written by :meth:`ReactionPredictor.save` without executing code.

    The arrays are checked only for being plain (non-object) arrays within the size bounds;
    :meth:`ReactionPredictor.load` checks them against the model's expectations.

    Args:
        path: the model file.

    Returns:
        ``(meta, arrays)``: the JSON header (see :func:`read_model_header`) and the arrays.

    Raises:
        FileNotFoundError: the file does not exist.
        ModelFileError: the file is not a readable model file or has another format version.
    """
    with _Archive(path) as ar:
        meta = ar.header()
        arrays = {name: ar.read(name) for name in ar.members if name != _META_KEY}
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
    # imported here: this part of scipy loads only where it is used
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
        ``pattern_names_``: the ``M`` pattern names the model was trained for.
        ``n_patterns_``: ``M``.
    """

    kind: ClassVar[str] = "base"
    """Model kind written in saved files (the registry name of the predictor)."""

    rows_independent: ClassVar[bool] = False
    """The batch contract: ``True`` promises that each row of :meth:`predict_proba` depends
    only on that row's query, bit for bit, whatever else is in the batch (its size, its other
    rows), so a caller may ask once for the queries of many scenes and slice the answer (the
    batched closed loop, :func:`merge_env.prediction.whatif.what_if_scenes`). ``False`` (the
    default: a torch model whose kernels change with the batch, a plug-in that normalises over
    its batch) keeps the per-scene calls. Set it only for a model checked row by row
    (:func:`predictors.conformance.check_predictor` checks a predictor that claims it)."""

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

    def validate_params(self) -> ReactionPredictor:
        """Check the hyperparameters now (``fit`` does too), so that a bad one fails before
        any data is loaded; returns ``self``.

        Raises:
            ValueError: naming the hyperparameter and its bounds.
        """
        self._validate_params()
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

    def _state_spec(self, extra: dict[str, Any]) -> dict[str, ArraySpec]:
        """The arrays a saved model of these hyperparameters holds, with their shapes (override
        in subclasses; ``extra`` is the header's ``extra``, for sizes recorded there). Raise
        ``ValueError`` when ``extra`` is unusable."""
        return {}

    def _set_state(self, arrays: dict[str, NDArray[Any]], extra: dict[str, Any]) -> None:  # noqa: B027
        """Restore the learned state from :meth:`_get_state`'s output; override in subclasses.
        ``arrays`` have been checked against :meth:`_state_spec`; check ``extra``'s values
        here (``ValueError``)."""

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the fitted model to exactly ``path`` (a ``.npz`` archive), atomically.

        Returns:
            The path written.
        """
        self._check_fitted()
        p = Path(path)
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
        with atomic_path(p, suffix=p.suffix or ".npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **payload)
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ReactionPredictor:
        """Read a model saved by :meth:`save` (no code is executed), checking it first: the
        header, then each array's shape and dtype against what the hyperparameters imply
        (before reading it), then the values.

        Raises:
            FileNotFoundError: no such file.
            ModelFileError: corrupt, oversized or inconsistent file, other format version, or a
                model of another kind.
        """
        with _Archive(path) as ar:
            meta = ar.header()
            label = ar.label
            if meta["kind"] != cls.kind:
                raise ModelFileError(f"{label} holds a {meta['kind']!r} model, not {cls.kind!r}")
            try:
                obj = cls(**meta["params"])
                obj._validate_params()
                spec = obj._state_spec(meta["extra"])
            except (KeyError, TypeError, ValueError, OverflowError) as exc:
                raise ModelFileError(f"{label}: invalid header: {exc}") from exc
            present = set(ar.members) - {_META_KEY}
            missing = sorted(set(spec) - present)
            if missing:
                raise ModelFileError(f"{label}: lacks the member(s) {missing}")
            unexpected = sorted(present - set(spec))
            if unexpected:
                raise ModelFileError(f"{label}: unexpected member(s) {unexpected[:5]}")
            arrays = {name: ar.read(name, spec[name]) for name in spec}
        try:
            obj._set_state(arrays, meta["extra"])
        except (KeyError, TypeError, ValueError, RuntimeError, OverflowError) as exc:
            raise ModelFileError(f"{label}: cannot restore the model: {exc}") from exc
        names = tuple(meta["pattern_names"])
        obj.pattern_names_ = names
        obj.n_patterns_ = len(names)
        return obj
