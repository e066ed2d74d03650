"""Settings of the classical matcher (what each does: ``satsfm.crossview.classical``; why each default:
docs/experiments.md)."""

from __future__ import annotations

from dataclasses import dataclass

from satsfm.errors import SatsfmError

FEATURES = ("exg", "gray")


@dataclass(frozen=True)
class ClassicalConfig:
    """How the classical matcher warps, masks, sweeps and refines. Lengths in metres, angles in degrees."""

    camera_height_m: float = 1.6
    """The height the cameras are taken to be held at above the ground where nothing measured it
    (``Query.camera_height_m``): a stated prior (handheld photos are about 1.3-1.9 m up), not an
    estimate."""
    near_m: float = 3.0
    """The BEV starts this far ahead of the camera ..."""
    far_m: float = 40.0
    """... and reaches this far: farther ground is coarse in the image but tells one block from the next."""
    half_width_m: float = 30.0
    """The BEV reaches this far to each side."""
    coarse_resolution_m: float = 1.0
    """Cell size of the coarse sweep over the whole raster (the fine stage works at the raster's own)."""
    heading_step_deg: float = 5.0
    """Heading step of the coarse sweep (the fine stage steps 1 then 0.25 deg about the coarse heading)."""
    pitch_candidates_deg: tuple[float, ...] = (-8.0, -6.0, -4.0, -2.0)
    """Pitches tried when neither SfM nor the vertical vanishing point gives one."""
    fov_search_hfov_deg: tuple[float, ...] = (45.0, 55.0, 65.0, 75.0, 85.0)
    """Horizontal fields of view tried for an image with no camera (no calibration, no EXIF, not
    registered by SfM)."""
    min_peak_separation_m: float = 10.0
    """Coarse peaks closer than this are one place."""
    fine_radius_m: float = 4.0
    """The fine stage searches this far about a coarse peak."""
    feature: str = "exg"
    """What is correlated: ``exg`` (the excess-green index, which keeps its contrast across the sun and
    colour change between photo and ortho) or ``gray``."""
    highpass_sigma_m: float = 2.5
    """The feature's high-pass (less a Gaussian of this sigma) is a second channel; 0 turns it off."""
    gravity_pitch_offsets_deg: tuple[float, ...] = (-0.5, 0.0, 0.5)
    """The coarse sweep tries SfM's pitch plus each of these (the far ground shifts with the pitch) ..."""
    gravity_offset_heading_stride: int = 3
    """... SfM's own pitch at every heading step, the offsets at every this-th."""
    vanishing_pitch_offsets_deg: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    """A vanishing point's pitch is rougher: the coarse sweep tries it plus each of these, at every heading."""
    refine_pitch_offsets_deg: tuple[float, ...] = (-0.5, -0.25, 0.0, 0.25, 0.5)
    """The fine stage tries the coarse pitch plus each of these."""
    vanishing_point: bool = True
    """Take pitch and roll from the vertical vanishing point where SfM gives no gravity (off: search
    ``pitch_candidates_deg``)."""
    ground_map: bool = True
    """Views with little ground in view wait for the site's ground map, taught by the others' top-1s."""
    ground_map_below_m2: float = 300.0
    """A view with less ground than this in its coarse BEV waits for the ground map ..."""
    ground_map_min_images: int = 5
    """... which at least this many views must teach, else the waiting views are matched alone."""
    building_depth_m: float = 4.0
    """A waiting view's free space: this much building behind the facades that cut its ground off ..."""
    occupancy_weight: float = 1.0
    """... correlated with the ground map, counting as this many channels in the mean."""

    def validated(self) -> ClassicalConfig:
        """Self, after checking the fields; raises :class:`SatsfmError` with a one-line reason."""
        if self.feature not in FEATURES:
            raise SatsfmError(f"classical backend: unknown feature {self.feature!r} (expected one of "
                              f"{', '.join(FEATURES)})")  # fmt: skip
        if self.gravity_offset_heading_stride < 1:
            raise SatsfmError("classical backend: gravity_offset_heading_stride must be >= 1, got "
                              f"{self.gravity_offset_heading_stride}")  # fmt: skip
        if not 0 < self.near_m < self.far_m or self.half_width_m <= 0 or self.coarse_resolution_m <= 0:
            raise SatsfmError("classical backend: needs 0 < near_m < far_m, half_width_m > 0, coarse_resolution_m > 0")
        if self.heading_step_deg <= 0 or self.camera_height_m <= 0 or self.highpass_sigma_m < 0:
            raise SatsfmError(
                "classical backend: needs heading_step_deg > 0, camera_height_m > 0, highpass_sigma_m >= 0"
            )
        if not self.fov_search_hfov_deg or not all(5.0 <= h <= 170.0 for h in self.fov_search_hfov_deg):
            raise SatsfmError(f"classical backend: fov_search_hfov_deg {self.fov_search_hfov_deg} must lie in 5..170")
        return self
