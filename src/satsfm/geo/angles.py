"""Angle helpers. Headings are degrees clockwise from north, wrapped to [-180, 180)."""

from __future__ import annotations

from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike


@overload
def wrap_deg(angle_deg: float) -> float: ...
@overload
def wrap_deg(angle_deg: np.ndarray) -> np.ndarray: ...
@overload
def wrap_deg(angle_deg: ArrayLike) -> Any: ...
def wrap_deg(angle_deg: ArrayLike) -> np.ndarray | float:
    """Wrap angles in degrees to [-180, 180) (a scalar gives a float, an array an array)."""
    wrapped = np.mod(np.asarray(angle_deg, dtype=float) + 180.0, 360.0) - 180.0
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def mean_angle_deg(angles_deg: ArrayLike) -> float:
    """The mean direction of angles in degrees (on the circle: 350 and 10 average to 0), in [-180, 180]."""
    a = np.radians(np.asarray(angles_deg, dtype=float))
    return float(np.degrees(np.arctan2(np.sin(a).mean(), np.cos(a).mean())))


def angle_diff_deg(a_deg: ArrayLike, b_deg: ArrayLike) -> Any:
    """Signed smallest difference ``a - b`` in degrees, in [-180, 180)."""
    return wrap_deg(np.asarray(a_deg, dtype=float) - np.asarray(b_deg, dtype=float))
