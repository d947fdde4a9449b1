"""Registration of the commands: every command that writes must carry its output policy.

:func:`add_command` refuses (at import, so every test and ``--help`` fails) a command with an output
option (``--out``, ``--figure``) that is not wrapped by :func:`stability_nav.io.outputs.writes_output`; the
output policy of :mod:`stability_nav.io.outputs` thus applies to every command by construction.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

import typer

from stability_nav.io.outputs import output_spec

#: Parameter names of the options through which commands write.
OUTPUT_PARAMS = ("out", "figure")


def add_command(group: typer.Typer, name: str, func: Callable) -> None:
    """Register ``func`` as command ``name`` of ``group``; TypeError if it writes without the output policy."""
    params = inspect.signature(func).parameters
    writes = [p for p in OUTPUT_PARAMS if p in params]
    if writes and output_spec(func) is None:
        raise TypeError(
            f"command {name!r} has --{writes[0]} but no output policy; wrap it with "
            "stability_nav.io.outputs.writes_output"
        )
    group.command(name)(func)


def new_group(help: str) -> typer.Typer:
    """A sub-command group (``rl``, ``costmap``) with the application's settings."""
    return typer.Typer(help=help, no_args_is_help=True, add_completion=False, rich_markup_mode=None)
