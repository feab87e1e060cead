"""What :func:`vprfuse.integrity.training.train_monitor` did, as one record: the data, the model-selection candidates
and their held-out scores, the choice and the calibration. Its own module so that model selection
(:mod:`vprfuse.integrity.selection`), which fills it, need not import the training module that calls it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["LOW_HELD_OUT_RECALL", "TrainingReport"]

#: Held-out recall below which ``vprfuse train`` warns that the operating point keeps few good matches.
LOW_HELD_OUT_RECALL = 0.3


@dataclass
class TrainingReport:
    """What :func:`train_monitor` did: data, candidates and their validation scores, choice, calibration.

    ``str(report)`` is the summary ``vprfuse train`` prints; :meth:`to_dict` is what the monitor file keeps.
    """

    kind: str
    preset: str
    samples: int
    in_tolerance_share: float
    folds: str = ""
    candidates: list[dict[str, Any]] = field(default_factory=list)
    chosen: dict[str, Any] = field(default_factory=dict)
    calibration: dict[str, Any] = field(default_factory=dict)
    in_sample: dict[str, float] = field(default_factory=dict)
    naive: Any = None

    def to_dict(self) -> dict[str, Any]:
        keys = ("kind", "preset", "samples", "in_tolerance_share", "folds", "candidates", "chosen", "calibration")
        return {k: getattr(self, k) for k in (*keys, "in_sample")}

    def __str__(self) -> str:
        lines = [
            f"{self.kind} monitor ({self.preset}) on {self.samples} samples ({self.in_tolerance_share:.1%} in "
            f"tolerance); in-sample precision {self.in_sample.get('precision', float('nan')):.3f}, "
            f"recall {self.in_sample.get('recall', float('nan')):.3f}"
        ]
        if self.candidates:
            lines.append(f"model selection, {self.folds}: mean held-out average precision per candidate")
            for c in self.candidates:
                mark = "*" if all(c[k] == self.chosen.get(k) for k in ("layout", "alpha", "epochs")) else " "
                folds = " ".join(f"{a:.3f}" for a in c["ap_folds"])
                lines.append(
                    f" {mark} layout {c['layout']:>6s}  alpha {c['alpha']:<4g} epochs {c['epochs']:<3d} "
                    f"AP {c['ap_mean']:.3f}  ({folds})"
                )
        cal = self.calibration
        if cal:
            lines.append(
                f"calibration ({cal['method']}, held-out): ECE {cal['ece_before']:.3f} raw -> "
                f"{cal['ece_after']:.3f} calibrated (cross-fitted over folds)"
            )
            reach = "reached" if cal["reached"] else "NOT reached on every held-out fold (most precise threshold kept)"
            lines.append(
                f"operating point: target precision {cal['target_precision']:g} at in-tolerance shares down to "
                f"{cal['min_inlier_share']:g} {reach}; threshold {cal['threshold']:.3f}; held-out precision "
                f"{cal['held_out_precision']:.3f}, recall {cal['held_out_recall']:.3f}"
            )
            if cal.get("self_calibrate"):
                lines.append(
                    f"self-calibration: on; each log is judged by a threshold re-fitted on its own scores, between "
                    f"{min(0.5, cal['threshold']):.3f} and {cal['threshold']:.3f}"
                )
        return "\n".join(lines)

    def low_recall_warning(self, min_recall: float = LOW_HELD_OUT_RECALL) -> str | None:
        """One line where the operating point keeps less than ``min_recall`` of the held-out good matches; else
        None."""
        cal = self.calibration
        if not cal or not cal["held_out_recall"] < min_recall:
            return None
        then = "self-calibration may lower it on each log; " if cal.get("self_calibrate") else ""
        return (
            f"at threshold {cal['threshold']:.3f} the monitor keeps only {cal['held_out_recall']:.1%} of the "
            f"held-out good matches (below {min_recall:.0%}): gated policies will get few fixes; {then}a lower "
            "--target-precision or --min-inlier-share, or more training routes, raise it"
        )
