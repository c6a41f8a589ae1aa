"""Package facades that load their modules on first use (PEP 562): `uavjax certify`, which
needs only `verify`, does not pay for JAX's start-up, and each facade stays a table."""

from __future__ import annotations

import importlib
import importlib.util


def exports(package: str, table: dict[str, tuple[str, ...]]):
    """(__getattr__, __dir__, __all__) for `package`, whose public names are `table`:
    relative module -> the names it exports. A name that is not in the table but is a
    submodule of the package loads as that submodule."""
    module_of = {name: module for module, names in table.items() for name in names}

    def __getattr__(name):
        if name in module_of:
            return getattr(importlib.import_module(module_of[name], package), name)
        if importlib.util.find_spec(f"{package}.{name}") is not None:
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    names = sorted(module_of)
    return __getattr__, lambda: names, names
