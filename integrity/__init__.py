"""The integrity monitor: matching, features, the MLP, the SVM and threshold baselines, training, calibration."""

from __future__ import annotations

import os

from vprfuse._lazy import lazy_exports, refuse_bare_import

refuse_bare_import(__name__, "vprfuse.integrity", os.path.dirname(__file__))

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
    "TrainingReport": "vprfuse.integrity.training",
    "TrainingSet": "vprfuse.integrity.training",
    "training_set": "vprfuse.integrity.training",
    "Calibration": "vprfuse.integrity.calibration",
    "expected_calibration_error": "vprfuse.integrity.calibration",
    "label_pair": "vprfuse.integrity.training",
    "train_monitor": "vprfuse.integrity.training",
    "acceptance_metrics": "vprfuse.integrity.precision_recall",
    "average_precision": "vprfuse.integrity.precision_recall",
    "confusion": "vprfuse.integrity.precision_recall",
    "precision_recall_curve": "vprfuse.integrity.precision_recall",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
