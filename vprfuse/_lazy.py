"""Lazy public faces: a package names its public objects, and each module is imported on first use."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(package: str, exports: Mapping[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for ``package`` whose public name ``k`` lives in module ``exports[k]``.

    ``exports[k]`` is ``"module"`` (the attribute ``k`` of that module) or ``"module:attr"``; a module named by
    itself (``"vprfuse.app.plots:"``) exports the module.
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


def refuse_bare_import(name: str, package: str, folder: str) -> None:
    """Raise ImportError when a source folder is imported under ``name`` instead of its package name ``package``.

    The folders ``datasets/``, ``integrity/`` and ``fusion/`` sit at the repository root and are installed as
    ``vprfuse.datasets`` etc. through the package-dir mapping; with the root first on ``sys.path`` (``python -c``,
    pytest, ``python -m benchmarks.*`` run from it) ``import datasets`` would otherwise load them as a second,
    unrelated copy of every module and shadow HuggingFace's ``datasets``.

    Parameters
    ----------
    name : str
        The ``__name__`` the folder's ``__init__`` was imported under.
    package : str
        Its real name, e.g. ``"vprfuse.datasets"``.
    folder : str
        The folder's path, for the message.
    """
    if name != package:
        short = package.rpartition(".")[2]
        raise ImportError(
            f"{name!r} here is vprfuse's source folder {folder}, found because the repository root is on sys.path; "
            f"import {package!r} instead (to import another {short!r}, run from outside the repository root)"
        )
