"""Lazy public faces: a package names its public objects, and each module is imported on first use."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(package: str, exports: Mapping[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for ``package`` whose public name ``k`` lives in module ``exports[k]``.

    ``exports[k]`` is ``"module"`` (the attribute ``k`` of that module) or ``"module:attr"``; a module named by
    itself (``"vprfuse.fusion.app.plots:"``) exports the module.
    """

    def __getattr__(name: str) -> Any:
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module, _, attr = exports[name].partition(":")
        mod = importlib.import_module(module)
        value = mod if exports[name].endswith(":") else getattr(mod, attr or name)
        importlib.import_module(package).__dict__[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(exports)

    return __getattr__, __dir__
