"""Which software made a result: installed versions, how they differ from a pinned constraints file, and the
records that let a step reuse its result.

The repository's ``constraints.txt`` holds the exact versions its committed results were made with; MuJoCo
releases change the simulation bit for bit, so the experiments print :func:`pin_mismatches` before they start
and keep :func:`software_versions` in their ``results.json``.

    software_versions()["mujoco"]        # e.g. '4.1.0'
    pin_mismatches("constraints.txt")     # [] when the installed versions are the pinned ones

A step that takes long (pretraining, fine-tuning a fold) keeps a *record* beside its result: a JSON file
``{"key": key, **fields}`` whose key holds everything the result depends on (its settings, the content digests of
its inputs, the versions of the libraries that compute it). :func:`read_record` gives the record back only while
the result exists and the key is the very same, so a result is reused exactly when the step would compute it
again from the same inputs; anything else (no record, an unreadable one, another key) runs the step again.

    rec = read_record(record_path(ckpt), key, [ckpt])     # None: train, then write_record(record_path(ckpt), key, ...)
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import re
from collections.abc import Sequence
from pathlib import Path

from stability_nav.errors import ConfigError
from stability_nav.io.atomic import atomic_path
from stability_nav.io.jsonio import json_default

#: Distributions whose versions decide the numbers of a result (physics, detector, learning, numerics).
RESULT_PACKAGES: tuple[str, ...] = (
    "stability-nav",
    "mujoco",
    "opencv-python-headless",
    "torch",
    "numpy",
    "scipy",
    "scikit-learn",
    "stable-baselines3",
    "gymnasium",
    "ompl",
    "onnxruntime",
)

_PIN = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*==\s*([^\s;#]+)")


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def installed_version(name: str) -> str | None:
    """The installed version of distribution ``name`` (without a local label such as ``+cpu``), or None."""
    try:
        return importlib.metadata.version(name).split("+", 1)[0]
    except importlib.metadata.PackageNotFoundError:
        return None


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes, read in 1 MiB blocks (checkpoints, datasets)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def software_versions(packages: Sequence[str] = RESULT_PACKAGES) -> dict[str, str | None]:
    """``{distribution: installed version or None}`` for ``packages``, plus ``"python"``."""
    return {"python": platform.python_version(), **{p: installed_version(p) for p in packages}}


def default_world_text() -> str:
    """How the package's default simulated world renders and paves, for the first line of a results page, e.g.
    ``"default (16.7 ms exposure, potholed pavement)"``: the label camera's exposure
    (:data:`stability_nav.robot.LABEL_CAMERA_EXPOSURE_S`) and whether the built-in pavement has potholes."""
    from stability_nav.robot import LABEL_CAMERA_EXPOSURE_S
    from stability_nav.terrain import TERRAIN_CLASSES

    pits = TERRAIN_CLASSES["pavement"].potholes.density_per_m2 > 0
    exposure = f"{LABEL_CAMERA_EXPOSURE_S * 1e3:.1f} ms exposure" if LABEL_CAMERA_EXPOSURE_S else "sharp frames"
    return f"default ({exposure}, {'potholed' if pits else 'plain'} pavement)"


def read_pins(path: str | Path) -> dict[str, str]:
    """``{canonical name: version}`` of the ``name==version`` lines of a pip constraints file.

    Raises:
        ConfigError: The file does not exist or cannot be read.
    """
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ConfigError(f"Cannot read constraints file {str(path)!r}: {err.strerror or err}.") from None
    pins = {}
    for line in text.splitlines():
        m = _PIN.match(line)
        if m:
            pins[_canonical(m.group(1))] = m.group(2)
    return pins


def pin_mismatches(path: str | Path, packages: Sequence[str] = RESULT_PACKAGES) -> list[str]:
    """One line per package of ``packages`` that ``path`` pins to another version than the installed one.

    Returns:
        e.g. ``["mujoco 4.2.0 is installed, constraints.txt pins 4.1.0"]``; empty when all match (packages the
        file does not pin, or that are not installed, are not compared).
    """
    pins = read_pins(path)
    lines = []
    for name in packages:
        pinned, have = pins.get(_canonical(name)), installed_version(name)
        if pinned is not None and have is not None and have != pinned.split("+", 1)[0]:
            lines.append(f"{name} {have} is installed, {Path(path).name} pins {pinned}")
    return lines


def pin_warning(path: str | Path) -> str | None:
    """A one-line warning for an experiment's log when the installed versions are not ``path``'s, else None."""
    lines = pin_mismatches(path) if Path(path).is_file() else []
    if not lines:
        return None
    return (
        f"warning: {'; '.join(lines)}: the results will differ from the committed ones; "
        f"reproduce them in an environment made with `pip install -c {Path(path).name} -e .` (`make install`)."
    )


def record_path(result: str | Path) -> Path:
    """Where the record of ``result`` lives by default: ``<result>.key.json`` beside it."""
    result = Path(result)
    return result.with_name(result.name + ".key.json")


def read_record(record: str | Path, key: dict, results: Sequence[str | Path] = ()) -> dict | None:
    """The record in ``record`` (written by :func:`write_record`) when its key equals ``key`` and every file of
    ``results`` exists; None otherwise (no record, an unreadable one, another key, a result gone), so the step runs
    again.
    """
    if not all(Path(r).is_file() for r in results):
        return None
    try:
        rec = json.loads(Path(record).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("key") == key else None


def write_record(record: str | Path, key: dict, **fields: object) -> Path:
    """Write ``{"key": key, **fields}`` to ``record`` atomically (JSON; numpy values and Paths converted).

    Returns:
        The written path.
    """
    with atomic_path(record) as tmp:
        tmp.write_text(json.dumps({"key": key, **fields}, indent=1, default=json_default) + "\n")
    return Path(record)
