"""WGS-84 fixes and the local ENU world frame: the one GPS <-> ENU conversion (via ``pymap3d``).

A recording's world frame is East-North-Up (m) around ``metadata["geodetic_origin"]``
(``{"lat_deg", "lon_deg", "alt_m"}``, or a record with those attributes); the simulator turns true ENU
positions into fixes with :func:`enu_to_geodetic`, and the labeller and the GPS velocity turn fixes back
with :func:`gps_to_enu`. ``pymap3d`` is imported on first use (it is not needed to import the package).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from stability_nav.errors import RecordingError
from stability_nav.recording import GpsStream

#: ``(lat_deg, lon_deg, alt_m)`` of an ENU frame's origin (deg, deg, m above the WGS-84 ellipsoid).
Origin = tuple[float, float, float]


def parse_origin(origin: Mapping[str, Any] | Any, where: str = "metadata['geodetic_origin']") -> Origin:
    """``(lat_deg, lon_deg, alt_m)`` from a mapping or a record with those attributes (``alt_m`` default 0).

    Raises:
        RecordingError: A missing or non-numeric latitude or longitude (or altitude), naming ``where``.
    """
    get = origin.get if isinstance(origin, Mapping) else lambda k, *d: getattr(origin, k, *d)
    try:
        lat, lon, alt = float(get("lat_deg")), float(get("lon_deg")), float(get("alt_m", 0.0))
    except (AttributeError, KeyError, TypeError, ValueError) as err:
        raise RecordingError(
            f"{where} {origin!r} is malformed; it needs numeric 'lat_deg', 'lon_deg', 'alt_m'."
        ) from err
    return lat, lon, alt


def geodetic_to_enu(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray, origin: Origin) -> np.ndarray:
    """WGS-84 points -> local ENU.

    Args:
        lat_deg, lon_deg: (K,) latitude / longitude (deg).
        alt_m: (K,) altitude above the ellipsoid (m).
        origin: ``(lat_deg, lon_deg, alt_m)`` of the ENU origin.

    Returns:
        (K, 3) float64 east, north, up (m).
    """
    import pymap3d

    e, n, u = pymap3d.geodetic2enu(
        np.asarray(lat_deg, np.float64), np.asarray(lon_deg, np.float64), np.asarray(alt_m, np.float64), *origin
    )
    return np.column_stack([np.atleast_1d(e), np.atleast_1d(n), np.atleast_1d(u)])


def enu_to_geodetic(enu_m: np.ndarray, origin: Origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local ENU -> WGS-84.

    Args:
        enu_m: (..., 3) east, north, up (m).
        origin: ``(lat_deg, lon_deg, alt_m)`` of the ENU origin.

    Returns:
        ``(lat_deg, lon_deg, alt_m)``, each of shape ``enu_m.shape[:-1]``.
    """
    import pymap3d

    enu = np.asarray(enu_m, np.float64)
    lat, lon, alt = pymap3d.enu2geodetic(enu[..., 0], enu[..., 1], enu[..., 2], *origin)
    return np.asarray(lat), np.asarray(lon), np.asarray(alt)


def gps_to_enu(gps: GpsStream, origin: Mapping[str, Any] | Any | None = None) -> np.ndarray:
    """A recording's fixes in its ENU world frame.

    Args:
        gps: The fixes (K >= 1).
        origin: The frame's geodetic origin (see :func:`parse_origin`); None puts it at the first fix.

    Returns:
        (K, 3) float64 east, north, up (m).

    Raises:
        RecordingError: A malformed ``origin``.
    """
    if origin is None:
        o: Origin = (float(gps.lat_deg[0]), float(gps.lon_deg[0]), float(gps.alt_m[0]))
    else:
        o = parse_origin(origin)
    return geodetic_to_enu(gps.lat_deg, gps.lon_deg, gps.alt_m, o)
