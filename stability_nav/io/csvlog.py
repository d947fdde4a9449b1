"""BorealTC-style CSV logs: one run is a pair ``imu_NN.csv`` + ``pro_NN.csv`` in one folder.

* ``imu_NN.csv``: ``time,wx,wy,wz,ax,ay,az`` (s, rad/s, m/s^2; gravity included, on +z) -> ``ImuStream``.
* ``pro_NN.csv``: ``time,curL,curR,velL,velR`` (s, A, m/s) -> ``VelocityStream`` with forward speed
  ``vx = (velL + velR) / 2`` and ``vy = 0`` (a skid-steer robot does not move sideways on its wheels).

Both files count ``time`` in seconds from the same origin; stamps are ``round(time * 1e9)`` ns.

Pointing at a run: pass the ``imu_NN.csv`` file (its ``pro_NN.csv`` beside it is paired when present),
the ``pro_NN.csv`` file (its ``imu_NN.csv`` must be beside it), or a folder holding exactly one
``imu_NN.csv``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from stability_nav.errors import RecordingError
from stability_nav.io.validate import one_line, stamps_from_seconds
from stability_nav.recording import ImuStream, Recording, VelocityStream

IMU_COLUMNS: tuple[str, ...] = ("time", "wx", "wy", "wz", "ax", "ay", "az")
PRO_COLUMNS: tuple[str, ...] = ("time", "curL", "curR", "velL", "velR")

_RUN_FILE = re.compile(r"^(imu|pro)_(\w+)\.csv$")


def is_csv_run(path: Path) -> bool:
    """Whether ``path`` names a CSV run (an ``imu_NN.csv`` / ``pro_NN.csv`` file or a folder with one)."""
    if path.is_dir():
        return any(path.glob("imu_*.csv"))
    return bool(_RUN_FILE.match(path.name))


def csv_run_files(path: str | Path) -> tuple[Path, Path | None]:
    """Resolve a CSV run to ``(imu_csv, pro_csv or None)`` (see the module docstring).

    Raises:
        RecordingError: A folder with no or several runs, a name that is no run file, or a pro file alone.
    """
    path = Path(path)
    if path.is_dir():
        runs = sorted(path.glob("imu_*.csv"))
        if len(runs) != 1:
            names = [p.name for p in runs] or "none"
            raise RecordingError(
                f"{str(path)!r} holds {len(runs)} IMU logs ({names}); pass one imu_NN.csv file instead of the folder"
            )
        path = runs[0]
    match = _RUN_FILE.match(path.name)
    if not match:
        raise RecordingError(f"{str(path)!r} is not a CSV run; name the imu_NN.csv (or pro_NN.csv) file of the run")
    imu, pro = path.with_name(f"imu_{match[2]}.csv"), path.with_name(f"pro_{match[2]}.csv")
    if not imu.is_file():
        raise RecordingError(f"{str(path)!r} has no IMU log beside it: expected {str(imu)!r}")
    return imu, pro if pro.is_file() else None


def load_columns(path: Path, columns: tuple[str, ...]) -> np.ndarray:
    """Load a numeric CSV whose header is exactly ``columns``.

    Returns:
        (N, len(columns)) float64.

    Raises:
        RecordingError: Unreadable file, other header, or a non-numeric or missing value (with its row).
    """
    try:
        header, _, body = path.read_text().partition("\n")
    except (OSError, UnicodeDecodeError) as err:
        raise RecordingError(f"{str(path)!r} cannot be read as a CSV log ({one_line(err)})") from err
    names = tuple(c.strip() for c in header.split(","))
    if names != columns:
        raise RecordingError(f"{str(path)!r} has columns {','.join(names)!r}, expected {','.join(columns)!r}")
    if not body.strip():
        raise RecordingError(f"{str(path)!r} has a header but no rows; the log is empty")
    try:
        return np.loadtxt(body.splitlines(), delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise RecordingError(f"{str(path)!r} cannot be read as a CSV log ({one_line(err)})") from err


def read_csv_run(path: str | Path) -> Recording:
    """Read a BorealTC-style run into a :class:`Recording` with ``imu`` and (when paired) ``velocity``.

    Args:
        path: The run's ``imu_NN.csv``, its ``pro_NN.csv``, or a folder with one run.

    Returns:
        Raw streams (IMU in the log's own frame, not yet validated); ``source`` is the IMU file.

    Raises:
        RecordingError: See :func:`csv_run_files` and :func:`load_columns`.
    """
    imu_path, pro_path = csv_run_files(path)
    a = load_columns(imu_path, IMU_COLUMNS)
    imu = ImuStream(t_ns=stamps_from_seconds("imu", a[:, 0], source=str(imu_path)), gyro=a[:, 1:4], accel=a[:, 4:7])
    velocity = None
    if pro_path is not None:
        p = load_columns(pro_path, PRO_COLUMNS)
        vx = 0.5 * (p[:, 3] + p[:, 4])
        t_ns = stamps_from_seconds("velocity", p[:, 0], source=str(pro_path))
        velocity = VelocityStream(t_ns=t_ns, v_body=np.column_stack([vx, np.zeros_like(vx)]))
    return Recording(source=str(imu_path), imu=imu, velocity=velocity)
