"""The ``stability-nav`` command line.

User errors (:class:`~stability_nav.errors.StabilityNavError`) print one ``ERROR: ...`` line and exit 2.
Subcommands live beside their capability and are registered here explicitly.
"""

from __future__ import annotations

import os
import sys

import typer

from stability_nav.envs.sensors import GL_BACKENDS  # no mujoco import at module level
from stability_nav.errors import RenderError, StabilityNavError

app = typer.Typer(
    name="stability-nav",
    help="Stability-aware navigation for wheeled off-road robots (C3 labels, IMUNet estimator, MuJoCo trials).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _prepare_gl() -> None:
    """Pick EGL on machines without a display; reject a MUJOCO_GL that MuJoCo would fail to import with."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    value = os.environ.get("MUJOCO_GL", "")
    if value and value.lower() not in (*GL_BACKENDS, "disable", "disabled", "off", "false", "0"):
        raise RenderError(
            f"MUJOCO_GL={value!r} is not an OpenGL backend MuJoCo knows; "
            f"set MUJOCO_GL to one of {', '.join(GL_BACKENDS)} (egl works on CPU-only machines)."
        )
    try:
        import mujoco  # noqa: F401  (its GL backend loads at import time)
    except Exception as err:  # the GL libraries raise assorted errors when a backend is missing
        raise RenderError(
            f"MuJoCo could not load the OpenGL backend MUJOCO_GL={value!r} "
            f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}); "
            f"try MUJOCO_GL set to one of {', '.join(GL_BACKENDS)} (egl works on CPU-only machines)."
        ) from err


def _register() -> None:
    _prepare_gl()
    from stability_nav.envs.cli import register as register_envs

    register_envs(app)
    from stability_nav.demo import register as register_demo

    register_demo(app)
    from stability_nav.estimator.cli import register as register_estimator

    register_estimator(app)
    from stability_nav.estimator.cli_model import register as register_model

    register_model(app)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    try:
        _register()
        app(args=argv, prog_name="stability-nav")
    except SystemExit as exc:  # typer's standalone mode always ends this way
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except StabilityNavError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ERROR: interrupted.", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
