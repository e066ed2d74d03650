"""Write a synthetic site in the WRIVA-CVGL layout, with exact ground truth.

Output::

    <site>/ground/<stem>.jpg           limited-FOV ground images from several devices, with their EXIF
                                       (``satsfm.synthetic.devices``; a fraction stripped when asked; a
                                       phone GPS fix in a fraction of them when asked, ``gps_*``)
    <site>/maxar/<date>-synthetic.tif  the true ortho, UTM CRS, north-up
    <site>/reference/<stem>.json       WRIVA v4.2 metadata: lat/lon/alt, omega/phi/kappa (ENU, true north), intrinsics
    <site>/site.json                   generator record: config, CRS and grid origin, devices, buildings,
                                       doppelganger groups, zones, and per image its device, zone, pose in the
                                       grid frame, visible buildings and faces, degradation, whether it has EXIF,
                                       its GPS fix's offset from the truth and whether it is an outlier
"""

from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyproj
from PIL import Image
from tqdm import tqdm

from satsfm.errors import SatsfmError
from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll, rot_z_deg
from satsfm.geo.raster import write_geotiff
from satsfm.geo.utm import meridian_convergence_deg, utm_crs_for
from satsfm.gps.exif import TAG_GPS_IFD, GpsFix, gps_ifd
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.io.wriva import WrivaExtrinsics, WrivaMetadata, write_metadata
from satsfm.synthetic.config import SynthConfig, check_seed
from satsfm.synthetic.degrade import DEGRADED_FRACTION, KINDS, degrade
from satsfm.synthetic.devices import draw_devices
from satsfm.synthetic.layouts import build_layout
from satsfm.synthetic.ortho import render_ortho
from satsfm.synthetic.render import Renderer
from satsfm.synthetic.scene import Layout, Scene, Sun

log = logging.getLogger(__name__)

GROUND_SUN = Sun(azimuth_deg=145.0, elevation_deg=50.0)
SITE_JSON_VERSION = 2


@dataclass(frozen=True)
class CameraSample:
    """One ground camera in the local grid frame (heading clockwise from grid north)."""

    stem: str
    loop: int
    zone: int
    center: np.ndarray  # (3,) metres
    heading_grid_deg: float
    pitch_deg: float
    roll_deg: float
    degradation: str | None
    device: int
    exif: bool
    gps_offset_m: np.ndarray | None
    """(2,) grid east/north metres from the truth to its EXIF GPS fix; None: no fix written."""
    gps_outlier: bool

    @property
    def cam_from_grid(self) -> np.ndarray:
        return cam_from_enu_from_heading_pitch_roll(self.heading_grid_deg, self.pitch_deg, self.roll_deg)


def sample_cameras(conf: SynthConfig, layout: Layout) -> list[CameraSample]:
    """Cameras spread evenly along the scenario's loops (images split by loop length), jittered; each
    image taken by a device drawn uniformly, and written without EXIF with ``exif_strip_fraction``."""
    rng = np.random.default_rng([conf.seed, 10])
    device_rng = np.random.default_rng([conf.seed, 12])
    devices = device_rng.integers(0, conf.cameras, conf.images)
    with_exif = device_rng.uniform(size=conf.images) >= conf.exif_strip_fraction
    gps_rng = np.random.default_rng([conf.seed, 14])
    with_gps = with_exif & (gps_rng.uniform(size=conf.images) < conf.gps_fraction)
    gps_outlier = gps_rng.uniform(size=conf.images) < conf.gps_outlier_rate
    gps_offset = gps_rng.normal(0.0, conf.gps_sigma_m, (conf.images, 2))
    away_m = gps_rng.uniform(*conf.gps_outlier_range_m, conf.images)
    away_rad = gps_rng.uniform(0.0, 2 * np.pi, conf.images)
    gps_offset[gps_outlier] = np.stack([away_m * np.sin(away_rad), away_m * np.cos(away_rad)], -1)[gps_outlier]
    device_height = conf.camera_height_m + device_rng.uniform(-1, 1, conf.cameras) * conf.camera_height_jitter_m
    lengths = np.array([loop.length_m for loop in layout.loops])
    counts = np.floor(conf.images * lengths / lengths.sum()).astype(int)
    counts[: conf.images - counts.sum()] += 1
    fraction = DEGRADED_FRACTION[conf.degraded_step] if conf.scenario == "degraded" else 0.0
    samples: list[CameraSample] = []
    for index, (loop, count) in enumerate(zip(layout.loops, counts, strict=True)):
        step = loop.length_m * conf.loop_fraction / count
        s = rng.uniform(0, step) + step * np.arange(count)
        xy, tangent = loop.point_at(s)
        inward = np.stack([-tangent[:, 1], tangent[:, 0]], -1)  # left of the walking direction (ccw loop)
        xy = xy + inward * rng.uniform(-conf.lateral_jitter_m, conf.lateral_jitter_m, (count, 1))
        walk_deg = np.degrees(np.arctan2(tangent[:, 0], tangent[:, 1]))
        heading = walk_deg - conf.view_angle_deg + rng.uniform(-1, 1, count) * conf.heading_jitter_deg
        pitch = conf.pitch_deg + rng.uniform(-1, 1, count) * conf.pitch_jitter_deg
        roll = rng.uniform(-1, 1, count) * conf.roll_jitter_deg
        height = rng.uniform(-0.05, 0.05, count)  # about the height its device is held at
        # Degradations are nested across steps: an image degraded at step s stays degraded above s.
        draw = rng.uniform(size=count)
        kind = rng.integers(0, len(KINDS), count)
        for k in range(count):
            i = len(samples)
            t = 2 * i
            device = int(devices[i])
            stem = (f"cam{device + 1:02d}-{conf.capture_date}_{10 + t // 3600:02d}-{t // 60 % 60:02d}-{t % 60:02d}"
                    f"-{i:04d}")  # fmt: skip
            samples.append(
                CameraSample(
                    stem=stem,
                    loop=index,
                    zone=loop.zone,
                    center=np.array([xy[k, 0], xy[k, 1], device_height[device] + height[k]]),
                    heading_grid_deg=float((heading[k] + 180.0) % 360.0 - 180.0),
                    pitch_deg=float(pitch[k]),
                    roll_deg=float(roll[k]),
                    degradation=KINDS[kind[k]] if draw[k] < fraction else None,
                    device=device,
                    exif=bool(with_exif[i]),
                    gps_offset_m=gps_offset[i] if with_gps[i] else None,
                    gps_outlier=bool(with_gps[i] and gps_outlier[i]),
                )
            )
    return samples


