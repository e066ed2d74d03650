"""Georeferenced rasters (GeoTIFFs in any CRS) through rasterio and pyproj.

Pixel convention: continuous rasterio coordinates ``(col, row)`` with the origin at the top-left
corner of the top-left pixel; pixel ``[i, j]`` (row i, column j) covers ``[j, j+1) x [i, i+1)`` and its
centre is ``(j + 0.5, i + 0.5)``. Geodetic points are WGS84 ``(lat_deg, lon_deg)``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pyproj
from numpy.typing import ArrayLike

from satsfm.errors import SatsfmError
from satsfm.geo.enu import LocalEnu

_STRETCH_PERCENTILES = (1.0, 99.0)
_STRETCH_SAMPLE_PX = 1024


@dataclass(frozen=True)
class PixelWindow:
    """A rectangle of pixels: columns ``[col_off, col_off + width)``, rows ``[row_off, row_off + height)``."""

    col_off: int
    row_off: int
    width: int
    height: int


class GeoRaster:
    """A georeferenced raster: its geometry, pixel <-> geodetic <-> ENU maps, and pixel reads.

    The file is opened per read, so a ``GeoRaster`` holds no file handle and is cheap to keep.
    """

    def __init__(self, path: str | Path):
        import rasterio
        from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

        self.path = Path(path)
        if not self.path.is_file():
            raise SatsfmError(f"raster not found: {self.path}")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", NotGeoreferencedWarning)  # reported below as one clear error
                ds = rasterio.open(self.path)
            with ds:
                crs, self.transform = ds.crs, ds.transform
                self.width, self.height, self.band_count = ds.width, ds.height, ds.count
                self.dtype = np.dtype(ds.dtypes[0])
                self.nodata = ds.nodata
                self._colorinterp = tuple(ci.name for ci in ds.colorinterp)
        except RasterioIOError as exc:
            raise SatsfmError(f"cannot read raster {self.path}: {exc}") from None
        if crs is None:
            raise SatsfmError(f"raster {self.path} has no CRS; satsfm needs a georeferenced GeoTIFF")
        if self.transform.is_identity:
            raise SatsfmError(f"raster {self.path} has no geotransform; satsfm needs a georeferenced GeoTIFF")
        self.crs = pyproj.CRS.from_user_input(crs.to_wkt())
        self._to_crs = pyproj.Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        self._from_crs = pyproj.Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True)

    def __repr__(self) -> str:
        return (
            f"GeoRaster({self.path.name!r}, {self.width}x{self.height}x{self.band_count} {self.dtype}, {self.crs_name})"
        )

    @property
    def crs_name(self) -> str:
        epsg = self.crs.to_epsg()
        return f"EPSG:{epsg}" if epsg else self.crs.name

    # --- geometry -------------------------------------------------------------------------------------
    def lat_lon_from_pixel(self, col: ArrayLike, row: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Continuous pixel coordinates to WGS84 ``(lat_deg, lon_deg)``."""
        col, row = np.broadcast_arrays(np.asarray(col, dtype=float), np.asarray(row, dtype=float))
        a = self.transform
        x = a.c + a.a * col + a.b * row
        y = a.f + a.d * col + a.e * row
        lon, lat = self._from_crs.transform(x, y)
        return np.asarray(lat), np.asarray(lon)

    def pixel_from_lat_lon(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 ``(lat_deg, lon_deg)`` to continuous pixel coordinates ``(col, row)``."""
        lat, lon = np.broadcast_arrays(np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float))
        x, y = self._to_crs.transform(lon, lat)
        inv = ~self.transform
        col = inv.c + inv.a * np.asarray(x) + inv.b * np.asarray(y)
        row = inv.f + inv.d * np.asarray(x) + inv.e * np.asarray(y)
        return col, row

    def enu_from_pixel(self, frame: LocalEnu, col: ArrayLike, row: ArrayLike) -> np.ndarray:
        """Pixel coordinates to ENU ``(..., 2)`` (east, north) metres on the ellipsoid surface."""
        lat, lon = self.lat_lon_from_pixel(col, row)
        return frame.enu_from_lla(lat, lon, 0.0)[..., :2]

    def pixel_from_enu(self, frame: LocalEnu, enu_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """ENU east/north metres ``(..., 2)`` (or ``(..., 3)``) to pixel coordinates ``(col, row)``."""
        lat, lon, _ = frame.lla_from_enu(np.asarray(enu_m, dtype=float)[..., :2])
        return self.pixel_from_lat_lon(lat, lon)

    def contains_pixel(self, col: ArrayLike, row: ArrayLike) -> np.ndarray:
        col, row = np.asarray(col), np.asarray(row)
        return (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)

    @cached_property
    def center_lat_lon(self) -> tuple[float, float]:
        lat, lon = self.lat_lon_from_pixel(self.width / 2.0, self.height / 2.0)
        return float(lat), float(lon)

    @cached_property
    def gsd_m(self) -> tuple[float, float]:
        """True ground sample distance ``(along columns, along rows)`` in metres at the raster centre.

        Measured geodesically on WGS84, so it is right for CRSs whose units are not ground metres
        (Web Mercator pixels shrink by cos(latitude) on the ground).
        """
        geod = pyproj.Geod(ellps="WGS84")
        c, r = self.width / 2.0, self.height / 2.0
        lat, lon = self.lat_lon_from_pixel([c, c + 1.0, c], [r, r, r + 1.0])
        _, _, dx = geod.inv(lon[0], lat[0], lon[1], lat[1])
        _, _, dy = geod.inv(lon[0], lat[0], lon[2], lat[2])
        return float(dx), float(dy)

    @cached_property
    def corners_lat_lon(self) -> np.ndarray:
        """The four raster corners (top-left, top-right, bottom-right, bottom-left) as ``(4, 2)`` lat/lon."""
        lat, lon = self.lat_lon_from_pixel([0, self.width, self.width, 0], [0, 0, self.height, self.height])
        return np.stack([lat, lon], axis=-1)

    # --- pixels -------------------------------------------------------------------------------------
    def valid_fraction(self) -> float:
        """The fraction of pixels holding data (by the dataset's mask: nodata and alpha), from a read
        decimated to about ``_STRETCH_SAMPLE_PX`` across."""
        import rasterio

        scale = max(1, int(np.ceil(max(self.width, self.height) / _STRETCH_SAMPLE_PX)))
        shape = (max(1, self.height // scale), max(1, self.width // scale))
        with rasterio.open(self.path) as ds:
            return float(np.count_nonzero(ds.dataset_mask(out_shape=shape)) / (shape[0] * shape[1]))

    def read(self, window: PixelWindow | None = None) -> np.ndarray:
        """Raw pixels ``(H, W, bands)`` in the file's dtype; outside the raster reads as 0."""
        import rasterio
        from rasterio.errors import RasterioIOError
        from rasterio.windows import Window

        win = window or PixelWindow(0, 0, self.width, self.height)
        try:
            with rasterio.open(self.path) as ds:
                data = ds.read(
                    window=Window(win.col_off, win.row_off, win.width, win.height), boundless=True, fill_value=0
                )
        except RasterioIOError as exc:
            raise SatsfmError(f"cannot read pixels of raster {self.path}: {exc}") from None
        return np.moveaxis(data, 0, -1)

    @cached_property
    def rgb_bands(self) -> tuple[int, int, int]:
        """Zero-based band indices used as red, green, blue (gray replicated for 1-2 band rasters)."""
        names = self._colorinterp
        if all(c in names for c in ("red", "green", "blue")):
            return names.index("red"), names.index("green"), names.index("blue")
        if self.band_count >= 3:
            return 0, 1, 2
        return 0, 0, 0

    @cached_property
    def _stretch(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-band ``(low, high)`` raw values mapped to 0 and 255, from a decimated read of the whole raster."""
        import rasterio

        bands = list(self.rgb_bands)
        if self.dtype == np.uint8:
            return np.zeros(3), np.full(3, 255.0)
        scale = max(1, int(np.ceil(max(self.width, self.height) / _STRETCH_SAMPLE_PX)))
        shape = (self.band_count, max(1, self.height // scale), max(1, self.width // scale))
        with rasterio.open(self.path) as ds:
            sample = ds.read(out_shape=shape).astype(np.float64)[bands]
        low, high = np.zeros(3), np.ones(3)
        for k, band in enumerate(sample):
            valid = band[np.isfinite(band)]
            if self.nodata is not None:
                valid = valid[valid != self.nodata]
            if valid.size:
                low[k], high[k] = np.percentile(valid, _STRETCH_PERCENTILES)
            if high[k] <= low[k]:
                high[k] = low[k] + 1.0
        return low, high

    def read_rgb(self, window: PixelWindow | None = None) -> np.ndarray:
        """Pixels as ``(H, W, 3)`` uint8 RGB.

        uint8 data is used as is; other dtypes are stretched linearly between the 1st and 99th
        percentile of each band over the whole raster (so every window of a raster gets the same map).
        1- and 2-band rasters give gray replicated to three channels; an alpha band is ignored.
        """
        raw = self.read(window)[..., list(self.rgb_bands)].astype(np.float64)
        low, high = self._stretch
        rgb = (raw - low) / (high - low) * 255.0
        return np.clip(np.nan_to_num(rgb, nan=0.0), 0.0, 255.0).round().astype(np.uint8)


def write_geotiff(
    path: str | Path,
    pixels: np.ndarray,
    *,
    crs: str | pyproj.CRS,
    top_left_xy: tuple[float, float],
    pixel_size: float,
    colorinterp: tuple[str, ...] | None = None,
) -> Path:
    """Write ``pixels`` ``(H, W, bands)`` (or ``(H, W)``) as a north-up, deflate-compressed GeoTIFF.

    ``top_left_xy`` is the CRS position of the top-left corner of the top-left pixel; ``pixel_size`` is
    in CRS units. ``colorinterp`` names each band (rasterio ``ColorInterp`` names); 3-band rasters
    default to red, green, blue.
    """
    import rasterio
    from rasterio.enums import ColorInterp
    from rasterio.transform import from_origin

    data = pixels[..., None] if pixels.ndim == 2 else pixels
    height, width, bands = data.shape
    if colorinterp is None and bands == 3:
        colorinterp = ("red", "green", "blue")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    crs_wkt = pyproj.CRS.from_user_input(crs).to_wkt()
    transform = from_origin(top_left_xy[0], top_left_xy[1], pixel_size, pixel_size)
    profile = {"driver": "GTiff", "width": width, "height": height, "count": bands, "dtype": data.dtype,
               "crs": crs_wkt, "transform": transform, "compress": "deflate"}  # fmt: skip
    with rasterio.open(path, "w", **profile) as ds:
        ds.write(np.moveaxis(data, -1, 0))
        if colorinterp is not None:
            ds.colorinterp = [ColorInterp[c] for c in colorinterp]
    return path
