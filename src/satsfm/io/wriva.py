"""WRIVA per-image metadata JSON (schema v4.2), tolerant of missing keys.

Only the geometric fields are modelled (extrinsics, intrinsics, projection); every other top-level
key is kept in ``extra`` and written back unchanged. Conventions of the angles: :mod:`satsfm.geo.orientation`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from satsfm.errors import SatsfmError
from satsfm.geo.orientation import cam_from_enu_from_opk, opk_from_cam_from_enu, rot_z_deg
from satsfm.io.jsonfile import json_number, read_json_object, write_json

METADATA_VERSION = "4.2.0"
_LAT_LON_KEYS = (("lat", "lon"), ("latitude", "longitude"), ("Lat", "Lon"), ("LAT", "LON"))
_INTRINSIC_KEYS = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "p1", "p2", "rows", "columns")
_MODELLED_KEYS = {"fname", "extrinsics", "intrinsics", "projection"}

OpkFrame = Literal["enu", "utm"]
"""World frame of omega/phi/kappa: local ENU with true north (the default, as most WRIVA code) or UTM grid."""


@dataclass(frozen=True)
class WrivaExtrinsics:
    """Camera position (WGS84) and, when known, orientation as WRIVA omega/phi/kappa in degrees."""

    lat_deg: float
    lon_deg: float
    alt_m: float | None = None
    omega_deg: float | None = None
    phi_deg: float | None = None
    kappa_deg: float | None = None

    @property
    def has_orientation(self) -> bool:
        return None not in (self.omega_deg, self.phi_deg, self.kappa_deg)

    def cam_from_enu(self, opk_frame: OpkFrame = "enu") -> np.ndarray:
        """OpenCV ``cam_from_enu`` rotation; with ``opk_frame="utm"`` the OPK is read as UTM-grid based."""
        if self.omega_deg is None or self.phi_deg is None or self.kappa_deg is None:
            raise ValueError("these extrinsics have no omega/phi/kappa")
        cam_from_world = cam_from_enu_from_opk(self.omega_deg, self.phi_deg, self.kappa_deg)
        if opk_frame == "enu":
            return cam_from_world
        from satsfm.geo.utm import meridian_convergence_deg, utm_crs_for

        gamma_deg = meridian_convergence_deg(utm_crs_for(self.lat_deg, self.lon_deg), self.lat_deg, self.lon_deg)
        # A grid azimuth b is the true azimuth b + gamma: enu_from_grid turns clockwise by gamma.
        return cam_from_world @ rot_z_deg(gamma_deg)

    @classmethod
    def from_cam_from_enu(
        cls, lat_deg: float, lon_deg: float, alt_m: float | None, cam_from_enu: np.ndarray
    ) -> WrivaExtrinsics:
        omega, phi, kappa = opk_from_cam_from_enu(cam_from_enu)
        return cls(lat_deg, lon_deg, alt_m, omega, phi, kappa)


@dataclass(frozen=True)
class WrivaIntrinsics:
    """Pinhole intrinsics in pixels (OpenCV image coordinates, origin at the top-left) and Brown distortion."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None  # WRIVA "columns"
    height: int | None = None  # WRIVA "rows"
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def opencv_distortion(self, tangential_sign: float = 1.0) -> np.ndarray:
        """OpenCV ``[k1, k2, p1, p2, k3]``.

        The official WRIVA converters copy p1, p2 unchanged (``tangential_sign=1``); wrivalib's own
        projector equals OpenCV with p1, p2 negated (``tangential_sign=-1``).
        """
        s = float(tangential_sign)
        return np.array([self.k1, self.k2, s * self.p1, s * self.p2, self.k3])

    @property
    def camera_matrix(self) -> np.ndarray:
        """The 3x3 pinhole matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any((self.k1, self.k2, self.k3, self.p1, self.p2))

    def scaled_to(self, width: int, height: int) -> WrivaIntrinsics:
        """The same camera for an image resampled to ``width`` x ``height`` px (pixel centres kept)."""
        if self.width is None or self.height is None or (self.width, self.height) == (width, height):
            return replace(self, width=width, height=height)
        sx, sy = width / self.width, height / self.height
        return replace(self, fx=self.fx * sx, fy=self.fy * sy, cx=(self.cx + 0.5) * sx - 0.5,
                       cy=(self.cy + 0.5) * sy - 0.5, width=width, height=height)  # fmt: skip


@dataclass(frozen=True)
class WrivaMetadata:
    """The geometric part of one WRIVA metadata JSON, plus the other top-level keys verbatim."""

    fname: str | None
    extrinsics: WrivaExtrinsics | None
    intrinsics: WrivaIntrinsics | None
    projection: str = "perspective"
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False)


def _find_lat_lon(data: Mapping[str, Any]) -> tuple[Any, Any] | None:
    """lat/lon from ``extrinsics``, then ``metadata``, then the top level, under any accepted key pair."""
    for section in (data.get("extrinsics"), data.get("metadata"), data):
        if isinstance(section, Mapping):
            for lat_key, lon_key in _LAT_LON_KEYS:
                if lat_key in section and lon_key in section:
                    return section[lat_key], section[lon_key]
    return None


def intrinsics_from_dict(intr: Mapping[str, Any], where: str = "intrinsics") -> WrivaIntrinsics | None:
    """Parse a WRIVA ``intrinsics`` object (``fx`` and either ``cx, cy`` or ``columns, rows`` needed, the rest
    defaulted: ``fy = fx``, no distortion); None when ``fx`` or the principal point is missing, a
    :class:`SatsfmError` for a value that is not a number."""
    if intr.get("fx") is None:
        return None
    val = {k: json_number(intr.get(k), f"{where}.{k}") for k in _INTRINSIC_KEYS}
    width = int(val["columns"]) if val["columns"] is not None else None
    height = int(val["rows"]) if val["rows"] is not None else None
    cx = val["cx"] if val["cx"] is not None else None if width is None else width / 2.0
    cy = val["cy"] if val["cy"] is not None else None if height is None else height / 2.0
    if cx is None or cy is None:
        return None
    fx = val["fx"]
    if fx is None:
        return None
    return WrivaIntrinsics(
        fx=fx,
        fy=val["fy"] if val["fy"] is not None else fx,
        cx=cx,
        cy=cy,
        width=width,
        height=height,
        **{k: val[k] or 0.0 for k in ("k1", "k2", "k3", "p1", "p2")},
    )


def metadata_from_dict(data: Mapping[str, Any], where: str = "metadata") -> WrivaMetadata:
    """Parse a WRIVA metadata object; missing sections give ``None``, wrong types a :class:`SatsfmError`."""
    extrinsics = None
    lat_lon = _find_lat_lon(data)
    if lat_lon is not None:
        ext_section = data.get("extrinsics")
        ext: Mapping[str, Any] = ext_section if isinstance(ext_section, Mapping) else {}
        lat, lon = (json_number(v, f"{where}: {k}") for v, k in zip(lat_lon, ("lat", "lon"), strict=True))
        if lat is not None and lon is not None:
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 360.0):
                raise SatsfmError(f"{where}: lat/lon ({lat}, {lon}) out of range")
            extrinsics = WrivaExtrinsics(
                lat,
                lon,
                *(json_number(ext.get(k), f"{where}: extrinsics.{k}") for k in ("alt", "omega", "phi", "kappa")),
            )
    intr = data.get("intrinsics")
    intrinsics = intrinsics_from_dict(intr, f"{where}: intrinsics") if isinstance(intr, Mapping) else None
    fname = data.get("fname")
    extra = {k: v for k, v in data.items() if k not in _MODELLED_KEYS}
    return WrivaMetadata(
        fname=str(fname) if fname is not None else None,
        extrinsics=extrinsics,
        intrinsics=intrinsics,
        projection=str(data.get("projection") or "perspective"),
        extra=extra,
    )


def read_metadata(path: str | Path) -> WrivaMetadata:
    """Read one WRIVA metadata JSON file."""
    return metadata_from_dict(read_json_object(path), where=str(path))


def metadata_to_dict(meta: WrivaMetadata) -> dict[str, Any]:
    """A v4.2 metadata object: the modelled fields plus ``extra`` (``version`` defaults to 4.2.0)."""
    data: dict[str, Any] = {"version": METADATA_VERSION, **dict(meta.extra)}
    if meta.fname is not None:
        data["fname"] = meta.fname
    if meta.extrinsics is not None:
        e = meta.extrinsics
        ext = {
            "lat": e.lat_deg,
            "lon": e.lon_deg,
            "alt": e.alt_m,
            "omega": e.omega_deg,
            "phi": e.phi_deg,
            "kappa": e.kappa_deg,
        }
        data["extrinsics"] = {k: v for k, v in ext.items() if v is not None}
    if meta.intrinsics is not None:
        i = meta.intrinsics
        intr = {
            "fx": i.fx,
            "fy": i.fy,
            "cx": i.cx,
            "cy": i.cy,
            "k1": i.k1,
            "k2": i.k2,
            "k3": i.k3,
            "p1": i.p1,
            "p2": i.p2,
        }
        if i.height is not None:
            intr["rows"] = i.height
        if i.width is not None:
            intr["columns"] = i.width
        data["intrinsics"] = intr
    data["projection"] = meta.projection
    return data


def write_metadata(path: str | Path, meta: WrivaMetadata) -> Path:
    """Write one WRIVA v4.2 metadata JSON file."""
    return write_json(path, metadata_to_dict(meta))
