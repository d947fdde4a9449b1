"""Lazy public names for a package: ``from pkg import Name`` imports ``pkg.<submodule>`` only when first used.

Packages whose submodules pull in heavy libraries (MuJoCo, torch) name their public API with :func:`attach`,
so importing the package itself stays light (the CLI's ``--help`` and the env registration rely on that)::

    __getattr__, __dir__, __all__ = attach(__name__, {"RobotSim": "sim", "run_trial": "trial"})
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping


def attach(
    package: str, exports: Mapping[str, str]
) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """Module ``__getattr__``, ``__dir__`` and ``__all__`` for ``package``'s lazily imported public names.

    Args:
        package: The package's ``__name__``.
        exports: Public name -> the submodule (relative to ``package``) that defines it.

    Returns:
        ``(__getattr__, __dir__, __all__)`` to assign at the package's module level. A name is imported on
        first access and then cached in the package's namespace, so later look-ups skip ``__getattr__``.
    """
    names = sorted(exports)

    def __getattr__(name: str) -> object:
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{exports[name]}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__, names
