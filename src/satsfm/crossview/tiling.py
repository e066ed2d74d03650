"""Square satellite cells (70 m, 50% overlap by default) over each raster, sized in true ground metres.

A cell's side in pixels is ``round(cell_m / gsd)`` per axis with the raster's true GSD (so Web Mercator
cells are more CRS units than metres); cells step by at most ``(1 - overlap)`` of that, spread evenly so that the
first and last rows and columns end at the raster (or search window) edges: the whole area is covered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from satsfm.errors import SatsfmError
from satsfm.geo.enu import LocalEnu
from satsfm.geo.raster import GeoRaster, PixelWindow


@dataclass(frozen=True)
class Cell:
    """One satellite cell: ``id`` is ``<raster stem>/<row>_<col>`` in the cell grid."""

    id: str
    raster_index: int
    window: PixelWindow
    center_lat_lon: tuple[float, float]
    footprint_enu_m: np.ndarray  # (4, 2) corners TL, TR, BR, BL, east/north about the site origin

    @property
    def center_enu_m(self) -> np.ndarray:
        return self.footprint_enu_m.mean(axis=0)


def _starts(lo: int, hi: int, size: int, stride: int) -> list[int]:
    """Starts of the fewest windows of ``size`` that cover ``[lo, hi)`` stepping by at most ``stride``,
    evenly spread so the first starts at ``lo`` and the last ends at ``hi``."""
    if hi - lo <= size:
        return [lo]
    n = int(np.ceil((hi - lo - size) / stride)) + 1
    return [int(round(v)) for v in np.linspace(lo, hi - size, n)]


def tile_raster(
    raster: GeoRaster,
    raster_index: int,
    frame: LocalEnu,
    *,
    cell_m: float = 70.0,
    overlap: float = 0.5,
    search: PixelWindow | None = None,
) -> list[Cell]:
    """The cells of one raster (or of ``search``, a pixel window inside it), row-major from the top-left."""
    if cell_m <= 0 or not 0.0 <= overlap < 1.0:
        raise SatsfmError(f"tiling needs cell_m > 0 and 0 <= overlap < 1, got {cell_m}, {overlap}")
    gsd_x, gsd_y = raster.gsd_m
    size_c, size_r = max(1, round(cell_m / gsd_x)), max(1, round(cell_m / gsd_y))
    stride_c, stride_r = max(1, round(size_c * (1 - overlap))), max(1, round(size_r * (1 - overlap)))
    area = search or PixelWindow(0, 0, raster.width, raster.height)
    c0, r0 = max(0, area.col_off), max(0, area.row_off)
    c1, r1 = min(raster.width, area.col_off + area.width), min(raster.height, area.row_off + area.height)
    if c1 <= c0 or r1 <= r0:
        raise SatsfmError(f"search window {area} lies outside raster {raster.path.name}")
    cells = []
    for i, row in enumerate(_starts(r0, r1, size_r, stride_r)):
        for j, col in enumerate(_starts(c0, c1, size_c, stride_c)):
            w = PixelWindow(col, row, min(size_c, c1 - col), min(size_r, r1 - row))
            cols = np.array([w.col_off, w.col_off + w.width, w.col_off + w.width, w.col_off], float)
            rows = np.array([w.row_off, w.row_off, w.row_off + w.height, w.row_off + w.height], float)
            lat, lon = raster.lat_lon_from_pixel(w.col_off + w.width / 2, w.row_off + w.height / 2)
            cells.append(Cell(f"{raster.path.stem}/{i}_{j}", raster_index, w, (float(lat), float(lon)),
                              raster.enu_from_pixel(frame, cols, rows)))  # fmt: skip
    return cells


def site_frame(rasters: list[GeoRaster]) -> LocalEnu:
    """The site's local ENU origin: the mean of the raster centres, on the ellipsoid (altitude 0)."""
    centres = np.array([r.center_lat_lon for r in rasters])
    return LocalEnu.from_mean(centres[:, 0], centres[:, 1])
