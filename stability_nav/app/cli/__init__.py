"""The ``stability-nav`` command line: one typer app whose commands are thin adapters over library functions.

=================  ===========================================  ==============================================
command            module                                       library
=================  ===========================================  ==============================================
``simulate``       :mod:`stability_nav.app.cli.simulate`            ``stability_nav.envs.trial_bags.simulate_grid``
``label``          :mod:`stability_nav.app.cli.labels`              ``estimator.labels.tables.label_recordings``
``dataset``        :mod:`stability_nav.app.cli.labels`              ``estimator.labels.build.build_dataset``
``dataset-stats``  :mod:`stability_nav.app.cli.labels`              ``estimator.labels.stats.table1``
``train``          :mod:`stability_nav.app.cli.model`               ``estimator.protocol.train_checkpoint``
``evaluate``       :mod:`stability_nav.app.cli.model`               ``estimator.protocol.evaluate_estimator``
``ensemble``       :mod:`stability_nav.app.cli.model`               ``estimator.checkpoint.ensemble_checkpoint``
``demo``           :mod:`stability_nav.app.cli.demo`                ``stability_nav.app.demo.run_demo``
``label-path``     :mod:`stability_nav.app.cli.path_labels`         ``estimator.path_labels.pipeline.label_paths``
``plan``           :mod:`stability_nav.app.cli.plan`                ``stability_nav.planners.run.plan_to_folder``
``costmap build``  :mod:`stability_nav.app.cli.plan`                ``stability_nav.planners.run.build_costmap``
``near2far ...``   :mod:`stability_nav.app.cli.near2far`            ``stability_nav.app.near2far`` (collect, train,
                                                                predict)
=================  ===========================================  ==============================================

Command modules import only typer and light core modules at import time; every heavy library (numpy, torch,
MuJoCo, OpenCV) is imported inside the command, and only the commands that render (``simulate``, ``demo``)
probe OpenGL, so ``stability-nav --help`` answers at once. Every command returns None; :func:`main` returns
the exit status: 0 on success, 2 with one ``ERROR: ...`` line on stderr for a user error (a
:class:`~stability_nav.errors.StabilityNavError` or a bad command line, whose hint names the full command:
``stability-nav rl train --help``), 130 with ``ERROR: interrupted.`` when interrupted.

Every command that writes is registered through :func:`~stability_nav.app.cli.registry.add_command`, which
refuses one with an ``--out`` (or ``--figure``) option that does not carry the output policy of
:func:`stability_nav.io.outputs.writes_output` (checked before any work, ``--overwrite``, the lock, staging
and swap-in, nothing left on failure or interrupt).
"""

from __future__ import annotations

import atexit
import os
import sys

import typer

from stability_nav.app.cli import demo, labels, model, near2far, path_labels, plan, rl, simulate
from stability_nav.app.cli.registry import add_command
from stability_nav.errors import StabilityNavError

app = typer.Typer(
    name="stability-nav",
    help="Stability-aware navigation for wheeled off-road robots (C3 labels, IMUNet estimator, MuJoCo trials).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help: rendering it with rich costs more than the rest of --help
)
add_command(app, "simulate", simulate.simulate)
add_command(app, "label", labels.label)
add_command(app, "dataset", labels.dataset)
add_command(app, "dataset-stats", labels.dataset_stats)
add_command(app, "train", model.train)
add_command(app, "evaluate", model.evaluate)
add_command(app, "ensemble", model.ensemble)
add_command(app, "demo", demo.demo)
app.add_typer(rl.app, name="rl")
add_command(app, "label-path", path_labels.label_path)
plan.register(app)
near2far.register(app)


#: Exit status of an interrupted run (128 + SIGINT).
INTERRUPTED = 130


def _click_exceptions():
    """The click exception module typer raises from (vendored as ``typer._click`` since typer 0.2x)."""
    try:
        from typer._click import exceptions
    except ImportError:  # typer releases that depend on click itself
        from click import exceptions
    return exceptions


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code (0 success, 2 user error, 130 interrupted)."""
    exc = _click_exceptions()
    try:
        code = app(args=argv, prog_name="stability-nav", standalone_mode=False)
    except StabilityNavError as err:
        return _error(str(err))
    except (KeyboardInterrupt, typer.Abort):
        return _error("interrupted.", INTERRUPTED)
    except exc.UsageError as err:
        if type(err).__name__ == "NoArgsIsHelpError":  # bare `stability-nav`: the help, as click prints it
            print(err.format_message())
            return 2
        where = f"{err.ctx.command_path} --help" if err.ctx else "stability-nav --help"  # 'stability-nav rl train'
        return _error(f"{err.format_message().rstrip('.')} (see {where!r}).")
    except exc.ClickException as err:
        return _error(err.format_message())
    if code == INTERRUPTED:  # typer turns a KeyboardInterrupt in a command into this exit status, silently
        return _error("interrupted.", INTERRUPTED)
    return code if isinstance(code, int) else 0


def run() -> None:
    """The console script: :func:`main` on ``sys.argv``, then exit with its status.

    After an interrupt (status 130) the exit handlers run (worker pools and their semaphores are released) and
    the process then ends without the interpreter's own teardown (``os._exit``): a native thread a library left
    running (OMPL's planner threads, torch's pools) cannot then crash it.
    """
    code = main()
    if code == 130:
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def _error(message: str, code: int = 2) -> int:
    """Print one ``ERROR:`` line on stderr; return ``code``."""
    print(f"ERROR: {' '.join(message.split())}", file=sys.stderr)
    return code


__all__ = ["app", "main", "run"]
