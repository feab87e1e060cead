"""The integrity monitor: matching, the 48x4 statistical features, the MLP, the SVM and threshold baselines."""

from __future__ import annotations

from vprfuse._lazy import lazy_exports

_EXPORTS = {
    "GroundTruth": "vprfuse.integrity.matching",
    "VPRMatches": "vprfuse.integrity.matching",
    "distance_matrix": "vprfuse.integrity.matching",
    "ground_truth": "vprfuse.integrity.matching",
    "match": "vprfuse.integrity.matching",
    "LAYOUTS": "vprfuse.integrity.features",
    "distance_features": "vprfuse.integrity.features",
    "monitor_features": "vprfuse.integrity.features",
    "statistical_features": "vprfuse.integrity.features",
    "svm_factors": "vprfuse.integrity.features",
    "Monitor": "vprfuse.integrity.monitor",
    "load_monitor": "vprfuse.integrity.monitor",
    "MLPMonitor": "vprfuse.integrity.mlp",
    "SVMMonitor": "vprfuse.integrity.svm",
    "NaiveThresholds": "vprfuse.integrity.thresholds",
    "ThresholdMonitor": "vprfuse.integrity.thresholds",
    "calibrate_naive_thresholds": "vprfuse.integrity.thresholds",
    "LabelledMatches": "vprfuse.integrity.training",
    "fused_training_set": "vprfuse.integrity.training",
    "label_pair": "vprfuse.integrity.training",
    "train_monitor": "vprfuse.integrity.training",
    "acceptance_metrics": "vprfuse.integrity.evaluation",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
