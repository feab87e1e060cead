"""vprfuse: robot localization that trusts Visual Place Recognition only where a learned integrity monitor agrees.

The names a notebook needs, in the order of the work::

    import vprfuse

    ref = vprfuse.read_traverse("ref.bag", image_topic="/cam", odom_topic="/odom", gt_topic="/gt")
    qry = vprfuse.Traverse.load("qry.npz")
    monitor, summary = vprfuse.train_monitor([(train_ref, train_qry, 1.0)])
    obs = vprfuse.observe(ref, qry, {"monitor": monitor}, tolerance_m=1.0)
    est = vprfuse.localize(obs, "gated+cauchy", mode="smooth")
    table = vprfuse.compare(obs, ["ungated", "gated", "soft"]).table()

Subpackages: :mod:`vprfuse.datasets` (bags, traverses, descriptors, synthetic and public data),
:mod:`vprfuse.integrity` (matching, features, monitors) and :mod:`vprfuse.fusion` (localizers, policies, metrics,
experiments, the application). Names are imported on first use, so ``import vprfuse`` is cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.2.0"

#: Public name -> the module that defines it.
_EXPORTS: dict[str, str] = {
    # data in
    "Traverse": "vprfuse.datasets.traverse",
    "read_traverse": "vprfuse.datasets.bags",
    "inspect_bag": "vprfuse.datasets.bags",
    "get_descriptor": "vprfuse.datasets.descriptors",
    "available_descriptors": "vprfuse.datasets.descriptors",
    "make_pair": "vprfuse.datasets.synthetic",
    # the integrity monitor
    "train_monitor": "vprfuse.integrity.training",
    "load_monitor": "vprfuse.integrity.monitor",
    # localization
    "VPRObservations": "vprfuse.fusion.core.observations",
    "Estimate": "vprfuse.fusion.core.observations",
    "observe": "vprfuse.fusion.core.observe",
    "localize": "vprfuse.fusion.core.localize",
    "LocalizerConfig": "vprfuse.fusion.core.localize",
    "Policy": "vprfuse.fusion.core.policies",
    "available_policies": "vprfuse.fusion.core.policies",
    "get_policy": "vprfuse.fusion.core.policies",
    # evaluation
    "compare": "vprfuse.fusion.evaluation.compare",
    "Comparison": "vprfuse.fusion.evaluation.compare",
    "evaluate": "vprfuse.fusion.evaluation.metrics",
    # errors
    "VprfuseError": "vprfuse.errors",
}
_ALIASES = {"inspect_bag": "inspect"}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'vprfuse' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), _ALIASES.get(name, name))
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
