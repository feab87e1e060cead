"""What a monitor's gate did on one log: how much it accepted, at which threshold, and where the log's scores lay;
and the one line that says so when it accepted (almost) nothing."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["EMPTY_GATE_SHARE", "empty_gate_line", "empty_gate_lines", "gate_summary"]

#: A gate accepting less than this share of a log's matches is reported (one line per monitor).
EMPTY_GATE_SHARE = 0.01


def gate_summary(
    scores: np.ndarray,
    accepted: np.ndarray,
    threshold: float,
    log_thresholds: np.ndarray | None = None,
    accepted_causal: np.ndarray | None = None,
    accepted_trained: np.ndarray | None = None,
) -> dict[str, Any]:
    """A JSON-ready record of one gate on one log.

    Parameters
    ----------
    scores : ndarray, shape (N,)
        The monitor's calibrated scores.
    accepted : ndarray of bool, shape (N,)
        Its verdicts (over the whole log).
    threshold : float
        Its trained threshold.
    log_thresholds : ndarray, shape (N,), optional
        The thresholds the verdicts used where the monitor self-calibrates.
    accepted_causal : ndarray of bool, shape (N,), optional
        The verdicts a causal run uses, where they differ in kind (a running fit).
    accepted_trained : ndarray of bool, shape (N,), optional
        What the trained threshold alone would accept, where the verdicts used another.
    """
    s = np.asarray(scores, dtype=np.float64)
    acc = np.asarray(accepted, dtype=bool)
    q = np.quantile(s, [0.5, 0.9, 0.99, 1.0]) if s.size else np.full(4, np.nan)
    out: dict[str, Any] = {
        "frames": int(acc.size),
        "accepted": int(acc.sum()),
        "accepted_share": float(acc.mean()) if acc.size else 0.0,
        "threshold": float(threshold),
        "score_quantiles": {"p50": float(q[0]), "p90": float(q[1]), "p99": float(q[2]), "max": float(q[3])},
    }
    if log_thresholds is not None:
        out["log_threshold"] = float(np.min(log_thresholds)) if np.size(log_thresholds) else float(threshold)
    if accepted_trained is not None:
        trained = np.asarray(accepted_trained, dtype=bool)
        out["accepted_trained"] = int(trained.sum())
        out["accepted_share_trained"] = float(trained.mean()) if trained.size else 0.0
    if accepted_causal is not None:
        causal = np.asarray(accepted_causal, dtype=bool)
        out["accepted_causal"] = int(causal.sum())
        out["accepted_share_causal"] = float(causal.mean()) if causal.size else 0.0
    return out


def empty_gate_line(name: str, summary: dict[str, Any], min_share: float = EMPTY_GATE_SHARE) -> str | None:
    """One line where gate ``name`` accepted less than ``min_share`` of the log, or where only self-calibration made
    it accept more (``summary`` from :func:`gate_summary`); None otherwise."""
    q = summary["score_quantiles"]
    scores = f"median {q['p50']:.3f}, 90th percentile {q['p90']:.3f}, 99th {q['p99']:.3f}, max {q['max']:.3f}"
    trained_share = summary.get("accepted_share_trained", summary["accepted_share"])
    if summary["accepted_share"] >= min_share:
        if trained_share >= min_share:
            return None
        return (
            f"monitor {name!r} at its trained threshold {summary['threshold']:.3f} would accept "
            f"{summary['accepted_trained']} of {summary['frames']} matches ({trained_share:.1%}): its scores on this "
            f"log ({scores}) lie lower than on its training routes; self-calibrated to threshold "
            f"{summary['log_threshold']:.3f} it accepts {summary['accepted']} ({summary['accepted_share']:.1%}). "
            "Check its fix precision where ground truth exists; a monitor trained on routes like this one needs no "
            "such shift"
        )
    used = summary.get("log_threshold", summary["threshold"])
    at = f"threshold {used:.3f}"
    if "log_threshold" in summary and used != summary["threshold"]:
        at += f" (self-calibrated from {summary['threshold']:.3f})"
    where = "every score lies below it" if q["max"] < used else "few scores reach it"
    return (
        f"monitor {name!r} accepted {summary['accepted']} of {summary['frames']} matches "
        f"({summary['accepted_share']:.1%}) at {at}; its scores on this log: {scores}: {where}. Policies that gate "
        "on it get (almost) no fixes: train the monitor on routes like this one (vprfuse train), or retrain it with a "
        "lower --target-precision, or compare policies that need no gate (topo+graph, robust:cauchy)"
    )


def empty_gate_lines(gates: dict[str, dict[str, Any]], min_share: float = EMPTY_GATE_SHARE) -> list[str]:
    """:func:`empty_gate_line` of every gate in ``gates`` (name to :func:`gate_summary`) that needs one."""
    lines = (empty_gate_line(name, summary, min_share) for name, summary in gates.items())
    return [line for line in lines if line]
