"""The classical matcher: coarse sweep over every raster, fine refinement in the best cells, the ground
map for views that see little ground (``satsfm.crossview.classical``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from satsfm.crossview.backends import Query, SearchArea
from satsfm.crossview.classical.config import ClassicalConfig
from satsfm.crossview.classical.features import bev_grid, radius_px
from satsfm.crossview.classical.ncc import Spectra, Template, quarter_turns
from satsfm.crossview.classical.satellite import GroundMapSpectra, SatelliteCache, native_resolution_m
from satsfm.crossview.classical.view import Candidate, Prepared, View, ground_m2, prepare
from satsfm.crossview.groundmap import GroundMap, Sightings, view_sightings
from satsfm.crossview.hypotheses import FALLBACK_BACKEND, ImageHypotheses
from satsfm.crossview.store import ImageStore
from satsfm.executor import Executor, LocalExecutor

NAME = "classical"


def subpixel(ncc: np.ndarray, r: int, c: int) -> tuple[float, float]:
    """Parabola vertex through the peak and its neighbours along rows and columns."""

    def vertex(a: float, b: float, d: float) -> float:
        den = a - 2 * b + d
        return float(np.clip(0.5 * (a - d) / den, -0.5, 0.5)) if den < 0 else 0.0

    dr = vertex(ncc[r - 1, c], ncc[r, c], ncc[r + 1, c]) if 0 < r < ncc.shape[0] - 1 else 0.0
    dc = vertex(ncc[r, c - 1], ncc[r, c], ncc[r, c + 1]) if 0 < c < ncc.shape[1] - 1 else 0.0
    return r + dr, c + dc


@dataclass(frozen=True)
class Peak:
    score: float
    east_m: float
    north_m: float
    heading_deg: float
    pitch_deg: float
    raster_index: int
    candidate: int = 0  # which of the view's camera candidates (``_Prepared.candidates``) gave it


class ClassicalBackend:
    """The ``classical`` backend (``satsfm.crossview.backends``)."""

    name = NAME
    simulation = False
    searches_pitch = True

    def __init__(self, top_k: int, seed: int, conf: ClassicalConfig) -> None:
        """``top_k`` hypotheses per image; ``seed``: the vanishing point's RANSAC (a generator seeded anew
        for each image)."""
        self.top_k, self.seed, self.conf = top_k, seed, conf.validated()
        self.cache = SatelliteCache(self.conf)

    def _template(self, bev: np.ndarray, mask: np.ndarray, heading_deg: float,
                  resolution_m: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """The BEV turned so that up is the pixel grid's up, ``heading_deg`` being relative to it:
        ``(2r+1)^2`` px with the camera at the centre pixel."""
        r = radius_px(self.conf, resolution_m)
        d = np.arange(-r, r + 1) * resolution_m
        east, north = np.meshgrid(d, -d)  # row 0 is up
        h = np.radians(heading_deg)
        right = np.cos(h) * east - np.sin(h) * north
        forward = np.sin(h) * east + np.cos(h) * north
        col = ((right + self.conf.half_width_m) / resolution_m - 0.5).astype(np.float32)
        row = ((self.conf.far_m - forward) / resolution_m - 0.5).astype(np.float32)
        t = np.stack([cv2.remap(b, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT) for b in bev])
        # a template cell counts only when all four BEV cells it interpolates are valid
        m = cv2.remap(mask.astype(np.float32), col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT) > 0.999
        return t, m

    def _bevs(self, view: View, pitches: list[float], resolution_m: float, free_space: bool) -> list[tuple]:
        """Per pitch: the BEV's channels, their mask, and with ``free_space`` its occupancy (``View``)."""
        grid = bev_grid(self.conf, resolution_m)
        return [(*view.bev(p, grid), view.occupancy(p, grid, self.conf.building_depth_m) if free_space else None)
                for p in pitches]  # fmt: skip

    def _sweep(self, spectra: Spectra, bevs, headings, resolution_m: float, ground: Spectra | None = None,
               strides: Sequence[int] | None = None):  # fmt: skip
        """Per pixel, the best NCC over headings x BEVs, and which heading and BEV gave it. With ``ground``
        (the ground map's spectra), each BEV's free space is correlated with it too, counting as
        ``occupancy_weight`` channels in the mean. Headings a multiple of 90 deg apart share one template,
        turned exactly (``Spectra.ncc``). With ``strides``, BEV ``b`` is tried at every ``strides[b]``-th
        heading only."""
        best: np.ndarray | None = None
        which: np.ndarray = np.zeros((0, 0), np.int32)
        w = self.conf.occupancy_weight
        headings = np.asarray(headings, float)
        for b, (bev, mask, free) in enumerate(bevs):
            subset = np.arange(0, len(headings), strides[b] if strides is not None else 1)
            for base, turns in quarter_turns(headings[subset]):
                template = Template.of(*self._template(bev, mask, base, resolution_m))
                free_template = (
                    Template.of(*self._template(free[0], free[1], base, resolution_m)) if ground is not None else None
                )
                for j, q in turns:
                    i = int(subset[j])
                    ncc = spectra.ncc(template, q)
                    if ground is not None:
                        ncc = (len(bev) * ncc + w * ground.ncc(free_template, q)) / (len(bev) + w)
                    if best is None:
                        best, which = np.full_like(ncc, -np.inf), np.zeros(ncc.shape, np.int32)
                    better = ncc > best
                    np.copyto(which, b * len(headings) + i, where=better)
                    np.copyto(best, ncc, where=better)
        return best, headings[which % len(headings)], which // len(headings)

    def _coarse_peaks(self, area: SearchArea, prepared: Prepared, ground: GroundMapSpectra | None) -> list[Peak]:
        """Each cell's best placement at the coarse resolution over every camera candidate, best first, one
        per distinct place; with ``ground``, the view's free space matched against that ground map too."""
        peaks = [p for c, candidate in enumerate(prepared.candidates)
                 for p in self._cell_peaks(area, candidate, c, ground)]  # fmt: skip
        peaks.sort(key=lambda p: -p.score)
        distinct: list[Peak] = []
        for p in peaks:
            if all(
                np.hypot(p.east_m - q.east_m, p.north_m - q.north_m) >= self.conf.min_peak_separation_m
                for q in distinct
            ):
                distinct.append(p)
        return distinct

    def _cell_peaks(
        self, area: SearchArea, candidate: Candidate, index: int, ground: GroundMapSpectra | None
    ) -> list[Peak]:
        """Each cell's best placement of one camera candidate at the coarse resolution.
        ``pitches[gravity_index]`` (when not None) is SfM's pitch, tried at every heading step, the others at
        every ``gravity_offset_heading_stride``-th."""
        res = self.conf.coarse_resolution_m
        view, pitches, gravity_index = candidate.view, candidate.pitches, candidate.gravity_index
        headings = np.arange(0.0, 360.0, self.conf.heading_step_deg)
        bevs = self._bevs(view, pitches, res, free_space=ground is not None)
        strides = [
            1 if gravity_index in (None, b) else self.conf.gravity_offset_heading_stride for b in range(len(pitches))
        ]
        peaks = []
        for k in range(len(area.rasters)):
            sat = self.cache.satellite(area, k, res)
            ground_k = self.cache.ground_probability(ground, area, k, res) if ground is not None else None
            best, best_h, best_b = self._sweep(sat.spectra, bevs, headings, res, ground_k, strides)
            for cell in area.cells:
                if cell.raster_index != k:
                    continue
                w = cell.window
                r0, c0 = int(w.row_off * sat.scale), int(w.col_off * sat.scale)
                r1 = min(best.shape[0], int(np.ceil((w.row_off + w.height) * sat.scale)))
                c1 = min(best.shape[1], int(np.ceil((w.col_off + w.width) * sat.scale)))
                if r1 <= r0 or c1 <= c0:
                    continue
                sub = best[r0:r1, c0:c1]
                i, j = np.unravel_index(int(np.argmax(sub)), sub.shape)
                r, c = r0 + i, c0 + j
                east, north = sat.enu_from_px @ [c, r, 1.0]
                heading = float(best_h[r, c]) + sat.up_azimuth_deg
                pitch = pitches[int(best_b[r, c])]
                peaks.append(Peak(float(best[r, c]), float(east), float(north), heading, pitch, k, index))
        return peaks

    def _refine(self, area: SearchArea, view: View, peak: Peak, ground: GroundMapSpectra | None) -> Peak:
        """Full resolution around a coarse peak, one variable at a time: heading +-step by 1 deg at the
        coarse pitch, the refine pitches at that heading, heading +-1 by 0.25 deg; sub-pixel position.
        (Headings and pitches swept jointly took 2.5x as long, for the same best of the top 5 on three
        campus sites and one top-1 more within 5 m on two of them, out of 40.)"""
        sat = self.cache.satellite(area, peak.raster_index, native_resolution_m(area.rasters[peak.raster_index]))
        res = sat.resolution_m
        col, row = sat.px_from_enu @ [peak.east_m, peak.north_m, 1.0]
        half = int(np.ceil((self.conf.fine_radius_m + self.conf.coarse_resolution_m) / res))
        pad = sat.spectra.pad  # the template radius
        rows, cols = sat.spectra.image.shape[1] - 2 * pad, sat.spectra.image.shape[2] - 2 * pad
        r0, c0 = max(0, int(round(row)) - half), max(0, int(round(col)) - half)
        r1, c1 = min(rows, int(round(row)) + half + 1), min(cols, int(round(col)) + half + 1)
        # the window and one cell around it (for the sub-pixel parabola), with the padded context of each
        off_r, off_c = max(0, r0 - 1), max(0, c0 - 1)
        end_r, end_c = min(rows, r1 + 1), min(cols, c1 + 1)
        crop = np.s_[:, off_r : end_r + 2 * pad, off_c : end_c + 2 * pad]
        spectra = Spectra.of_padded(sat.spectra.image[crop], pad)
        ground_crop = None
        if ground is not None:
            probability = self.cache.ground_probability(ground, area, peak.raster_index, res)
            ground_crop = Spectra.of_padded(probability.image[crop], pad)
        heading = peak.heading_deg - sat.up_azimuth_deg  # relative to the pixel grid's up
        pitch = peak.pitch_deg
        span = self.conf.heading_step_deg
        stages = ((np.arange(-span, span + 0.5, 1.0), (0.0,)), ((0.0,), self.conf.refine_pitch_offsets_deg),
                  (np.arange(-1.0, 1.125, 0.25), (0.0,)))  # fmt: skip
        for heading_offsets_deg, pitch_offsets_deg in stages:
            headings = heading + np.asarray(heading_offsets_deg)
            pitches = [pitch + o for o in pitch_offsets_deg]
            bevs = self._bevs(view, pitches, res, free_space=ground is not None)
            best, best_h, best_b = self._sweep(spectra, bevs, headings, res, ground_crop)
            inner = np.full(best.shape, -np.inf)
            inner[r0 - off_r : r1 - off_r, c0 - off_c : c1 - off_c] = best[
                r0 - off_r : r1 - off_r, c0 - off_c : c1 - off_c
            ]
            i, j = np.unravel_index(int(np.argmax(inner)), inner.shape)
            heading, pitch = float(best_h[i, j]), pitches[int(best_b[i, j])]
        ri, ci = subpixel(best, int(i), int(j))
        east, north = sat.enu_from_px @ [ci + off_c, ri + off_r, 1.0]
        return Peak(float(best[i, j]), float(east), float(north), heading + sat.up_azimuth_deg, pitch,
                     peak.raster_index, peak.candidate)  # fmt: skip

    def _match(self, prepared: Prepared, area: SearchArea,
               ground: GroundMapSpectra | None = None) -> tuple[ImageHypotheses, Peak]:  # fmt: skip
        """The coarse sweep, the top-K cells refined (with ``ground``, the free space against that ground map
        too); the hypotheses and the top-1 peak."""
        coarse = self._coarse_peaks(area, prepared, ground)[: self.top_k]
        fine = sorted((self._refine(area, prepared.candidates[p.candidate].view, p, ground) for p in coarse),
                      key=lambda p: -p.score)  # fmt: skip
        hyps = tuple(area.hypothesis(p.east_m, p.north_m, p.heading_deg, p.score, NAME) for p in fine)
        runner_up = fine[1].score if len(fine) > 1 else 0.0
        confidence = float(np.clip((fine[0].score - runner_up) / max(fine[0].score, 1e-6), 0.0, 1.0))
        how = prepared.candidates[fine[0].candidate].description
        notes = prepared.notes + ([how] if how != "SfM gravity" else [])
        status = "ok" if not notes else "; ".join(notes)
        return ImageHypotheses(prepared.stem, hyps, fine[0].pitch_deg, status, confidence), fine[0]

    def _sightings(self, area: SearchArea, view: View, top: Peak) -> Sightings:
        """What a view sees at its top-1 pose, for the ground map."""
        k = top.raster_index
        sat = self.cache.satellite(area, k, native_resolution_m(area.rasters[k]))
        grid = bev_grid(self.conf, sat.resolution_m)
        _, ground = view.bev(top.pitch_deg, grid)
        _, seen = view.occupancy(top.pitch_deg, grid, self.conf.building_depth_m)
        return view_sightings(k, self.cache.lab(area, k), sat.px_from_enu, top.east_m, top.north_m, top.heading_deg,
                              grid, ground, seen)  # fmt: skip

    def localize(self, query: Query, area: SearchArea) -> ImageHypotheses:
        """One image on its own: the ground texture only (``localize_all`` adds the ground map)."""
        prepared = prepare(query, self.conf, self.seed)
        return unreadable(query.stem, area) if prepared is None else self._match(prepared, area)[0]

    def first_look(self, area: SearchArea, query: Query) -> tuple[ImageHypotheses | None, Sightings | None, float]:
        """An image matched on its own, with what it teaches the ground map (when one is built); or, with
        ``ground_map`` on and under ``ground_map_below_m2`` of ground in view, None and that area to wait."""
        prepared = prepare(query, self.conf, self.seed)
        if prepared is None:
            return unreadable(query.stem, area), None, 0.0
        seen_m2 = ground_m2(prepared, self.conf) if self.conf.ground_map else 0.0
        if self.conf.ground_map and seen_m2 < self.conf.ground_map_below_m2:
            return None, None, seen_m2
        result, top = self._match(prepared, area)
        seen = self._sightings(area, prepared.candidates[top.candidate].view, top) if self.conf.ground_map else None
        return result, seen, seen_m2

    def second_look(self, area: SearchArea, ground: GroundMapSpectra | None, ground_images: int, query: Query,
                    seen_m2: float) -> ImageHypotheses:  # fmt: skip
        """A waiting image (``first_look``), matched with the ground map when it was built (taught by
        ``ground_images`` images)."""
        prepared = prepare(query, self.conf, self.seed)
        if prepared is None:  # read once already: gone since
            return unreadable(query.stem, area)
        if ground is not None:
            prepared.notes.append(f"{seen_m2:.0f} m2 of ground in view: matched with its free space against "
                                  f"the ground map of {ground_images} images")  # fmt: skip
        else:
            prepared.notes.append(f"{seen_m2:.0f} m2 of ground in view; no ground map (taught by "
                                  f"{ground_images} images, needs {self.conf.ground_map_min_images})")  # fmt: skip
        return self._match(prepared, area, ground)[0]

    def localize_all(self, queries: Sequence[Query], area: SearchArea, store: ImageStore | None = None,
                     executor: Executor | None = None) -> dict[str, ImageHypotheses]:  # fmt: skip
        """Every image; with ``ground_map``, those with little ground in view after the others, with the
        ground map they taught (module docstring). Images ``store`` holds as finished are taken from it
        (what they taught too) and each is kept there as it finishes; the images of each round run on
        ``executor``, with this backend and its satellite spectra sent once."""
        store, executor = store or ImageStore(), executor or LocalExecutor()
        results: dict[str, ImageHypotheses] = {}
        ground_map = GroundMap()
        finished, todo = store.split(queries)
        for stem, (result, extras) in finished.items():
            results[stem] = result
            if extras:
                ground_map.add(Sightings.from_arrays(extras))
        if todo:
            self.cache.prepare(area, self.conf.coarse_resolution_m, colours=self.conf.ground_map)
        waiting: list[tuple[Query, float]] = []
        for index, (result, seen, seen_m2) in executor.map(_first_look, (self, area), todo):
            if result is None:
                waiting.append((todo[index], seen_m2))
                continue
            if seen is not None:
                ground_map.add(seen)
            store.finish(result, None if seen is None else seen.to_arrays())
            results[result.stem] = result
        ground = None
        if waiting and ground_map.images >= self.conf.ground_map_min_images:
            ground = GroundMapSpectra(ground_map)
            self.cache.prepare_ground(ground, area, self.conf.coarse_resolution_m)
        for _, result in executor.map(_second_look, (self, area, ground, ground_map.images), waiting):
            store.finish(result)
            results[result.stem] = result
        self.cache.release_colours()
        return {q.stem: results[q.stem] for q in queries}


def _first_look(shared: tuple[ClassicalBackend, SearchArea], query: Query):
    backend, area = shared
    return backend.first_look(area, query)


def _second_look(shared: tuple[ClassicalBackend, SearchArea, GroundMapSpectra | None, int],
                 waiting: tuple[Query, float]) -> ImageHypotheses:  # fmt: skip
    backend, area, ground, ground_images = shared
    return backend.second_look(area, ground, ground_images, *waiting)


def unreadable(stem: str, area: SearchArea) -> ImageHypotheses:
    """The fallback of an image that cannot be read: one hypothesis at the search area's centre."""
    east_min, east_max, north_min, north_max = area.bounds_enu_m
    centre = area.hypothesis((east_min + east_max) / 2, (north_min + north_max) / 2, 0.0, -1.0, FALLBACK_BACKEND)
    return ImageHypotheses(stem, (centre,), 0.0, "fallback: image unreadable, site centre", 0.0)
