"""Field checks: each error is one line naming Owner.field, the problem and where."""

from __future__ import annotations

import numpy as np
import pytest

from merge_env.checks import check_finite, check_positive, check_shape


def test_check_shape_wildcards_and_message() -> None:
    check_shape("Box", "a", np.zeros((4, 3, 7)), (None, 3, None))
    with pytest.raises(ValueError, match=r"^Box\.a: expected shape \(\?, 3, 2\), got \(4, 3, 7\)$"):
        check_shape("Box", "a", np.zeros((4, 3, 7)), (None, 3, 2))
    with pytest.raises(ValueError, match=r"^Box\.b: expected shape \(5,\), got \(5, 1\)$"):
        check_shape("Box", "b", np.zeros((5, 1)), (5,))


def test_check_finite_names_index_or_frame() -> None:
    arr = np.zeros((3, 4))
    check_finite("Box", "a", arr)
    arr[2, 1] = np.inf
    with pytest.raises(ValueError, match=r"^Box\.a: non-finite value at index \(2, 1\)$"):
        check_finite("Box", "a", arr)
    with pytest.raises(ValueError, match=r"^T\(vehicle_id=3\)\.y: non-finite value at frame 12$"):
        check_finite("T(vehicle_id=3)", "y", [0.0, 0.0, np.nan], frames=np.array([10, 11, 12]))


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (0.0, r"^Box\.dt: must be positive \[s\], got 0\.0$"),
        (np.inf, r"^Box\.dt: must be positive \[s\], got inf$"),
        (np.array([[1.0, 2.0], [-1.5, 3.0]]), r"^Box\.dt: must be positive \[s\], got -1\.5 at index \(1, 0\)$"),
        (np.array([1.0, np.nan]), r"^Box\.dt: must be positive \[s\], got nan at index \(1,\)$"),
    ],
)
def test_check_positive_rejects_zero_negative_and_non_finite(value, match) -> None:
    with pytest.raises(ValueError, match=match):
        check_positive("Box", "dt", value, "s")


def test_check_positive_accepts_positive() -> None:
    check_positive("Box", "dt", 0.1, "s")
    check_positive("Box", "dims", np.full((2, 3), 4.5), "m")
