"""Lazy public faces: a package names its public objects, and each module is imported on first use; and the shims
that keep a moved module's old name working."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from types import ModuleType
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


def moved(old: str, new: str, folder: str | None = None) -> ModuleType:
    """Warn that module ``old`` moved to ``new`` and make ``old`` name the very module ``new`` in ``sys.modules``.

    Called by a shim file left at the old path for a release: importing either name gives the same object, so that
    setting an attribute (a test's monkeypatch) under one name sets it under both.

    Parameters
    ----------
    old, new : str
        Dotted module names.
    folder : str, optional
        For a package: the folder of the old shim files. Once ``old`` names the new package, Python would look for
        ``old.<module>`` along the new package's path and load a second copy of each new module; the old names are
        looked up in ``folder`` instead.

    Returns
    -------
    module
        The module ``new``.
    """
    warnings.warn(f"{old} moved to {new}; import {new} instead", DeprecationWarning, stacklevel=3)
    module = importlib.import_module(new)
    if folder is not None:
        _ShimFinder.folders[old] = folder
        if not any(isinstance(f, _ShimFinder) for f in sys.meta_path):
            sys.meta_path.insert(0, _ShimFinder())
    sys.modules[old] = module
    return module


class _ShimFinder(importlib.abc.MetaPathFinder):
    """Finds the submodules of a moved package in its old folder of shim files (see :func:`moved`)."""

    folders: dict[str, str] = {}

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        parent = fullname.rpartition(".")[0]
        if parent not in self.folders:
            return None
        return importlib.machinery.PathFinder.find_spec(fullname, [self.folders[parent]])
