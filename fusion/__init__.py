"""The localizer: core (observations, policies, graph, filter, HoQ) and evaluation (metrics, comparisons, the
paper's experiments). The application's writers, figures and sweep (:mod:`vprfuse.app`) are named here too, loaded
only when used; neither the core nor the evaluation imports the application."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from vprfuse._lazy import lazy_exports, refuse_bare_import

refuse_bare_import(__name__, "vprfuse.fusion", os.path.dirname(__file__))

_EXPORTS = {
    "VPRObservations": "vprfuse.fusion.core.observations",
    "Estimate": "vprfuse.fusion.core.observations",
    "observe": "vprfuse.fusion.core.observe",
    "observe_log": "vprfuse.fusion.core.observe",
    "localize": "vprfuse.fusion.core.localize",
    "LocalizerConfig": "vprfuse.fusion.core.config",
    "GraphConfig": "vprfuse.fusion.core.config",
    "EKFConfig": "vprfuse.fusion.core.config",
    "HoQConfig": "vprfuse.fusion.core.config",
    "TopoConfig": "vprfuse.fusion.core.config",
    "OdometryNoise": "vprfuse.fusion.core.noise",
    "POLICIES": "vprfuse.fusion.core.policies",
    "Policy": "vprfuse.fusion.core.policies",
    "available_policies": "vprfuse.fusion.core.policies",
    "get_policy": "vprfuse.fusion.core.policies",
    "policy_set": "vprfuse.fusion.core.policies",
    "hoq_reference": "vprfuse.fusion.core.hoq",
    "first_decision_index": "vprfuse.fusion.core.hoq",
    "METRIC_COLUMNS": "vprfuse.fusion.evaluation.compare",
    "Comparison": "vprfuse.fusion.evaluation.compare",
    "PolicyResult": "vprfuse.fusion.evaluation.compare",
    "compare": "vprfuse.fusion.evaluation.compare",
    "compare_pair": "vprfuse.fusion.evaluation.compare",
    "markdown_table": "vprfuse.fusion.evaluation.compare",
    "run_policy": "vprfuse.fusion.evaluation.compare",
    "evaluate": "vprfuse.fusion.evaluation.metrics",
    "evaluate_frames": "vprfuse.fusion.evaluation.metrics",
    "simulate_log": "vprfuse.fusion.evaluation.simulation",
    "synthetic_route": "vprfuse.fusion.evaluation.routes",
    "nordland_route": "vprfuse.fusion.evaluation.routes",
    "kidnap": "vprfuse.fusion.evaluation.routes",
    "start_midway": "vprfuse.fusion.evaluation.routes",
    "image_gap": "vprfuse.fusion.evaluation.routes",
    "relocalization_distance_m": "vprfuse.fusion.evaluation.routes",
    "SimulatedOdometry": "vprfuse.fusion.evaluation.simulation",
    "experiments": "vprfuse.fusion.evaluation.experiments:",
    "StressCell": "vprfuse.fusion.evaluation.stress",
    "at_rate": "vprfuse.fusion.evaluation.stress",
    "stress_matrix": "vprfuse.fusion.evaluation.stress",
    "stress_table": "vprfuse.fusion.evaluation.stress",
    "with_odometry": "vprfuse.fusion.evaluation.stress",
    "plots": "vprfuse.app.plots:",
    "write_comparison": "vprfuse.app.outputs",
    "write_smooth": "vprfuse.app.outputs",
    "write_tum": "vprfuse.app.outputs",
    "write_result_bag": "vprfuse.app.result_bag",
    "sweep": "vprfuse.app.sweep",
    "load_manifest": "vprfuse.app.manifest",
    "SWEEP_COLUMNS": "vprfuse.app.sweep",
}

if TYPE_CHECKING:  # the names for type checkers and IDEs; at run time they load on first use
    from vprfuse.app import plots as plots
    from vprfuse.app.manifest import load_manifest as load_manifest
    from vprfuse.app.outputs import write_comparison as write_comparison
    from vprfuse.app.outputs import write_smooth as write_smooth
    from vprfuse.app.outputs import write_tum as write_tum
    from vprfuse.app.result_bag import write_result_bag as write_result_bag
    from vprfuse.app.sweep import SWEEP_COLUMNS as SWEEP_COLUMNS
    from vprfuse.app.sweep import sweep as sweep
    from vprfuse.fusion.core.config import EKFConfig as EKFConfig
    from vprfuse.fusion.core.config import GraphConfig as GraphConfig
    from vprfuse.fusion.core.config import HoQConfig as HoQConfig
    from vprfuse.fusion.core.config import LocalizerConfig as LocalizerConfig
    from vprfuse.fusion.core.config import TopoConfig as TopoConfig
    from vprfuse.fusion.core.hoq import first_decision_index as first_decision_index
    from vprfuse.fusion.core.hoq import hoq_reference as hoq_reference
    from vprfuse.fusion.core.localize import localize as localize
    from vprfuse.fusion.core.noise import OdometryNoise as OdometryNoise
    from vprfuse.fusion.core.observations import Estimate as Estimate
    from vprfuse.fusion.core.observations import VPRObservations as VPRObservations
    from vprfuse.fusion.core.observe import observe as observe
    from vprfuse.fusion.core.observe import observe_log as observe_log
    from vprfuse.fusion.core.policies import POLICIES as POLICIES
    from vprfuse.fusion.core.policies import Policy as Policy
    from vprfuse.fusion.core.policies import available_policies as available_policies
    from vprfuse.fusion.core.policies import get_policy as get_policy
    from vprfuse.fusion.core.policies import policy_set as policy_set
    from vprfuse.fusion.evaluation import experiments as experiments
    from vprfuse.fusion.evaluation.compare import METRIC_COLUMNS as METRIC_COLUMNS
    from vprfuse.fusion.evaluation.compare import Comparison as Comparison
    from vprfuse.fusion.evaluation.compare import PolicyResult as PolicyResult
    from vprfuse.fusion.evaluation.compare import compare as compare
    from vprfuse.fusion.evaluation.compare import compare_pair as compare_pair
    from vprfuse.fusion.evaluation.compare import markdown_table as markdown_table
    from vprfuse.fusion.evaluation.compare import run_policy as run_policy
    from vprfuse.fusion.evaluation.metrics import evaluate as evaluate
    from vprfuse.fusion.evaluation.metrics import evaluate_frames as evaluate_frames
    from vprfuse.fusion.evaluation.routes import image_gap as image_gap
    from vprfuse.fusion.evaluation.routes import kidnap as kidnap
    from vprfuse.fusion.evaluation.routes import nordland_route as nordland_route
    from vprfuse.fusion.evaluation.routes import relocalization_distance_m as relocalization_distance_m
    from vprfuse.fusion.evaluation.routes import start_midway as start_midway
    from vprfuse.fusion.evaluation.routes import synthetic_route as synthetic_route
    from vprfuse.fusion.evaluation.simulation import SimulatedOdometry as SimulatedOdometry
    from vprfuse.fusion.evaluation.simulation import simulate_log as simulate_log
    from vprfuse.fusion.evaluation.stress import StressCell as StressCell
    from vprfuse.fusion.evaluation.stress import at_rate as at_rate
    from vprfuse.fusion.evaluation.stress import stress_matrix as stress_matrix
    from vprfuse.fusion.evaluation.stress import stress_table as stress_table
    from vprfuse.fusion.evaluation.stress import with_odometry as with_odometry

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