def _prepare_output(out_dir: Path, overwrite: bool) -> Path:
    if out_dir.exists() and not out_dir.is_dir():
        raise SatsfmError(f"output {out_dir} exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not overwrite:
            raise SatsfmError(f"output folder {out_dir} is not empty; pass --overwrite to replace the site in it")
        for name in ("ground", "maxar", "reference"):
            shutil.rmtree(out_dir / name, ignore_errors=True)
        (out_dir / "site.json").unlink(missing_ok=True)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".satsfm-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SatsfmError(f"cannot write to output folder {out_dir}: {exc.strerror or exc}") from None
    return out_dir


def make_scene(conf: SynthConfig) -> Scene:
    """The scene a config describes (deterministic: the same config gives the same pixels)."""
    return Scene(build_layout(conf), conf.seed, GROUND_SUN, conf.ground_texel_m, conf.facade_texel_m)


def load_site_record(site_dir: str | Path) -> tuple[dict, SynthConfig]:
    """The ``site.json`` of a synthetic site and the config that made it."""
    path = Path(site_dir) / "site.json"
    record = read_json_object(path)
    if record.get("generator") != "satsfm.synthetic":
        raise SatsfmError(f"{path} is not a satsfm synthetic site record")
    return record, SynthConfig.from_dict(record["config"])


def ensure_site(conf: SynthConfig, out_dir: str | Path) -> Path:
    """The site ``conf`` describes in ``out_dir``: the one there when it was made from the same config,
    else synthesized anew (replacing it)."""
    conf = conf.validated()
    out_dir = Path(out_dir)
    if (out_dir / "site.json").exists() and load_site_record(out_dir)[1] == conf:
        return out_dir
    return synthesize_site(conf, out_dir, overwrite=True)


def synthesize_site(conf: SynthConfig, out_dir: str | Path, *, overwrite: bool = False, heldout: bool = False) -> Path:
    """Generate the site described by ``conf`` into ``out_dir`` and return ``out_dir``. A seed of
    ``HELDOUT_SEEDS`` is refused unless ``heldout`` says the site is made to measure held-out figures."""
    conf = conf.validated()
    check_seed(conf.seed, heldout)
    out_dir = _prepare_output(Path(out_dir), overwrite)
    started = time.perf_counter()
    scene = make_scene(conf)
    layout = scene.layout

    crs = utm_crs_for(conf.center_lat_deg, conf.center_lon_deg)
    to_grid = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    to_lonlat = pyproj.Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
    e0, n0 = (round(v) for v in to_grid.transform(conf.center_lon_deg, conf.center_lat_deg))
    he = conf.half_extent_m

    ortho = render_ortho(scene, conf.ortho, conf.gsd_m, np.random.default_rng([conf.seed, 20]))
    ortho_path = write_geotiff(out_dir / "maxar" / f"{conf.ortho_date}-synthetic.tif", ortho, crs=crs,
                               top_left_xy=(e0 - he, n0 + he), pixel_size=conf.gsd_m)  # fmt: skip
    del ortho
    ortho_s = time.perf_counter() - started

    devices = draw_devices(conf)
    renderer = Renderer(scene, GROUND_SUN)
    samples = sample_cameras(conf, layout)
    images: dict[str, dict] = {}
    render_s = 0.0
    for i, cam in enumerate(tqdm(samples, desc=f"synth {conf.scenario}", unit="img", leave=False, disable=None)):
        device = devices[cam.device]
        t0 = time.perf_counter()
        result = renderer.render(device.camera, cam.cam_from_grid, cam.center)
        render_s += time.perf_counter() - t0
        rng = np.random.default_rng([conf.seed, 30, i])
        rgb = np.clip(result.rgb + rng.normal(0.0, conf.sensor_noise_sigma, result.rgb.shape), 0, 255)
        rgb = rgb.round().astype(np.uint8)
        if cam.degradation is not None:
            rgb = degrade(rgb, cam.degradation, rng)
        (out_dir / "ground").mkdir(exist_ok=True)
        taken = (
            f"{conf.capture_date.replace('-', ':')} {10 + 2 * i // 3600:02d}:{2 * i // 60 % 60:02d}:{2 * i % 60:02d}"
        )
        lon, lat = to_lonlat.transform(e0 + cam.center[0], n0 + cam.center[1])
        exif = {"exif": device.exif(taken)} if cam.exif else {}
        if cam.gps_offset_m is not None:
            gps_lon, gps_lat = to_lonlat.transform(e0 + cam.center[0] + cam.gps_offset_m[0],
                                                   n0 + cam.center[1] + cam.gps_offset_m[1])  # fmt: skip
            fix = GpsFix(gps_lat, gps_lon, conf.ground_alt_m + cam.center[2], dop=conf.gps_sigma_m)
            exif["exif"].get_ifd(TAG_GPS_IFD).update(gps_ifd(fix))
        Image.fromarray(rgb).save(out_dir / "ground" / f"{cam.stem}.jpg", "JPEG", quality=conf.jpeg_quality, **exif)

        gamma_deg = meridian_convergence_deg(crs, lat, lon)
        # grid_from_enu turns counter-clockwise by gamma: a true azimuth a has grid azimuth a - gamma.
        cam_from_enu = cam.cam_from_grid @ rot_z_deg(gamma_deg)
        extra = {"site": out_dir.resolve().name, "source": f"cam{cam.device + 1:02d}", "collection": conf.capture_date,
                 "timestamp": 1741946400.0 + 2.0 * i, "calibration": "synthetic", "geolocation": "synthetic",
                 "type": "ground", "exterior": True, "interior": False}  # fmt: skip
        meta = WrivaMetadata(
            fname=f"{cam.stem}.jpg",
            extrinsics=WrivaExtrinsics.from_cam_from_enu(lat, lon, conf.ground_alt_m + cam.center[2], cam_from_enu),
            intrinsics=device.camera.intrinsics,
            extra=extra,
        )
        write_metadata(out_dir / "reference" / f"{cam.stem}.json", meta)
        images[cam.stem] = {
            "device": cam.device,
            "exif": cam.exif,
            "gps_offset_grid_m": None if cam.gps_offset_m is None else [float(v) for v in cam.gps_offset_m],
            "gps_outlier": cam.gps_outlier,
            "zone": cam.zone,
            "loop": cam.loop,
            "center_grid_m": [float(v) for v in cam.center],
            "heading_grid_deg": cam.heading_grid_deg,
            "heading_true_deg": float((cam.heading_grid_deg + gamma_deg + 180.0) % 360.0 - 180.0),
            "pitch_deg": cam.pitch_deg,
            "roll_deg": cam.roll_deg,
            "visible_buildings": result.visible_buildings,
            "visible_faces": [list(f) for f in result.visible_faces],
            "degradation": cam.degradation,
        }

    zones = sorted({loop.zone for loop in layout.loops})
    site = {
        "generator": "satsfm.synthetic",
        "version": SITE_JSON_VERSION,
        "scenario": conf.scenario,
        "seed": conf.seed,
        "config": conf.to_dict(),
        "crs": f"EPSG:{crs.to_epsg()}",
        "origin_grid_m": [e0, n0],
        "frame": "local grid: x = E - E0, y = N - N0 (UTM metres), z up from the ground",
        "ground_alt_m": conf.ground_alt_m,
        "ortho": {"path": str(ortho_path.relative_to(out_dir)), "gsd_m": conf.gsd_m, "half_extent_m": he},
        "suns": {"ground": vars(GROUND_SUN), "ortho": vars(conf.ortho.sun)},
        "devices": [d.to_dict() for d in devices],
        "layout": layout.to_dict(),
        "doppelganger_groups": layout.doppelganger_groups,
        "zones": {
            str(z): {
                "buildings": [b.id for b in layout.buildings if b.zone == z],
                "images": [s for s, im in images.items() if im["zone"] == z],
            }
            for z in zones
        },
        "images": images,
    }
    write_json(out_dir / "site.json", site)
    total_s = time.perf_counter() - started
    log.info(
        "synth %s: %d images (%.2f s render each), ortho %dx%d px, %d buildings, %.1f s in all (ortho %.1f s) -> %s",
        conf.scenario, len(samples), render_s / max(1, len(samples)),
        int(2 * he / conf.gsd_m), int(2 * he / conf.gsd_m), len(layout.buildings), total_s, ortho_s, out_dir,
    )  # fmt: skip
    return out_dir
