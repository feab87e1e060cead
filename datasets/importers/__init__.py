"""Importers: logs of other tools turned into matched logs (:mod:`vprfuse.datasets.matched_log`).

An importer is one small module with a function ``import_<name>(*inputs, out, **options) -> Path`` that reads the
tool's files and writes a matched-log folder, registered here under its command-line name
(``vprfuse import NAME INPUT... --out DIR``). A second format (hloc's retrieval pairs, a VPR-methods-evaluation
prediction dump) is one more module and one more :class:`Importer` entry.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vprfuse.errors import ConfigError

__all__ = ["IMPORTERS", "Importer", "get_importer"]


@dataclass(frozen=True)
class Importer:
    """One importer: its name, the module and function that run it, its inputs (positional, in order), a one-line
    description, and the keyword options its command line passes on (``vprfuse import NAME --option``; each also
    an argument of the function)."""

    name: str
    module: str
    function: str
    inputs: tuple[str, ...]
    description: str
    options: tuple[str, ...] = ()

    def load(self) -> Callable[..., Path]:
        """The import function (its module is imported on first use)."""
        return getattr(importlib.import_module(self.module), self.function)

    def __call__(self, *inputs: Any, **options: Any) -> Path:
        return self.load()(*inputs, **options)


#: Name -> importer.
IMPORTERS: dict[str, Importer] = {
    imp.name: imp
    for imp in (
        Importer(
            "tuc-slam",
            "vprfuse.datasets.importers.tuc_slam",
            "import_tuc_slam",
            ("INPUT", "GT"),
            "a TUC SLAM sequence (odom2/loop input and point2/angle ground truth) as localization against the "
            "robot's own earlier path",
            ("min_gap_s", "min_travel_m", "noise", "tolerance_m"),
        ),
    )
}


def get_importer(name: str) -> Importer:
    """The importer called ``name``; a :class:`ConfigError` listing the others otherwise."""
    if name not in IMPORTERS:
        raise ConfigError(f"unknown importer {name!r}; choose from: {', '.join(IMPORTERS)}")
    return IMPORTERS[name]
