"""vprfuse: robot localization that trusts Visual Place Recognition only where a learned integrity monitor agrees.

The names a notebook needs, in the order of the work::

    import vprfuse

    ref = vprfuse.read_traverse("ref.bag", image_topic="/cam", odom_topic="/odom", gt_topic="/gt")
    qry = vprfuse.Traverse.load("qry.npz")
    monitor, summary = vprfuse.train_monitor([(train_ref, train_qry, 1.0)])
    obs = vprfuse.observe(ref, qry, {"monitor": monitor}, tolerance_m=1.0)
    est = vprfuse.localize(obs, "gated+cauchy", mode="smooth")
    log_obs = vprfuse.observe_log(vprfuse.read_matched_log("corridor"), {"monitor": log_monitor})  # a matched log
    table = vprfuse.compare(obs, ["ungated", "gated", "soft"]).table()

Subpackages, each with its own public face: :mod:`vprfuse.datasets` (bags, traverses, descriptors, synthetic and
public data), :mod:`vprfuse.integrity` (matching, features, monitors) and :mod:`vprfuse.fusion` (localizers,
policies, metrics, experiments, outputs). Names are imported on first use, so ``import vprfuse`` is cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from vprfuse._lazy import lazy_exports

__version__ = "0.2.0"

_EXPORTS = {
    # data in
    "Traverse": "vprfuse.datasets.traverse",
    "read_traverse": "vprfuse.datasets.bags",
    "inspect_bag": "vprfuse.datasets.bags:inspect",
    "get_descriptor": "vprfuse.datasets.descriptors",
    "make_pair": "vprfuse.datasets.synthetic",
    "read_matched_log": "vprfuse.datasets.matched_log",
    # the integrity monitor
    "train_monitor": "vprfuse.integrity.training",
    "load_monitor": "vprfuse.integrity.monitor",
    "train_log_monitor": "vprfuse.integrity.log_training",
    # localization
    "observe": "vprfuse.fusion.core.observe",
    "observe_log": "vprfuse.fusion.core.observe",
    "VPRObservations": "vprfuse.fusion.core.observations",
    "Estimate": "vprfuse.fusion.core.observations",
    "localize": "vprfuse.fusion.core.localize",
    "LocalizerConfig": "vprfuse.fusion.core.config",
    "available_policies": "vprfuse.fusion.core.policies",
    "get_policy": "vprfuse.fusion.core.policies",
    # evaluation and outputs
    "compare": "vprfuse.fusion.evaluation.compare",
    "evaluate": "vprfuse.fusion.evaluation.metrics",
    "write_comparison": "vprfuse.app.outputs",
    # errors
    "VprfuseError": "vprfuse.errors",
}

if TYPE_CHECKING:  # the names for type checkers and IDEs; at run time they load on first use
    from vprfuse.app.outputs import write_comparison as write_comparison
    from vprfuse.datasets.bags import inspect as inspect_bag  # noqa: F401  (exported lazily under this name)
    from vprfuse.datasets.bags import read_traverse as read_traverse
    from vprfuse.datasets.descriptors import get_descriptor as get_descriptor
    from vprfuse.datasets.matched_log import read_matched_log as read_matched_log
    from vprfuse.datasets.synthetic import make_pair as make_pair
    from vprfuse.datasets.traverse import Traverse as Traverse
    from vprfuse.errors import VprfuseError as VprfuseError
    from vprfuse.fusion.core.config import LocalizerConfig as LocalizerConfig
    from vprfuse.fusion.core.localize import localize as localize
    from vprfuse.fusion.core.observations import Estimate as Estimate
    from vprfuse.fusion.core.observations import VPRObservations as VPRObservations
    from vprfuse.fusion.core.observe import observe as observe
    from vprfuse.fusion.core.observe import observe_log as observe_log
    from vprfuse.fusion.core.policies import available_policies as available_policies
    from vprfuse.fusion.core.policies import get_policy as get_policy
    from vprfuse.fusion.evaluation.compare import compare as compare
    from vprfuse.fusion.evaluation.metrics import evaluate as evaluate
    from vprfuse.integrity.log_training import train_log_monitor as train_log_monitor
    from vprfuse.integrity.monitor import load_monitor as load_monitor
    from vprfuse.integrity.training import train_monitor as train_monitor

__all__ = ["__version__", *_EXPORTS]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
