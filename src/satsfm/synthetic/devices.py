"""The cameras of a synthetic collection: several devices as a real collection has, each with its EXIF.

With one device: a ``width`` x ``height`` pinhole of ``hfov_deg``, principal point at the centre, no
distortion (the generator's first collection). With more, each device draws its own: a resolution
(device 0 a landscape 4:3, device 1 a portrait, device 2 a 16:9, the rest any of ``SIZES``), a field of
view along its longer side (``SynthConfig.device_hfov_range_deg``), radial distortion (``|k1| <=
max_distortion_k1``, ``|k2| <= max_distortion_k1 / 4``) and a principal point off the centre by up to
``max_principal_offset`` of the size. Every device has a make, a model and a sensor width, and writes
EXIF as a phone does: Make, Model, Orientation 1 (pixels stored upright), DateTimeOriginal, FocalLength
(mm) and FocalLengthIn35mmFilm (the 35 mm equivalent by the diagonal, an integer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from satsfm.camera.exif import (
    FULL_FRAME_DIAGONAL_MM,
    TAG_DATETIME_ORIGINAL,
    TAG_EXIF_IFD,
    TAG_FOCAL_35MM,
    TAG_FOCAL_LENGTH,
    TAG_MAKE,
    TAG_MODEL,
    TAG_ORIENTATION,
)
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.render import Camera

SIZES = {
    "landscape": ((640, 480), (720, 540), (800, 600)),
    "portrait": ((480, 640), (540, 720)),
    "wide": ((768, 432), (800, 450)),
}
SIZE_ORDER = ("landscape", "portrait", "wide")
NAMES = (("Acme", "A1"), ("Borealis", "Phone 7"), ("Corvid", "C300"), ("Dunlin", "DX-2"), ("Egret", "E10"),
         ("Fulmar", "F5 Pro"), ("Gannet", "G2"), ("Heron", "H8"))  # fmt: skip
"""Makes and models of the devices: invented names, written as phones write theirs."""
TAG_DATETIME = 306


@dataclass(frozen=True)
class Device:
    """One camera of the collection: its intrinsics, its name, its sensor width."""

    index: int
    make: str
    model: str
    camera: Camera
    sensor_width_mm: float

    @property
    def focal_length_mm(self) -> float:
        return self.camera.fx * self.sensor_width_mm / self.camera.width

    @property
    def focal_length_35mm(self) -> int:
        """The 35 mm equivalent as EXIF holds it: by the diagonal, rounded to a whole millimetre."""
        return int(round(self.camera.fx * FULL_FRAME_DIAGONAL_MM / np.hypot(self.camera.width, self.camera.height)))

    def exif(self, datetime_original: str):
        """A ``PIL.Image.Exif`` with the device's tags and a capture time (``YYYY:MM:DD HH:MM:SS``)."""
        from PIL import Image

        exif = Image.Exif()
        exif[TAG_MAKE], exif[TAG_MODEL], exif[TAG_ORIENTATION], exif[TAG_DATETIME] = (
            self.make, self.model, 1, datetime_original)  # fmt: skip
        sub = exif.get_ifd(TAG_EXIF_IFD)
        sub[TAG_DATETIME_ORIGINAL] = datetime_original
        sub[TAG_FOCAL_LENGTH] = round(self.focal_length_mm, 2)
        sub[TAG_FOCAL_35MM] = self.focal_length_35mm
        return exif

    def to_dict(self) -> dict:
        c = self.camera
        return {"index": self.index, "make": self.make, "model": self.model, "width": c.width, "height": c.height,
                "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "k1": c.k1, "k2": c.k2,
                "sensor_width_mm": self.sensor_width_mm, "focal_length_mm": self.focal_length_mm,
                "focal_length_35mm": self.focal_length_35mm}  # fmt: skip


def draw_devices(conf: SynthConfig) -> list[Device]:
    """The collection's devices (module docstring), seeded by ``conf.seed``."""
    rng = np.random.default_rng([conf.seed, 11])
    if conf.cameras == 1:
        camera = Camera.from_hfov(conf.width, conf.height, conf.hfov_deg)
        return [Device(0, *NAMES[0], camera, 6.17)]
    devices = []
    for k in range(conf.cameras):
        kind = SIZE_ORDER[k] if k < len(SIZE_ORDER) else SIZE_ORDER[int(rng.integers(len(SIZE_ORDER)))]
        width, height = SIZES[kind][int(rng.integers(len(SIZES[kind])))]
        long_fov_deg = rng.uniform(*conf.device_hfov_range_deg)
        f = max(width, height) / 2.0 / np.tan(np.radians(long_fov_deg) / 2.0)
        offset = rng.uniform(-1, 1, 2) * conf.max_principal_offset * np.array([width, height])
        k1 = rng.uniform(-1, 1) * conf.max_distortion_k1
        k2 = rng.uniform(-1, 1) * conf.max_distortion_k1 / 4.0
        camera = Camera(width, height, float(f), float(f), float((width - 1) / 2 + offset[0]),
                        float((height - 1) / 2 + offset[1]), float(k1), float(k2))  # fmt: skip
        make, model = NAMES[k % len(NAMES)]
        devices.append(Device(k, make, model, camera, float(rng.uniform(4.8, 7.6))))
    return devices


def camera_of_image(record: dict, stem: str) -> Camera:
    """The camera an image of a synthetic site was rendered with, from its ``site.json`` record."""
    d = record["devices"][record["images"][stem]["device"]]
    return Camera(d["width"], d["height"], d["fx"], d["fy"], d["cx"], d["cy"], d["k1"], d["k2"])
