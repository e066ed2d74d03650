"""The satellite side of the classical matcher: each raster's feature channels resampled to a resolution,
their spectra and the ENU <-> pixel maps, computed when first asked and kept for every image of a site."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from satsfm.crossview.backends import SearchArea
from satsfm.crossview.classical.config import ClassicalConfig
from satsfm.crossview.classical.features import channels, feature_image, radius_px
from satsfm.crossview.classical.ncc import Spectra
from satsfm.crossview.groundmap import GroundMap, lab_of
from satsfm.geo.raster import GeoRaster


@dataclass(frozen=True)
class Satellite:
    """One raster resampled to a resolution, its spectra, and the ENU <-> pixel affine maps."""

    spectra: Spectra
    px_from_enu: np.ndarray  # 2x3: (col, row), pixel centres at integers, from (east, north)
    enu_from_px: np.ndarray  # 2x3
    scale: float  # resampled px per raster px
    resolution_m: float

    @property
    def up_azimuth_deg(self) -> float:
        """True azimuth of the pixel grid's up (minus rows): templates are turned by headings relative to it
        (a UTM raster's grid north is the meridian convergence off true north)."""
        east, north = -self.enu_from_px[:, 1]
        return float(np.degrees(np.arctan2(east, north)))


def native_resolution_m(raster: GeoRaster) -> float:
    """A raster's own resolution, the one fine matching works at: its mean ground sample distance (m)."""
    return float(np.mean(raster.gsd_m))


def affine_px_from_enu(raster: GeoRaster, area: SearchArea, scale: float) -> np.ndarray:
    """A 2x3 affine fit of ENU -> pixel-centre coordinates (at ``scale`` px per raster px) through a
    5x5 grid of points: exact for a site-sized raster up to the projection's curvature (mm here)."""
    cols, rows = np.meshgrid(np.linspace(0, raster.width, 5), np.linspace(0, raster.height, 5))
    enu = raster.enu_from_pixel(area.frame, cols.ravel(), rows.ravel())
    a = np.column_stack([enu, np.ones(len(enu))])
    target = np.column_stack([cols.ravel(), rows.ravel()]) * scale - 0.5
    sol, *_ = np.linalg.lstsq(a, target, rcond=None)
    return sol.T


@dataclass
class GroundMapSpectra:
    """A site's ground map while the waiting views are matched with it, and the spectra of its
    ``P(ground)`` per raster and resolution as the sweeps ask for them."""

    map: GroundMap
    spectra: dict[tuple[int, float], Spectra] = field(default_factory=dict)


class SatelliteCache:
    """Each raster's pixels (read once), Lab colours (while a ground map is taught and used) and feature
    spectra per resolution."""

    def __init__(self, conf: ClassicalConfig) -> None:
        self.conf = conf
        self._satellites: dict[tuple[int, float], Satellite] = {}
        self._rgbs: dict[int, np.ndarray] = {}
        self._labs: dict[int, np.ndarray] = {}

    def rgb(self, area: SearchArea, raster_index: int) -> np.ndarray:
        """A raster's pixels, read once for every resolution and the ground map."""
        if raster_index not in self._rgbs:
            self._rgbs[raster_index] = area.rasters[raster_index].read_rgb()
        return self._rgbs[raster_index]

    def satellite(self, area: SearchArea, raster_index: int, resolution_m: float) -> Satellite:
        key = (raster_index, resolution_m)
        if key not in self._satellites:
            raster = area.rasters[raster_index]
            feature = feature_image(self.rgb(area, raster_index), self.conf.feature)
            scale = native_resolution_m(raster) / resolution_m
            if abs(scale - 1.0) > 1e-6:
                feature = cv2.resize(feature, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            px_from_enu = affine_px_from_enu(raster, area, scale)
            spectra = Spectra.of(channels(feature, self.conf.highpass_sigma_m, resolution_m),
                                 radius_px(self.conf, resolution_m))  # fmt: skip
            enu_from_px = cv2.invertAffineTransform(px_from_enu)
            self._satellites[key] = Satellite(spectra, px_from_enu, enu_from_px, scale, resolution_m)
        return self._satellites[key]

    def lab(self, area: SearchArea, raster_index: int) -> np.ndarray:
        """A raster's Lab colours (``groundmap.lab_of``)."""
        if raster_index not in self._labs:
            self._labs[raster_index] = lab_of(self.rgb(area, raster_index))
        return self._labs[raster_index]

    def ground_probability(self, ground: GroundMapSpectra, area: SearchArea, raster_index: int,
                            resolution_m: float) -> Spectra:  # fmt: skip
        """The spectra of the ground map's ``P(ground)`` over a raster at a resolution."""
        key = (raster_index, resolution_m)
        if key not in ground.spectra:
            probability = ground.map.probability(raster_index, self.lab(area, raster_index))
            scale = self.satellite(area, raster_index, resolution_m).scale
            if abs(scale - 1.0) > 1e-6:
                probability = cv2.resize(probability, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            ground.spectra[key] = Spectra.of(probability[None], radius_px(self.conf, resolution_m))
        return ground.spectra[key]

    def prepare(self, area: SearchArea, coarse_resolution_m: float, colours: bool) -> None:
        """Compute now what the images of a site will ask for (each raster at ``coarse_resolution_m`` and at
        its own, and its colours when a ground map is taught), so that it is sent to workers ready."""
        for k, raster in enumerate(area.rasters):
            for resolution_m in (coarse_resolution_m, native_resolution_m(raster)):
                self.satellite(area, k, resolution_m)
            if colours:
                self.lab(area, k)

    def prepare_ground(self, ground: GroundMapSpectra, area: SearchArea, coarse_resolution_m: float) -> None:
        """The ground map's spectra the waiting images will ask for (as ``prepare``)."""
        for k, raster in enumerate(area.rasters):
            for resolution_m in (coarse_resolution_m, native_resolution_m(raster)):
                self.ground_probability(ground, area, k, resolution_m)

    def release_colours(self) -> None:
        """Drop the Lab colours (12 bytes a raster pixel), needed again only by the next site's ground map."""
        self._labs.clear()
