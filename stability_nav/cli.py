"""The ``stability-nav`` command line.

User errors (:class:`~stability_nav.errors.StabilityNavError`) print one ``ERROR: ...`` line and exit 2.
Subcommands live beside their capability and are registered here explicitly.
"""

from __future__ import annotations

import sys

import click
import typer

from stability_nav.errors import StabilityNavError

app = typer.Typer(
    name="stability-nav",
    help="Stability-aware navigation for wheeled off-road robots (C3 labels, IMUNet estimator, MuJoCo trials).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _register() -> None:
    from stability_nav.envs.cli import register as register_envs

    register_envs(app)
    from stability_nav.demo import register as register_demo

    register_demo(app)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    _register()
    try:
        rv = app(args=argv, standalone_mode=False)
    except StabilityNavError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    except click.exceptions.ClickException as err:
        err.show()
        return err.exit_code
    except click.exceptions.Exit as err:
        return err.exit_code
    except (click.exceptions.Abort, KeyboardInterrupt):
        print("ERROR: interrupted.", file=sys.stderr)
        return 130
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
