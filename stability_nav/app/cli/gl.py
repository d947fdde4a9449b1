"""OpenGL for the commands that render (``simulate``, ``demo``): choose a backend before MuJoCo loads."""

from __future__ import annotations

import os

from stability_nav.errors import RenderError

#: ``MUJOCO_GL`` values that switch rendering off (MuJoCo then imports without a GL backend).
GL_OFF: tuple[str, ...] = ("disable", "disabled", "off", "false", "0")


def prepare_gl() -> None:
    """Pick EGL on machines without a display; reject a MUJOCO_GL that MuJoCo would fail to import with.

    Raises:
        RenderError: ``MUJOCO_GL`` names no backend MuJoCo knows, or the backend fails to load.
    """
    from stability_nav.envs.sensors import GL_BACKENDS

    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    value = os.environ.get("MUJOCO_GL", "")
    if value and value.lower() not in (*GL_BACKENDS, *GL_OFF):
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
