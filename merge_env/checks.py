"""Field checks of the core data types (queries and samples, tracks, scene states).

Each check raises a one-line ``ValueError`` that names ``Owner.field`` and the problem, for
example ``SceneState.length: must be positive [m], got 0.0 at index (0, 2)``; the owner is the
class name, or a description of the instance (``Track(vehicle_id=7)``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["check_finite", "check_positive", "check_shape"]


def _first(bad: NDArray[np.bool_]) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(bad)[0])


def check_shape(owner: str, name: str, arr: NDArray[Any], shape: tuple[int | None, ...]) -> None:
    """Raise unless ``arr`` has ``shape`` (``None``: any size along that axis).

    Raises:
        ValueError: ``Owner.name: expected shape (?, 3, 2), got (5, 2)``.
    """
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{owner}.{name}: expected shape {want}, got {arr.shape}")


def check_finite(owner: str, name: str, arr: ArrayLike, *, frames: NDArray[np.int64] | None = None) -> None:
    """Raise if any value of ``arr`` is NaN or infinite.

    Args:
        owner, name: what the message names (``Owner.name``).
        arr: the values.
        frames: optional frame number of each row (axis 0): the message then gives the frame of
            the first bad value instead of its index.

    Raises:
        ValueError: ``Owner.name: non-finite value at index (i, j)`` (or ``at frame F``).
    """
    a = np.asarray(arr)
    if not np.all(np.isfinite(a)):
        idx = _first(~np.isfinite(a))
        where = f"index {idx}" if frames is None else f"frame {int(frames[idx[0]])}"
        raise ValueError(f"{owner}.{name}: non-finite value at {where}")


def check_positive(owner: str, name: str, value: ArrayLike, unit: str) -> None:
    """Raise unless every value is finite and strictly positive.

    Args:
        owner, name: what the message names (``Owner.name``).
        value: a number or an array.
        unit: the unit the message gives (``"m"``, ``"s"``).

    Raises:
        ValueError: ``Owner.name: must be positive [unit], got v`` (``at index (i, j)`` for an array).
    """
    a = np.asarray(value, dtype=np.float64)
    bad = ~(np.isfinite(a) & (a > 0))
    if np.any(bad):
        if a.ndim == 0:
            raise ValueError(f"{owner}.{name}: must be positive [{unit}], got {float(a)}")
        idx = _first(bad)
        raise ValueError(f"{owner}.{name}: must be positive [{unit}], got {float(a[idx])} at index {idx}")
