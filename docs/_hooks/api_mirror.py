"""MkDocs hook: a symlink tree of the package as it is imported, for mkdocstrings' static analysis.

The source folders do not nest like the import names (``envs/`` is ``stability_nav.envs``; see
``[tool.setuptools.package-dir]`` in ``pyproject.toml``), so griffe, which reads files, cannot find
``stability_nav.envs`` under the repository root. This hook builds ``build/api_mirror/stability_nav/``, whose
entries link to the real files and folders, with each mapped sub-package linked in at its import name.
``mkdocs.yml`` points the Python handler's ``paths`` at ``build/api_mirror``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import tomllib
from mkdocs.plugins import event_priority

ROOT = Path(__file__).resolve().parents[2]
MIRROR = ROOT / "build" / "api_mirror"


def build_mirror(root: Path = ROOT, mirror: Path = MIRROR) -> Path:
    """(Re)create the mirror from the package-dir mapping; return the folder to give griffe as a search path."""
    mapping = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    if mirror.exists():
        shutil.rmtree(mirror)
    for name, folder in sorted(mapping.items(), key=lambda item: item[0].count(".")):
        target = mirror.joinpath(*name.split("."))
        target.mkdir(parents=True, exist_ok=True)
        for entry in (root / folder).iterdir():
            if entry.name == "__pycache__" or (target / entry.name).exists():
                continue
            (target / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    return mirror


@event_priority(100)  # before mkdocstrings' on_config, which drops search paths that do not exist
def on_config(config):
    build_mirror()
    return config
