"""The one GPS <-> ENU conversion."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pymap3d
import pytest

from stability_nav.errors import RecordingError
from stability_nav.geo import enu_to_geodetic, geodetic_to_enu, gps_to_enu, parse_origin
from stability_nav.recording import GpsStream

ORIGIN = {"lat_deg": 33.2098, "lon_deg": -87.5692, "alt_m": 70.0}


def _gps(enu: np.ndarray) -> GpsStream:
    lat, lon, alt = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], enu[:, 2], *ORIGIN.values())
    return GpsStream(t_ns=np.arange(len(enu), dtype=np.int64), lat_deg=lat, lon_deg=lon, alt_m=alt)


def test_fixes_come_back_in_the_world_frame_around_the_origin():
    enu = np.array([[0.0, 0.0, 0.0], [10.0, -5.0, 0.3], [120.0, 40.0, -2.0]])
    gps = _gps(enu)
    np.testing.assert_allclose(gps_to_enu(gps, ORIGIN), enu, atol=1e-6)
    np.testing.assert_allclose(gps_to_enu(gps, SimpleNamespace(**ORIGIN)), enu, atol=1e-6)  # a record works too
    np.testing.assert_allclose(gps_to_enu(_gps(enu + [5.0, 5.0, 0.0])), enu, atol=1e-3)  # default: first fix


def test_round_trip_and_shapes():
    enu = np.array([[3.0, 4.0, 0.5], [-7.0, 2.0, 1.0]])
    lat, lon, alt = enu_to_geodetic(enu, parse_origin(ORIGIN))
    assert lat.shape == (2,)
    np.testing.assert_allclose(geodetic_to_enu(lat, lon, alt, parse_origin(ORIGIN)), enu, atol=1e-6)
    lat1, _, _ = enu_to_geodetic(enu[0], parse_origin(ORIGIN))
    assert lat1.shape == () and float(lat1) == pytest.approx(lat[0])


def test_altitude_defaults_to_zero_and_a_malformed_origin_is_named():
    assert parse_origin({"lat_deg": "1.5", "lon_deg": 2}) == (1.5, 2.0, 0.0)
    for bad in ({"lat_deg": 1.0}, {"lat_deg": "north", "lon_deg": 2.0}, SimpleNamespace(lat_deg=1.0), None):
        with pytest.raises(RecordingError, match=r"metadata\['geodetic_origin'\] .* is malformed; it needs numeric"):
            parse_origin(bad)
