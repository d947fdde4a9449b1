"""Run import-linter on the package as it installs.

The sources of ``stability_nav.envs``, ``.planners``, ``.rl`` and ``.estimator`` live in top-level folders
(``[tool.setuptools.package-dir]`` in ``pyproject.toml``), but import-linter reads a package from one folder. This
mirrors the installed layout with a link per module file in a temporary folder and runs ``lint-imports`` there.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import tomllib

REPO = Path(__file__).resolve().parents[1]


def stage(dest: Path) -> None:
    setup = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapping = setup["package-dir"]
    for package in setup["packages"]:
        parts = package.split(".")
        # the longest mapped prefix names the folder of this package
        for k in range(len(parts), 0, -1):
            prefix = ".".join(parts[:k])
            if prefix in mapping:
                src = REPO / mapping[prefix] / Path(*parts[k:])
                break
        target = dest / Path(*parts)
        target.mkdir(parents=True, exist_ok=True)
        for f in src.glob("*.py"):
            (target / f.name).symlink_to(f)


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        stage(Path(tmp))
        env = {**os.environ, "PYTHONPATH": tmp}
        cmd = [str(Path(sys.executable).with_name("lint-imports")), "--no-cache", str(REPO / "pyproject.toml")]
        return subprocess.run(cmd, env=env, cwd=tmp).returncode


if __name__ == "__main__":
    sys.exit(main())
