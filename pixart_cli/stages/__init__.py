"""Deprecated aliases (for one release): ``pixart_cli.stages.<stage>`` is now ``pixart_cli.<stage>.stage``.

``import pixart_cli.stages.solve`` and ``from pixart_cli.stages import solve`` still work and warn;
new code imports ``pixart_cli.<stage>.stage`` (docs/contracts.md).
"""

from __future__ import annotations

import importlib
import sys
import warnings
from importlib.abc import Loader, MetaPathFinder
from importlib.machinery import ModuleSpec
from types import ModuleType

STAGES = ("capture", "filter", "merge", "job", "solve", "export", "report", "localize", "nightly", "simulate")


def _load(name: str) -> ModuleType:
    warnings.warn(f"pixart_cli.stages.{name} is deprecated; import pixart_cli.{name}.stage",
                  DeprecationWarning, stacklevel=3)
    return importlib.import_module(f"pixart_cli.{name}.stage")


def __getattr__(name: str) -> ModuleType:
    if name in STAGES:
        return _load(name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _AliasFinder(MetaPathFinder, Loader):
    """Resolves ``pixart_cli.stages.<stage>`` to the stage module itself (one module object, not a copy)."""

    def find_spec(self, fullname: str, path: object = None, target: object = None) -> ModuleSpec | None:
        prefix, _, name = fullname.rpartition(".")
        if prefix == __name__ and name in STAGES:
            return ModuleSpec(fullname, self)
        return None

    def create_module(self, spec: ModuleSpec) -> ModuleType:
        return _load(spec.name.rpartition(".")[2])

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the stage module was executed when it was first imported."""


sys.meta_path.append(_AliasFinder())
