"""Trial metadata stored beside a simulated trial's bag (``<bag dir>/trial.json``).

Schema (``schema_version`` 1), all lengths in m, angles in deg:

```
{"schema_version": 1, "package_version": "0.1.0", "trial_id": "dirt_1.0_r000",
 "terrain": {TerrainSpec fields}, "speed_mps": 1.0, "seed": 0, "run": 0,
 "marker": {"position_m": [x, y, z], "normal": [nx, ny, nz], "size_m": 1.0,
            "dictionary": "DICT_6X6_250", "id": 23},
 "robot": {RobotParams fields}, "start_pose": {"position_m": [...], "yaw_deg": 0.0},
 "geodetic_origin": {"lat_deg": ..., "lon_deg": ..., "alt_m": ...}, "world_frame": "ENU",
 "camera": {"width": 640, "height": 480, "K": [[...]], "rate_hz": 60.0},
 "rates_hz": {"imu": 200.0, "gps": 10.0, "odom": 50.0, "camera": 60.0},
 "topics": {Topics fields}, "schedule": {"idle_s": ..., "drive_start_s": ..., "drive_end_s": ...}}
```
The world frame is ENU with its origin at ``geodetic_origin``; ``/odom`` poses are in that frame.
"""

from __future__ import annotations

import json
from pathlib import Path

from stability_nav.errors import RecordingError

TRIAL_META_FILE = "trial.json"
TRIAL_META_SCHEMA = 1


def write_trial_meta(bag_dir: str | Path, meta: dict) -> Path:
    """Write ``meta`` as ``bag_dir/trial.json`` and return its path."""
    path = Path(bag_dir) / TRIAL_META_FILE
    path.write_text(json.dumps({"schema_version": TRIAL_META_SCHEMA, **meta}, indent=2))
    return path


def read_trial_meta(bag_dir: str | Path) -> dict:
    """Return the trial metadata of a bag folder, or ``{}`` when the folder has none (a real robot's bag)."""
    path = Path(bag_dir) / TRIAL_META_FILE
    if not path.is_file():
        return {}
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise RecordingError(f"Trial metadata {str(path)!r} is not valid JSON ({err.msg}); re-run the trial.") from err
    if meta.get("schema_version") != TRIAL_META_SCHEMA:
        raise RecordingError(
            f"Trial metadata {str(path)!r} has schema {meta.get('schema_version')!r}, expected {TRIAL_META_SCHEMA}; "
            "re-simulate with this version."
        )
    return meta
