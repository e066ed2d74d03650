"""Configuration of the synthetic site generator, with one preset per scenario."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from satsfm.errors import SatsfmError
from satsfm.synthetic.ortho import OrthoLook
from satsfm.synthetic.scene import BLOCK_PITCH_M, Sun

SCENARIOS = ("campus", "two-zones", "degraded", "sparse", "large")
HELDOUT_SEEDS = range(9001, 9011)
"""Seeds of the held-out sites: only ``benchmarks/heldout.py`` makes them (``synthesize_site(...,
heldout=True)``); tests, the demo and tuning use other seeds, so the figures it reports were tuned on
nothing it measures."""


def check_seed(seed: int, heldout: bool) -> None:
    """A one-line error for a held-out seed unless ``heldout`` says the site is made to measure on it."""
    if seed in HELDOUT_SEEDS and not heldout:
        raise SatsfmError(f"seed {seed} is a held-out seed ({HELDOUT_SEEDS.start}-{HELDOUT_SEEDS.stop - 1}): "
                          "only the held-out benchmark makes those sites (--heldout)")  # fmt: skip


DEFAULT_IMAGES = {"campus": 60, "two-zones": 60, "degraded": 60, "sparse": 25, "large": 320}


@dataclass(frozen=True)
class SynthConfig:
    """What to synthesize. Lengths in metres, angles in degrees, headings clockwise from grid north."""

    scenario: str = "campus"
    """campus | two-zones | degraded | sparse | large (see ``satsfm.synthetic.layouts``)."""
    seed: int = 0
    """Seed of every random choice: same seed, byte-identical site."""
    n_images: int | None = None
    """Number of ground images; None takes the scenario's default (DEFAULT_IMAGES)."""
    degraded_step: int = 0
    """0..4, the `degraded` scenario's severity: fraction of degraded images 0, 15, 30, 45, 60%."""
    loop_fraction: float = 1.0
    """Fraction of each loop the cameras walk, from its start (the west end of the south side)."""
    cameras: int = 3
    """Devices in the collection (``satsfm.synthetic.devices``): 1 is one ``width`` x ``height`` pinhole of
    ``hfov_deg``; more draw each a resolution (a portrait among them), a field of view, distortion and a
    principal point."""
    width: int = 640
    """Image size and field of view of the single camera (``cameras`` 1)."""
    height: int = 480
    """... its height, px ..."""
    hfov_deg: float = 70.0
    """... and its horizontal field of view."""
    device_hfov_range_deg: tuple[float, float] = (50.0, 85.0)
    """With several devices: the range of their fields of view along the longer image side."""
    max_distortion_k1: float = 0.1
    """With several devices: their radial distortion ``k1`` lies in +-this (``k2`` in a quarter of it)."""
    max_principal_offset: float = 0.03
    """With several devices: their principal points lie off the centre by up to this fraction of the size."""
    exif_strip_fraction: float = 0.0
    """Fraction of the images written without EXIF (no focal length to start SfM or the matcher from)."""
    gps_fraction: float = 0.0
    """Fraction of the images (of those with EXIF) whose EXIF holds a phone GPS fix; 0: none."""
    gps_sigma_m: float = 8.0
    """A fix's error per axis (Gaussian), metres; written as its ``GPSDOP`` (the accuracy it states)."""
    gps_outlier_rate: float = 0.2
    """Fraction of the fixes that are outliers, ``gps_outlier_range_m`` away in a uniform direction (still
    stating ``gps_sigma_m``, as a phone does)."""
    gps_outlier_range_m: tuple[float, float] = (50.0, 500.0)
    """How far an outlier fix lies from the truth, metres (uniform)."""
    camera_height_m: float = 1.6
    """Mean height the devices are held at above the ground."""
    camera_height_jitter_m: float = 0.3
    """Each device is held ``camera_height_m`` +- this (uniform, drawn per device: the person carrying it)
    above the ground, each image of it 5 cm either way about that."""
    view_angle_deg: float = 45.0
    """Cameras look this far from the walking direction towards the block they walk around."""
    pitch_deg: float = -3.0
    """Mean camera pitch (negative looks down)."""
    heading_jitter_deg: float = 4.0
    """Each image's heading is the walk's plus the view angle +- this (uniform)."""
    pitch_jitter_deg: float = 7.0
    """Each image's pitch is ``pitch_deg`` +- this (uniform)."""
    roll_jitter_deg: float = 1.5
    """Each image's roll is +- this (uniform)."""
    lateral_jitter_m: float = 0.3
    """Each camera stands +- this across the walking line (uniform)."""
    half_extent_m: float = 150.0
    """The site (and its ortho) covers [-half_extent, half_extent]^2 metres about the centre."""
    gsd_m: float = 0.5
    """Ortho ground sample distance."""
    ground_texel_m: float = 0.1
    """Texel size of the ground texture."""
    facade_texel_m: float = 0.04
    """Texel size of the facade textures."""
    center_lat_deg: float = 39.1624
    """Latitude of the site's centre (WGS84) ..."""
    center_lon_deg: float = -76.8924
    """... and its longitude."""
    ground_alt_m: float = 20.0
    """Ellipsoidal height of the (flat) ground."""
    jpeg_quality: int = 92
    """JPEG quality of the ground images."""
    sensor_noise_sigma: float = 2.0
    """Gaussian sensor noise of the ground images, grey levels."""
    ortho: OrthoLook = field(default_factory=OrthoLook)
    """How the ortho differs from the ground views."""
    ortho_date: str = "2025-01-23"
    """The ortho's capture date (its file name)."""
    capture_date: str = "2025-03-14"
    """The ground images' capture date (EXIF, names)."""

    @property
    def images(self) -> int:
        return self.n_images if self.n_images is not None else DEFAULT_IMAGES[self.scenario]

    def validated(self) -> SynthConfig:
        """Self, after checking every field; raises :class:`SatsfmError` with a one-line reason."""
        if self.scenario not in SCENARIOS:
            raise SatsfmError(f"unknown scenario {self.scenario!r} (expected one of {', '.join(SCENARIOS)})")
        checks = [
            (self.images >= 2, f"need at least 2 images, got {self.images}"),
            (self.images <= 5000, f"at most 5000 images, got {self.images}"),
            (0.05 <= self.loop_fraction <= 1.0, f"loop fraction {self.loop_fraction} is outside 0.05..1"),
            (0 <= self.degraded_step <= 4, f"degraded step must be 0..4, got {self.degraded_step}"),
            (
                16 <= self.width <= 8192 and 16 <= self.height <= 8192,
                f"image size {self.width}x{self.height} px is outside 16..8192",
            ),  # fmt: skip
            (10.0 <= self.hfov_deg <= 150.0, f"hfov {self.hfov_deg} deg is outside 10..150"),
            (1 <= self.cameras <= 8, f"cameras must be 1..8, got {self.cameras}"),
            (
                10.0 <= self.device_hfov_range_deg[0] <= self.device_hfov_range_deg[1] <= 120.0,
                f"device field of view range {self.device_hfov_range_deg} deg is not an interval in 10..120",
            ),  # fmt: skip
            (0.0 <= self.max_distortion_k1 <= 0.3, f"max distortion k1 {self.max_distortion_k1} is outside 0..0.3"),
            (
                0.0 <= self.max_principal_offset <= 0.2,
                f"principal offset {self.max_principal_offset} is outside 0..0.2",
            ),
            (0.0 <= self.exif_strip_fraction <= 1.0, f"EXIF strip fraction {self.exif_strip_fraction} is outside 0..1"),
            (
                0.0 <= self.gps_fraction <= 1.0 and 0.0 <= self.gps_outlier_rate <= 1.0,
                f"GPS fraction {self.gps_fraction} and outlier rate {self.gps_outlier_rate} must lie in 0..1",
            ),
            (0.0 < self.gps_sigma_m <= 100.0, f"GPS sigma {self.gps_sigma_m} m is outside (0, 100]"),
            (
                0.0 <= self.gps_outlier_range_m[0] <= self.gps_outlier_range_m[1] <= 10000.0,
                f"GPS outlier range {self.gps_outlier_range_m} m is not an interval in 0..10000",
            ),
            (
                self.camera_height_m - self.camera_height_jitter_m >= 0.3
                and self.camera_height_m + self.camera_height_jitter_m <= 10.0
                and self.camera_height_jitter_m >= 0,
                f"camera heights {self.camera_height_m} +- {self.camera_height_jitter_m} m are outside 0.3..10",
            ),  # fmt: skip
            (abs(self.pitch_deg) + self.pitch_jitter_deg <= 45.0, "camera pitches must stay within +-45 deg"),
            (0.05 <= self.gsd_m <= 5.0, f"ortho GSD {self.gsd_m} m is outside 0.05..5"),
            (0.02 <= self.ground_texel_m <= 0.5, f"ground texel {self.ground_texel_m} m is outside 0.02..0.5"),
            (0.01 <= self.facade_texel_m <= 0.2, f"facade texel {self.facade_texel_m} m is outside 0.01..0.2"),
            (-80.0 <= self.center_lat_deg <= 84.0, f"site latitude {self.center_lat_deg} is outside UTM's -80..84"),
            (1 <= self.jpeg_quality <= 100, f"JPEG quality {self.jpeg_quality} is outside 1..100"),
            (0.0 <= self.ortho.lean_deg < 60.0, f"ortho lean {self.ortho.lean_deg} deg is outside 0..60"),
        ]
        for ok, message in checks:
            if not ok:
                raise SatsfmError(message)
        need = {"two-zones": 2.5 * BLOCK_PITCH_M, "large": 1.5 * BLOCK_PITCH_M}.get(self.scenario, 0.5 * BLOCK_PITCH_M)
        if self.half_extent_m < need + 4.0:
            raise SatsfmError(
                f"scenario {self.scenario} needs a half extent of at least {need + 4.0:.0f} m, got {self.half_extent_m}"
            )
        if self.half_extent_m > 1000.0:
            raise SatsfmError(f"half extent {self.half_extent_m} m is over 1000")
        return self

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "ortho"}
        out["ortho"] = {f.name: getattr(self.ortho, f.name) for f in fields(self.ortho) if f.name != "sun"}
        out["ortho"]["sun"] = {"azimuth_deg": self.ortho.sun.azimuth_deg, "elevation_deg": self.ortho.sun.elevation_deg}
        out["ortho"]["rgb_gains"] = list(self.ortho.rgb_gains)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> SynthConfig:
        """The inverse of :meth:`to_dict` (reads the ``config`` record of a site.json)."""
        look = dict(data.get("ortho", {}))
        sun = look.pop("sun", None)
        if sun is not None:
            look["sun"] = Sun(**sun)
        if "rgb_gains" in look:
            look["rgb_gains"] = tuple(look["rgb_gains"])
        names = {f.name for f in fields(cls)} - {"ortho"}
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k in names}
        return cls(**values, ortho=OrthoLook(**look))
