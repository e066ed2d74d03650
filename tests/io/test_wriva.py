import json

import numpy as np
import pytest

from satsfm.errors import SatsfmError
from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll, heading_pitch_roll_from_cam_from_enu
from satsfm.geo.utm import meridian_convergence_deg, utm_crs_for
from satsfm.io.wriva import (
    WrivaExtrinsics,
    WrivaIntrinsics,
    WrivaMetadata,
    metadata_from_dict,
    read_metadata,
    write_metadata,
)

EXAMPLE = {
    "version": "4.2.0",
    "fname": "siteA01-camA012-2023-05-01-19-40-02-000001.jpg",
    "site": "siteA01",
    "source": "camA012",
    "timestamp": 1682970002.0,
    "extrinsics": {"lat": 39.1623696, "lon": -76.8923970, "alt": 52.3, "omega": 88.0, "phi": -35.0, "kappa": 1.5},
    "intrinsics": {
        "fx": 3000.0, "fy": 3000.0, "cx": 2015.5, "cy": 1511.5, "k1": 0.01, "k2": -0.02, "k3": 0.0,
        "p1": 0.0003, "p2": 0.0, "rows": 3024, "columns": 4032,
    },
    "projection": "perspective",
    "calibration": "pix4d",
    "geolocation": "rtk",
    "type": "ground",
    "masks": {},
}  # fmt: skip


class TestParse:
    def test_full_v42_example(self, tmp_path):
        path = tmp_path / "m.json"
        path.write_text(json.dumps(EXAMPLE))
        meta = read_metadata(path)
        assert meta.fname == EXAMPLE["fname"]
        assert meta.extrinsics == WrivaExtrinsics(39.1623696, -76.8923970, 52.3, 88.0, -35.0, 1.5)
        assert meta.intrinsics.width == 4032 and meta.intrinsics.height == 3024
        assert meta.intrinsics.camera_matrix[0, 2] == 2015.5
        np.testing.assert_allclose(meta.intrinsics.opencv_distortion(), [0.01, -0.02, 0.0003, 0.0, 0.0])
        np.testing.assert_allclose(meta.intrinsics.opencv_distortion(-1.0)[2], -0.0003)
        assert meta.extra["calibration"] == "pix4d"
        heading, pitch, _ = heading_pitch_roll_from_cam_from_enu(meta.extrinsics.cam_from_enu())
        assert heading == pytest.approx(35.0, abs=0.1) and pitch == pytest.approx(-1.6, abs=0.1)

    def test_missing_keys_are_tolerated(self):
        meta = metadata_from_dict({"extrinsics": {"lat": 1.0, "lon": 2.0}})
        assert meta.extrinsics == WrivaExtrinsics(1.0, 2.0)
        assert not meta.extrinsics.has_orientation
        assert meta.intrinsics is None and meta.fname is None and meta.projection == "perspective"
        meta = metadata_from_dict({"intrinsics": {"fx": 500, "rows": 480, "columns": 640}})
        assert meta.extrinsics is None
        assert meta.intrinsics == WrivaIntrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
        assert metadata_from_dict({"intrinsics": {"fx": 500}}).intrinsics is None  # no principal point known

    @pytest.mark.parametrize(
        "data",
        [
            {"metadata": {"latitude": 1.0, "longitude": 2.0}},
            {"Lat": 1.0, "Lon": 2.0},
            {"LAT": "1.0", "LON": "2.0"},
            {"extrinsics": {"lat": 1.0, "lon": 2.0, "alt": None}},
        ],
    )
    def test_alternate_lat_lon_keys(self, data):
        ext = metadata_from_dict(data).extrinsics
        assert (ext.lat_deg, ext.lon_deg) == (1.0, 2.0)

    def test_malformed(self, tmp_path):
        path = tmp_path / "bad.json"
        path.write_text('{"extrinsics": {"lat": 1.0,')
        with pytest.raises(SatsfmError, match=r"malformed JSON in .*bad.json"):
            read_metadata(path)
        path.write_text("[1, 2]")
        with pytest.raises(SatsfmError, match="expected an object"):
            read_metadata(path)
        path.write_text('{"extrinsics": {"lat": "north", "lon": 2.0}}')
        with pytest.raises(SatsfmError, match="lat: expected a number"):
            read_metadata(path)
        path.write_text('{"extrinsics": {"lat": 100.0, "lon": 2.0}}')
        with pytest.raises(SatsfmError, match="out of range"):
            read_metadata(path)
        with pytest.raises(SatsfmError, match="not found"):
            read_metadata(tmp_path / "missing.json")


def test_write_read_round_trip(tmp_path):
    R = cam_from_enu_from_heading_pitch_roll(-120.0, 5.0, 2.0)
    meta = WrivaMetadata(
        fname="a.jpg",
        extrinsics=WrivaExtrinsics.from_cam_from_enu(39.1, -76.9, 12.5, R),
        intrinsics=WrivaIntrinsics(fx=500.0, fy=501.0, cx=320.0, cy=240.0, width=640, height=480, k1=0.1),
        extra={"site": "s", "type": "ground"},
    )
    path = write_metadata(tmp_path / "a.json", meta)
    data = json.loads(path.read_text())
    assert data["version"] == "4.2.0" and data["intrinsics"]["columns"] == 640 and data["site"] == "s"
    back = read_metadata(path)
    assert back == meta and back.extra["type"] == "ground"
    np.testing.assert_allclose(back.extrinsics.cam_from_enu(), R, atol=1e-12)


def test_utm_grid_opk_frame_shifts_heading_by_the_convergence():
    lat, lon = 39.1623696, -76.8923970
    ext = WrivaExtrinsics.from_cam_from_enu(lat, lon, 0.0, cam_from_enu_from_heading_pitch_roll(35.0, -3.0, 0.0))
    gamma = meridian_convergence_deg(utm_crs_for(lat, lon), lat, lon)
    heading_enu, pitch_enu, _ = heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu("enu"))
    heading_utm, pitch_utm, _ = heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu("utm"))
    assert heading_enu == pytest.approx(35.0)
    assert heading_utm == pytest.approx(35.0 + gamma, abs=1e-9)  # OPK read as a grid azimuth
    assert pitch_utm == pytest.approx(pitch_enu, abs=1e-9)
