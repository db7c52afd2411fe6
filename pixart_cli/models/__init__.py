"""Every pydantic model that touches disk, and the registry of artifacts.

Each submodule lists its file-level models in ``ARTIFACTS`` as ``(schema_stem, model)`` pairs; this
package discovers them, so a stage adds its file format by adding a module (no list to edit here).
``make schemas`` writes one JSON Schema per entry to ``schemas/<schema_stem>.schema.json``.
"""

from __future__ import annotations

import importlib
from functools import cache

from pydantic import BaseModel


@cache
def artifacts() -> dict[str, type[BaseModel]]:
    """schema stem -> model class, over every models submodule, in a stable order."""
    import pkgutil  # only here: a command that reads one model does not pay for it

    found: dict[str, type[BaseModel]] = {}
    for mod in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{__name__}.{mod.name}")
        for stem, model in getattr(module, "ARTIFACTS", ()):
            if stem in found:
                raise RuntimeError(f"schema stem {stem!r} registered twice")
            found[stem] = model
    return dict(sorted(found.items()))


def by_schema_version() -> dict[str, type[BaseModel]]:
    """``schema_version`` string (e.g. ``pixart.rig/1``) -> model class, for detecting a file's kind."""
    out: dict[str, type[BaseModel]] = {}
    for model in artifacts().values():
        field = model.model_fields.get("schema_version")
        if field is None:
            continue
        args = getattr(field.annotation, "__args__", ())
        for value in args:
            out[str(value)] = model
    return out
