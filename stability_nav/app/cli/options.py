"""Option helpers shared by the commands: numeric options with a documented, checked range.

``ranged("epochs", "Passes over the training set.")`` is a ``typer.Option`` whose help ends with the range
of :data:`stability_nav.limits.RANGES` and whose callback checks the value with
:func:`stability_nav.limits.check_setting` under the option's own name (``--epochs = 1e9 is out of range
[1, 100000]``), before the command body runs. Floats that the library needs as NaN-free, finite, real
numbers are refused here too (``nan``, ``inf``).
"""

from __future__ import annotations

from typing import Annotated, Any, Optional

import typer

from stability_nav.limits import RANGES, check_setting


def _callback(key: str):
    def check(param: typer.CallbackParam, value: Any) -> Any:
        if value is None:
            return value
        name = max(param.opts, key=len) if param.opts else str(param.name)
        return check_setting(name, value, key)

    return check


#: ``--ray auto|ADDRESS`` of the batch commands: checked by :func:`stability_nav.parallel.check_cluster`.
RayCluster = Annotated[
    Optional[str],  # noqa: UP045 - typer resolves Optional in string annotations
    typer.Option(
        "--ray",
        metavar="auto|ADDRESS",
        help="Run the per-input work on a Ray cluster: 'auto' (RAY_ADDRESS, a `ray start` cluster here, else a "
        "local instance) or its address (host:port, ray://host:port). Needs pip install 'stability-nav[cluster]'.",
    ),
]


def ranged(key: str, help: str, *param_decls: str) -> Any:
    """A ``typer.Option`` checked against ``RANGES[key]`` (its range appended to ``help``)."""
    return typer.Option(*param_decls, help=f"{help} Range {RANGES[key].text}.", callback=_callback(key))
