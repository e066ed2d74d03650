"""Camera orientations in a local ENU frame: WRIVA omega/phi/kappa and heading/pitch/roll.

Conventions (also in docs/conventions.md):

- ``cam_from_enu`` is a 3x3 rotation taking ENU vectors to COLMAP/OpenCV camera axes
  (x right, y down, z forward along the optical axis).
- WRIVA omega/phi/kappa (degrees): ``M = Rx(omega) Ry(phi) Rz(kappa)`` maps photogrammetric camera
  axes (x right, y up, z backward) into ENU, so ``cam_from_enu = diag(1, -1, -1) M^T``.
  A level camera facing compass azimuth A has ``(omega, phi, kappa) = (90, -A, 0)``.
- Heading: azimuth of the optical axis, degrees clockwise from true north, in [-180, 180).
  Pitch: elevation of the optical axis, degrees, positive up (nadir = -90).
  Roll: rotation about the optical axis, degrees, positive when the image's right side goes down
  (the camera turns clockwise as seen from behind it).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from satsfm.geo.angles import wrap_deg

_FLIP_YZ = np.diag([1.0, -1.0, -1.0])  # photogrammetric (x right, y up, z back) <-> OpenCV camera axes


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_z_deg(angle_deg: float) -> np.ndarray:
    """Rotation about the up axis, counter-clockwise (east towards north) by ``angle_deg``."""
    return _rz(np.radians(angle_deg))


def enu_from_photo_from_opk(omega_deg: float, phi_deg: float, kappa_deg: float) -> np.ndarray:
    """WRIVA's ``M = Rx(omega) Ry(phi) Rz(kappa)``: photogrammetric camera axes to ENU."""
    return _rx(np.radians(omega_deg)) @ _ry(np.radians(phi_deg)) @ _rz(np.radians(kappa_deg))


def cam_from_enu_from_opk(omega_deg: float, phi_deg: float, kappa_deg: float) -> np.ndarray:
    """OpenCV ``cam_from_enu`` rotation from WRIVA omega/phi/kappa in degrees."""
    return _FLIP_YZ @ enu_from_photo_from_opk(omega_deg, phi_deg, kappa_deg).T


def opk_from_cam_from_enu(cam_from_enu: ArrayLike) -> tuple[float, float, float]:
    """WRIVA ``(omega_deg, phi_deg, kappa_deg)`` of an OpenCV ``cam_from_enu`` rotation.

    Closed form of ``M = Rx Ry Rz``: ``omega = atan2(-M12, M22)``, ``phi = asin(M02)``,
    ``kappa = atan2(-M01, M00)``; phi lies in [-90, 90]. At phi = +-90 (a level camera facing due
    east or west) omega and kappa are coupled and the decomposition puts the whole turn into omega.
    """
    R = np.asarray(cam_from_enu, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"expected a 3x3 rotation, got shape {R.shape}")
    M = R.T @ _FLIP_YZ
    phi = np.arcsin(np.clip(M[0, 2], -1.0, 1.0))
    if abs(M[0, 2]) < 1.0 - 1e-12:
        omega = np.arctan2(-M[1, 2], M[2, 2])
        kappa = np.arctan2(-M[0, 1], M[0, 0])
    else:  # gimbal lock: M = Rx(omega) Ry(+-90) Rz(kappa) only fixes omega +- kappa
        omega = np.arctan2(M[2, 1], M[1, 1])
        kappa = 0.0
    return float(np.degrees(omega)), float(np.degrees(phi)), float(np.degrees(kappa))


def cam_from_enu_from_heading_pitch_roll(heading_deg: float, pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """OpenCV ``cam_from_enu`` of a camera with the given heading, pitch and roll (module docstring)."""
    h, p, r = np.radians([heading_deg, pitch_deg, roll_deg])
    forward = np.array([np.sin(h) * np.cos(p), np.cos(h) * np.cos(p), np.sin(p)])
    right_level = np.array([np.cos(h), -np.sin(h), 0.0])
    up_level = np.cross(right_level, forward)
    right = np.cos(r) * right_level - np.sin(r) * up_level
    up = np.sin(r) * right_level + np.cos(r) * up_level
    enu_from_cam = np.stack([right, -up, forward], axis=1)
    return enu_from_cam.T


def heading_pitch_roll_from_cam_from_enu(cam_from_enu: ArrayLike) -> tuple[float, float, float]:
    """Heading, pitch and roll in degrees (module docstring) of an OpenCV ``cam_from_enu`` rotation.

    Heading and roll are undefined for a camera looking straight up or down; there heading is taken
    from the image's up direction and roll is 0.
    """
    R = np.asarray(cam_from_enu, dtype=float)
    forward, down = R[2], R[1]
    horizontal = np.hypot(forward[0], forward[1])
    pitch = np.arctan2(forward[2], horizontal)
    if horizontal > 1e-9:
        heading = np.arctan2(forward[0], forward[1])
        right_level = np.array([np.cos(heading), -np.sin(heading), 0.0])
        up_level = np.cross(right_level, forward)
        up = -down
        roll = np.arctan2(np.dot(up, right_level), np.dot(up, up_level))
    else:
        heading_dir = down * np.sign(forward[2])  # image up when looking down, image down when up
        heading = np.arctan2(heading_dir[0], heading_dir[1])
        roll = 0.0
    return float(wrap_deg(np.degrees(heading))), float(np.degrees(pitch)), float(np.degrees(roll))


def rotation_onto_z(up: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit ``up`` onto +z (Rodrigues)."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(up, z)
    s, c = np.linalg.norm(axis), float(up @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def pitch_roll_from_up(up_cam: ArrayLike) -> tuple[float, float]:
    """Pitch and roll in degrees of a camera that sees the world's up as ``up_cam`` (camera axes)."""
    up = np.asarray(up_cam, dtype=float)
    _, pitch, roll = heading_pitch_roll_from_cam_from_enu(rotation_onto_z(up / np.linalg.norm(up)).T)
    return pitch, roll
