"""The integrity monitor: matching, features, the MLP, the SVM and threshold baselines, training, calibration."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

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
    "TrainingReport": "vprfuse.integrity.report",
    "TrainingSet": "vprfuse.integrity.training",
    "training_set": "vprfuse.integrity.training",
    "Calibration": "vprfuse.integrity.calibration",
    "expected_calibration_error": "vprfuse.integrity.calibration",
    "label_pair": "vprfuse.integrity.training",
    "train_monitor": "vprfuse.integrity.training",
    "train_log_monitor": "vprfuse.integrity.log_training",
    "acceptance_metrics": "vprfuse.integrity.precision_recall",
    "average_precision": "vprfuse.integrity.precision_recall",
    "confusion": "vprfuse.integrity.precision_recall",
    "precision_recall_curve": "vprfuse.integrity.precision_recall",
}

if TYPE_CHECKING:  # the names for type checkers and IDEs; at run time they load on first use
    from vprfuse.integrity.calibration import Calibration as Calibration
    from vprfuse.integrity.calibration import expected_calibration_error as expected_calibration_error
    from vprfuse.integrity.features import LAYOUTS as LAYOUTS
    from vprfuse.integrity.features import distance_features as distance_features
    from vprfuse.integrity.features import monitor_features as monitor_features
    from vprfuse.integrity.features import statistical_features as statistical_features
    from vprfuse.integrity.features import svm_factors as svm_factors
    from vprfuse.integrity.log_training import train_log_monitor as train_log_monitor
    from vprfuse.integrity.matching import GroundTruth as GroundTruth
    from vprfuse.integrity.matching import VPRMatches as VPRMatches
    from vprfuse.integrity.matching import distance_matrix as distance_matrix
    from vprfuse.integrity.matching import ground_truth as ground_truth
    from vprfuse.integrity.matching import match as match
    from vprfuse.integrity.mlp import MLPMonitor as MLPMonitor
    from vprfuse.integrity.monitor import Monitor as Monitor
    from vprfuse.integrity.monitor import load_monitor as load_monitor
    from vprfuse.integrity.precision_recall import acceptance_metrics as acceptance_metrics
    from vprfuse.integrity.precision_recall import average_precision as average_precision
    from vprfuse.integrity.precision_recall import confusion as confusion
    from vprfuse.integrity.precision_recall import precision_recall_curve as precision_recall_curve
    from vprfuse.integrity.report import TrainingReport as TrainingReport
    from vprfuse.integrity.svm import SVMMonitor as SVMMonitor
    from vprfuse.integrity.thresholds import NaiveThresholds as NaiveThresholds
    from vprfuse.integrity.thresholds import ThresholdMonitor as ThresholdMonitor
    from vprfuse.integrity.thresholds import calibrate_naive_thresholds as calibrate_naive_thresholds
    from vprfuse.integrity.training import LabelledMatches as LabelledMatches
    from vprfuse.integrity.training import TrainingSet as TrainingSet
    from vprfuse.integrity.training import label_pair as label_pair
    from vprfuse.integrity.training import train_monitor as train_monitor
    from vprfuse.integrity.training import training_set as training_set

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
