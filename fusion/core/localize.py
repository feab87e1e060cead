"""One entry point for every localizer, selected by policy name: factor graph, Kalman filter or HoQ."""

from __future__ import annotations

import time

from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.observations import Estimate, VPRObservations

#: The default set compared by ``vprfuse compare`` (the best robust kernel is resolved per run).
DEFAULT_COMPARE = ("ungated", "gated", "soft", "robust:cauchy", "gnc", "hoq", "hoq-reference", "ekf-gated", "oracle")


def available_policies() -> list[str]:
    """Every policy name :func:`localize_any` accepts."""
    from vprfuse.fusion.core.graph import available_policies as graph_policies
    from vprfuse.fusion.core.kalman import EKF_POLICIES

    names = list(graph_policies()) + ["hoq-reference"]
    for p in EKF_POLICIES:
        names += [p, f"{p}+rts"]
    return sorted(dict.fromkeys(names))


def check_policy(policy: str) -> None:
    """Raise :class:`VprfuseError` unless :func:`localize_any` knows ``policy`` (cheap: callers check up front)."""
    from vprfuse.fusion.core.kalman import EKF_POLICIES
    from vprfuse.fusion.core.policies import get_policy

    if policy == "hoq-reference" or policy.removesuffix("+rts") in EKF_POLICIES:
        return
    try:
        get_policy(policy)
    except VprfuseError:
        raise VprfuseError(f"unknown policy {policy!r}; choose from: {', '.join(available_policies())}") from None


def localize_any(obs: VPRObservations, policy: str, mode: str = "smooth") -> Estimate:
    """Run the localizer a policy name stands for.

    Parameters
    ----------
    obs : VPRObservations
    policy : str
        A graph policy (``"gated"``, ``"robust:cauchy"``, ``"hoq"``, ...), an EKF policy (``"ekf-gated"``, with
        ``+rts`` for the smoothed version), or ``"hoq-reference"`` (the paper's exact HoQ).
    mode : {"smooth", "causal"}
        For graph policies; HoQ policies are causal by construction, EKF policies are causal unless ``+rts``.
    """
    if mode not in ("smooth", "causal"):
        raise VprfuseError(f"--mode must be 'smooth' or 'causal', got {mode!r}")
    check_policy(policy)
    t0 = time.perf_counter()
    if policy == "hoq-reference":
        from vprfuse.fusion.core.hoq import localize_hoq_reference

        est = localize_hoq_reference(obs, gate="monitor")
        gate = "monitor"
    elif policy.startswith("ekf-"):
        from vprfuse.fusion.core.kalman import EKF_POLICIES, localize_ekf

        est = localize_ekf(obs, policy=policy)
        gate = EKF_POLICIES[policy.removesuffix("+rts")].gate
    else:
        from vprfuse.fusion.core.graph import localize
        from vprfuse.fusion.core.policies import get_policy

        est = localize(obs, policy=policy, mode="causal" if policy == "hoq" else mode)
        gate = get_policy(policy).gate or "vpr"
    est.info.setdefault("wall_s", time.perf_counter() - t0)
    # which verdicts the fixes went through, so fix precision/recall is scored against the right gate
    est.info.setdefault("gate", gate)
    est.policy = est.policy or policy
    return est
