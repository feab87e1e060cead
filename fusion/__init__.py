"""The localizer: core (observations, policies, graph, filter, HoQ), evaluation (metrics, comparisons, the
paper's experiments) and the application (command line, demo, outputs, figures)."""

from __future__ import annotations

import os

from vprfuse._lazy import lazy_exports, refuse_bare_import

refuse_bare_import(__name__, "vprfuse.fusion", os.path.dirname(__file__))

_EXPORTS = {
    "VPRObservations": "vprfuse.fusion.core.observations",
    "Estimate": "vprfuse.fusion.core.observations",
    "observe": "vprfuse.fusion.core.observe",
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
    "plots": "vprfuse.fusion.app.plots:",
    "write_comparison": "vprfuse.fusion.app.outputs",
    "write_smooth": "vprfuse.fusion.app.outputs",
    "write_tum": "vprfuse.fusion.app.outputs",
    "write_result_bag": "vprfuse.fusion.app.result_bag",
    "sweep": "vprfuse.fusion.app.sweep",
    "load_manifest": "vprfuse.fusion.app.manifest",
    "SWEEP_COLUMNS": "vprfuse.fusion.app.sweep",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
