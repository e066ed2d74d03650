"""UTM zone choice, meridian convergence and grid <-> true headings.

Convention: the meridian convergence ``gamma_deg`` is the angle from true north to grid north,
clockwise positive (PROJ's ``meridian_convergence``; about ``(lon - lon_0) * sin(lat)`` in UTM).
A direction with grid azimuth ``b`` has true azimuth ``b + gamma_deg``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
import pyproj
from numpy.typing import ArrayLike

from satsfm.geo.angles import wrap_deg


def utm_zone(lat_deg: float, lon_deg: float) -> tuple[int, bool]:
    """UTM zone number and whether it is the northern hemisphere, with the Norway/Svalbard exceptions."""
    if not -80.0 <= lat_deg <= 84.0:
        raise ValueError(f"latitude {lat_deg} deg is outside UTM's range [-80, 84]")
    lon = float(wrap_deg(lon_deg))
    zone = int((lon + 180.0) // 6.0) + 1
    if 56.0 <= lat_deg < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    if lat_deg >= 72.0 and 0.0 <= lon < 42.0:
        zone = 31 if lon < 9.0 else 33 if lon < 21.0 else 35 if lon < 33.0 else 37
    return zone, lat_deg >= 0.0


def utm_crs_for(lat_deg: float, lon_deg: float) -> pyproj.CRS:
    """The WGS84 UTM CRS (EPSG:326zz north, 327zz south) whose zone contains the point."""
    zone, north = utm_zone(lat_deg, lon_deg)
    return pyproj.CRS.from_epsg((32600 if north else 32700) + zone)


@lru_cache(maxsize=64)
def _proj(crs_wkt: str) -> pyproj.Proj:
    return pyproj.Proj(pyproj.CRS.from_wkt(crs_wkt))


def meridian_convergence_deg(crs: pyproj.CRS, lat_deg: ArrayLike, lon_deg: ArrayLike) -> Any:
    """Meridian convergence of a projected CRS at geodetic points (degrees, see module docstring)."""
    crs = pyproj.CRS.from_user_input(crs)
    if not crs.is_projected:
        raise ValueError(f"meridian convergence needs a projected CRS, got {crs.name}")
    factors = _proj(crs.to_wkt()).get_factors(np.asarray(lon_deg, dtype=float), np.asarray(lat_deg, dtype=float))
    gamma = np.asarray(factors.meridian_convergence, dtype=float)
    return float(gamma) if gamma.ndim == 0 else gamma


def true_from_grid_heading_deg(grid_heading_deg: ArrayLike, convergence_deg: ArrayLike) -> np.ndarray | float:
    """Grid azimuth to true azimuth: ``wrap(grid + gamma)``."""
    return wrap_deg(np.asarray(grid_heading_deg, dtype=float) + np.asarray(convergence_deg, dtype=float))


def grid_from_true_heading_deg(true_heading_deg: ArrayLike, convergence_deg: ArrayLike) -> np.ndarray | float:
    """True azimuth to grid azimuth: ``wrap(true - gamma)``."""
    return wrap_deg(np.asarray(true_heading_deg, dtype=float) - np.asarray(convergence_deg, dtype=float))
