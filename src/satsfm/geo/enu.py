"""Local East-North-Up frames about a geodetic origin, computed by PROJ (pyproj).

Convention: WGS84 latitude/longitude in degrees, ellipsoidal height in metres; ENU axes x east,
y north, z up, in metres, tangent to the WGS84 ellipsoid at the origin (PROJ's ``topocentric``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pyproj
from numpy.typing import ArrayLike

from satsfm.geo.angles import mean_angle_deg


@dataclass(frozen=True)
class LocalEnu:
    """A local ENU frame about ``(origin_lat_deg, origin_lon_deg, origin_alt_m)`` on WGS84."""

    origin_lat_deg: float
    origin_lon_deg: float
    origin_alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not -90.0 <= self.origin_lat_deg <= 90.0:
            raise ValueError(f"origin latitude {self.origin_lat_deg} deg is outside [-90, 90]")
        if not np.isfinite([self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m]).all():
            raise ValueError("ENU origin must be finite")

    @classmethod
    def from_mean(cls, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike | None = None) -> LocalEnu:
        """A frame about the mean of geodetic points (longitudes averaged on the circle)."""
        lat = np.asarray(lat_deg, dtype=float)
        mean_lon_deg = mean_angle_deg(lon_deg)
        mean_alt_m = 0.0 if alt_m is None else float(np.mean(np.asarray(alt_m, dtype=float)))
        return cls(float(lat.mean()), mean_lon_deg, mean_alt_m)

    @cached_property
    def _transformer(self) -> pyproj.Transformer:
        # (lat, lon, h) in degrees -> geocentric -> topocentric ENU about the origin.
        pipeline = (
            "+proj=pipeline"
            " +step +proj=axisswap +order=2,1"
            " +step +proj=unitconvert +xy_in=deg +xy_out=rad"
            " +step +proj=cart +ellps=WGS84"
            f" +step +proj=topocentric +ellps=WGS84 +lat_0={self.origin_lat_deg!r}"
            f" +lon_0={self.origin_lon_deg!r} +h_0={self.origin_alt_m!r}"
        )
        return pyproj.Transformer.from_pipeline(pipeline)

    def enu_from_lla(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike = 0.0) -> np.ndarray:
        """Geodetic points to ENU metres.

        Shape: inputs broadcast to ``(...)``; returns ``(..., 3)`` with columns east, north, up.
        """
        lat, lon, alt = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (lat_deg, lon_deg, alt_m)))
        east, north, up = self._transformer.transform(lat.ravel(), lon.ravel(), alt.ravel())
        return np.stack([east, north, up], axis=-1).reshape(*lat.shape, 3)

    def lla_from_enu(self, enu_m: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ENU metres ``(..., 3)`` (or ``(..., 2)``, up taken as 0) to ``(lat_deg, lon_deg, alt_m)``."""
        enu = np.asarray(enu_m, dtype=float)
        if enu.shape[-1] == 2:
            enu = np.concatenate([enu, np.zeros(enu.shape[:-1] + (1,))], axis=-1)
        if enu.shape[-1] != 3:
            raise ValueError(f"expected ENU coordinates of shape (..., 3) or (..., 2), got {enu.shape}")
        flat = enu.reshape(-1, 3)
        lat, lon, alt = self._transformer.transform(flat[:, 0], flat[:, 1], flat[:, 2], direction="INVERSE")
        shape = enu.shape[:-1]
        return np.reshape(lat, shape), np.reshape(lon, shape), np.reshape(alt, shape)

    def to_dict(self) -> dict[str, float]:
        return {"lat": self.origin_lat_deg, "lon": self.origin_lon_deg, "alt": self.origin_alt_m}

    @classmethod
    def from_dict(cls, data: dict[str, float]) -> LocalEnu:
        return cls(float(data["lat"]), float(data["lon"]), float(data.get("alt", 0.0)))
