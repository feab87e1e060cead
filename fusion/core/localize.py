"""One entry point for every localizer: :func:`localize` looks the policy up and runs its back end."""

from __future__ import annotations

import time
from collections.abc import Callable

from vprfuse.errors import ConfigError
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.observations import Estimate, VPRObservations
from vprfuse.fusion.core.policies import Policy, get_policy

__all__ = ["LocalizerConfig", "localize"]


def _graph(obs: VPRObservations, policy: Policy, mode: str, config: LocalizerConfig) -> Estimate:
    from vprfuse.fusion.core.graph import localize_graph

    return localize_graph(obs, policy, mode, config)


def _ekf(obs: VPRObservations, policy: Policy, mode: str, config: LocalizerConfig) -> Estimate:
    from vprfuse.fusion.core.kalman import localize_ekf

    return localize_ekf(obs, policy, config)


def _hoq(obs: VPRObservations, policy: Policy, mode: str, config: LocalizerConfig) -> Estimate:
    from vprfuse.fusion.core.hoq_graph import localize_hoq_graph

    return localize_hoq_graph(obs, policy, config)


def _hoq_reference(obs: VPRObservations, policy: Policy, mode: str, config: LocalizerConfig) -> Estimate:
    from vprfuse.fusion.core.hoq import localize_hoq_reference

    est = localize_hoq_reference(obs, policy.verdict_key, config.hoq.history_m, config.hoq.start_m)
    est.policy = policy.name
    return est


def _topo(obs: VPRObservations, policy: Policy, mode: str, config: LocalizerConfig) -> Estimate:
    from vprfuse.fusion.core.topo import localize_topo

    return localize_topo(obs, policy, mode, config)


def _topo_graph(obs: VPRObservations, policy: Policy, mode: str, config: LocalizerConfig) -> Estimate:
    from vprfuse.fusion.core.topo_graph import localize_topo_graph

    return localize_topo_graph(obs, policy, mode, config)


#: Back end name -> runner. A new back end is one function here and its module.
BACKENDS: dict[str, Callable[[VPRObservations, Policy, str, LocalizerConfig], Estimate]] = {
    "graph": _graph,
    "ekf": _ekf,
    "hoq": _hoq,
    "hoq-reference": _hoq_reference,
    "topo": _topo,
    "topo-graph": _topo_graph,
}


def localize(
    obs: VPRObservations, policy: str | Policy, mode: str = "smooth", config: LocalizerConfig | None = None
) -> Estimate:
    """Localize one query traverse with a policy.

    Parameters
    ----------
    obs : VPRObservations
        Odometry, VPR matches and the monitors' verdicts/probability for N query frames.
    policy : str or Policy
        A name of :func:`~vprfuse.fusion.core.policies.available_policies`, or a :class:`Policy` record.
    mode : {"smooth", "causal"}
        ``"smooth"`` may use the whole log; ``"causal"`` only data up to each frame. A policy that is causal by
        construction (HoQ, the EKF without ``+rts``) answers a smooth request causally; a smooth-only one (GNC,
        ``+rts``) refuses a causal request.
    config : LocalizerConfig, optional

    Returns
    -------
    Estimate
        ``mode`` is the mode that ran; ``info["gate"]`` the verdicts the fixes went through and ``info["wall_s"]``
        the time taken.

    Raises
    ------
    ConfigError
        Unknown policy or mode, a causal request of a smooth-only policy, a bad config field.
    DataError
        The policy's gate or probability is missing from ``obs``.
    """
    if not isinstance(obs, VPRObservations):
        raise ConfigError(
            f"localize: argument 'obs' must be VPRObservations (vprfuse.observe), got {type(obs).__name__}"
        )
    pol = get_policy(policy)
    run_mode = pol.run_mode(mode)
    config = LocalizerConfig() if config is None else config
    if not isinstance(config, LocalizerConfig):
        raise ConfigError(f"localize: argument 'config' must be a LocalizerConfig, got {type(config).__name__}")
    config.validate()
    t0 = time.perf_counter()
    est = BACKENDS[pol.backend](obs.for_mode(run_mode), pol, run_mode, config)
    est.info.setdefault("wall_s", time.perf_counter() - t0)
    # which verdicts the fixes went through, so fix precision/recall is scored against the right gate
    est.info.setdefault("gate", pol.verdict_key)
    est.policy = pol.name
    est.mode = run_mode
    return est
