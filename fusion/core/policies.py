"""Every localization policy, one record each: which back end runs it, which fixes it uses and how it trusts them.

A policy answers, for :func:`vprfuse.fusion.core.localize.localize`:

* which back end solves it (``backend``): the factor graph, the EKF, HoQ as a graph, the paper's exact HoQ, or the
  topometric Bayes filter on the route (alone, or feeding the graph);
* which frames' VPR fixes it uses (``gate``: a verdict key of :attr:`VPRObservations.verdicts`, or every frame);
* how much each used fix is trusted (``weighting``: the monitor's probability for ``soft``; ``kernel``: an
  M-estimator; ``solver``: Levenberg-Marquardt or GNC; ``chi2``/``rts`` for the EKF);
* in which modes it can run (``modes``): ``"smooth"`` may use the whole log, ``"causal"`` only data up to each
  frame. A policy that is causal by construction also answers a ``"smooth"`` request (a causal estimate uses no
  more than it may); a smooth-only policy cannot answer a ``"causal"`` one.

Gates use one vocabulary: ``"monitor"`` (the primary integrity monitor), ``"svm"``, ``"np"``, ``"nr"`` (the
paper's baselines), ``"oracle"`` (ground-truth labels) and ``"vpr"`` (accept everything). The paper's names for
them (Ours, SVM, N_P, N_R) are display labels only.

Adding a policy is one entry in :data:`POLICIES` (plus back-end code when the back end is new).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from vprfuse.errors import ConfigError, DataError
from vprfuse.fusion.core.observations import VPRObservations

__all__ = [
    "DEFAULT_KERNEL_PARAMS",
    "GATES",
    "GATE_LABELS",
    "MODES",
    "POLICIES",
    "REDESCENDING",
    "Policy",
    "available_policies",
    "get_policy",
    "policy_set",
]

Backend = Literal["graph", "ekf", "hoq", "hoq-reference", "topo", "topo-graph"]
Kernel = Literal["huber", "cauchy", "dcs", "gm", "tukey"]
Solver = Literal["lm", "gnc"]
Weighting = Literal["none", "inflate", "mixture"]
Mode = Literal["smooth", "causal"]

MODES: tuple[str, ...] = ("smooth", "causal")

#: Verdict keys a policy may gate on.
GATES: tuple[str, ...] = ("vpr", "monitor", "svm", "np", "nr", "oracle")

#: The paper's names for the gates (table headings).
GATE_LABELS: dict[str, str] = {"vpr": "VPR", "np": "N_P", "nr": "N_R", "svm": "SVM", "monitor": "Ours"}

#: Kernels that redescend (an outlier's influence goes to zero): they lock in wrong decisions when started far from
#: the answer, so the graph back end first solves with Cauchy and refines from there.
REDESCENDING: frozenset[str] = frozenset({"dcs", "gm", "tukey"})

#: Default kernel widths, in whitened units (residual / sigma): the usual 95 %-efficiency constants for Huber and
#: Tukey, 1 for Cauchy, Geman-McClure and DCS.
DEFAULT_KERNEL_PARAMS: dict[str, float] = {"huber": 1.345, "cauchy": 1.0, "dcs": 1.0, "gm": 1.0, "tukey": 4.685}

_BOTH = frozenset(MODES)
_CAUSAL = frozenset({"causal"})
_SMOOTH = frozenset({"smooth"})


@dataclass(frozen=True)
class Policy:
    """How one policy selects, weights and solves the VPR fixes.

    Parameters
    ----------
    name : str
        Registry name, e.g. ``"gated+cauchy"``.
    backend : {"graph", "ekf", "hoq", "hoq-reference", "topo", "topo-graph"}
        The localizer that runs it.
    gate : str or None
        Verdict key whose accepted frames give fixes (one of :data:`GATES`); ``None`` uses every frame's fix.
    kernel : str or None
        Graph back end: M-estimator on the fix factors (never on odometry); ``None`` is Gaussian.
    weighting : {"none", "inflate", "mixture"}
        How the monitor's probability p shapes a fix (``soft`` policies). For the topometric policies any value
        but ``"none"`` means the filter reads p: on accepted matches it replaces the distance vector's own share
        near the best match (:func:`~vprfuse.fusion.core.topo.measurement_ratios`).
    solver : {"lm", "gnc"}
        Graph back end: Levenberg-Marquardt or graduated non-convexity (TLS).
    chi2 : bool
        A gated fix must also pass a chi-square test: EKF back end, the innovation gate; graph back end, agreement
        with the robust trajectory (smooth) or the odometry prediction (causal), ``GraphConfig.chi2_probability``.
    rts : bool
        EKF back end: run the RTS smoother after the forward pass.
    odometry_bias : bool
        Graph back end, causal mode: also estimate the odometry's bias (:mod:`~vprfuse.fusion.core.odometry_bias`)
        unless ``GraphConfig.odometry_bias`` says otherwise. Only ``topo+graph`` does by default: its fixes are the
        filter's confident positions, while a Gaussian gate's wrong fixes can pass themselves off as a bias.
    modes : frozenset of str
        Modes the back end implements for this policy.
    sets : frozenset of str
        Named lists the policy belongs to: ``"compare"`` (``vprfuse compare``'s default), ``"demo"`` (``vprfuse
        demo``), ``"stress"`` (the graph and topometric policies the stress matrix ranks,
        :mod:`vprfuse.fusion.evaluation.stress`), ``"long"`` (what the demo's long-route step compares).
    description : str
        One line for listings.
    """

    name: str
    backend: Backend = "graph"
    gate: str | None = None
    kernel: Kernel | None = None
    weighting: Weighting = "none"
    solver: Solver = "lm"
    chi2: bool = False
    rts: bool = False
    odometry_bias: bool = False
    modes: frozenset[str] = _BOTH
    sets: frozenset[str] = frozenset()
    description: str = ""

    def __post_init__(self) -> None:
        if self.gate is not None and self.gate not in GATES:
            raise ValueError(f"policy {self.name!r}: gate {self.gate!r} is not one of {GATES}")
        if not self.modes or not self.modes <= _BOTH:
            raise ValueError(f"policy {self.name!r}: modes {set(self.modes)} must be a non-empty subset of {MODES}")

    @property
    def needs_probability(self) -> bool:
        """True where the policy reads the monitor's probability (``soft``)."""
        return self.weighting != "none"

    @property
    def uses_monitor(self) -> bool:
        """True where a monitor decides which fixes are used or how much they are trusted (not the oracle)."""
        return self.needs_probability or self.gate in ("monitor", "svm", "np", "nr")

    @property
    def needs_monitor(self) -> bool:
        """True where the policy reads the primary integrity monitor (its gate or its probability): ``--monitor``."""
        return self.needs_probability or self.gate == "monitor"

    @property
    def needs_query_ground_truth(self) -> bool:
        """True where the policy's fixes are chosen by the query's ground truth (the oracles)."""
        return self.gate == "oracle"

    @property
    def gaussian_fixes(self) -> bool:
        """True where the fixes enter a plain least-squares graph (graph back end, no kernel, no weighting, LM): the
        policy whose answer :func:`~vprfuse.fusion.core.problem.fixes_outside_bound` checks."""
        return self.backend == "graph" and self.kernel is None and self.weighting == "none" and self.solver == "lm"

    @property
    def verdict_key(self) -> str:
        """The verdicts its fixes went through (``"vpr"`` when ungated), for scoring the fixes it used."""
        return self.gate or "vpr"

    def run_mode(self, mode: str) -> str:
        """The mode the back end runs for a request of ``mode``.

        Raises
        ------
        ConfigError
            ``mode`` unknown, or ``"causal"`` asked of a smooth-only policy.
        """
        if mode not in MODES:
            raise ConfigError(f"mode must be 'smooth' or 'causal', got {mode!r}")
        if mode in self.modes:
            return mode
        if mode == "smooth":
            return "causal"  # causal by construction: it uses no more data than smoothing may
        raise ConfigError(f"policy {self.name!r} runs in smooth mode only; it has no causal form")

    def probability(self, obs: VPRObservations) -> np.ndarray | None:
        """The monitor's probability per frame, shape (N,), where this policy reads it; None where it does not.

        Raises
        ------
        DataError
            The policy reads the probability and ``obs`` has none.
        """
        if not self.needs_probability:
            return None
        if obs.probability is None:
            raise DataError(f"policy {self.name!r}: observations have no 'probability' (the monitor's P(in tol))")
        return obs.probability

    def verified(self, obs: VPRObservations) -> np.ndarray | None:
        """Frames whose match the monitor accepts, shape (N,) bool; None where this policy does not read it.

        The ``"monitor"`` gate's verdicts where ``obs`` has them, else ``probability >= 0.5``.
        """
        p = self.probability(obs)
        if p is None:
            return None
        if "monitor" in obs.verdicts:
            return np.asarray(obs.verdicts["monitor"], dtype=bool).copy()
        return p >= 0.5

    def fix_mask(self, obs: VPRObservations) -> np.ndarray:
        """Frames whose VPR fix this policy uses, shape (N,) bool.

        Raises
        ------
        DataError
            The policy's gate has no verdicts in ``obs``, or a ``soft`` policy finds no probability.
        """
        n = len(obs)
        self.probability(obs)
        if self.gate is None:
            return np.ones(n, dtype=bool)
        if self.gate not in obs.verdicts:
            raise DataError(
                f"policy {self.name!r}: observations have no verdicts[{self.gate!r}]; "
                f"available gates: {sorted(obs.verdicts)}"
            )
        return obs.verdicts[self.gate].copy()

    def anchor_mask(self, obs: VPRObservations) -> np.ndarray:
        """Frames that may start the trajectory (the first one is the anchor), shape (N,) bool.

        For gated and robust policies these are the used fixes. A ``soft`` policy uses every fix, but a fix the
        monitor doubts (p < 0.5, or rejected by the ``"monitor"`` gate when present) does not start the
        trajectory: frames before the first trusted fix are reported as not localized.
        """
        mask = self.fix_mask(obs)
        trusted = self.verified(obs)
        return mask if trusted is None else mask & trusted

    def fix_sigma_m(self, obs: VPRObservations, sigma_m: float, min_probability: float) -> np.ndarray:
        """Per-frame fix standard deviation before any iterative reweighting, shape (N,), metres.

        ``inflate`` and ``mixture`` both start from sigma / p (p floored at ``min_probability``); the graph back end
        then refines ``mixture`` weights by EM.
        """
        sig = np.full(len(obs), float(sigma_m))
        if self.needs_probability:
            assert obs.probability is not None
            sig = sig / np.clip(obs.probability, min_probability, 1.0)
        return sig


def _registry() -> list[Policy]:
    cmp, demo, stress = frozenset({"compare"}), frozenset({"demo"}), frozenset({"stress"})
    long = frozenset({"long"})
    both = cmp | demo
    reg = [
        Policy("ungated", sets=both | stress, description="every VPR fix, Gaussian"),
        Policy(
            "gated",
            gate="monitor",
            chi2=True,
            sets=both | stress | long,
            description="fixes the integrity monitor accepts that agree with the trajectory (chi-square), Gaussian",
        ),
        Policy(
            "gated:plain",
            gate="monitor",
            sets=stress,
            description="every fix the integrity monitor accepts, Gaussian (no chi-square test)",
        ),
        Policy(
            "soft",
            weighting="mixture",
            sets=both | stress,
            description="every fix; inlier/outlier mixture weighted by the monitor's p",
        ),
        Policy("soft:mixture", weighting="mixture", description="alias of soft (EM over an inlier/outlier mixture)"),
        Policy("soft:inflate", weighting="inflate", description="every fix with sigma inflated by 1/p"),
        Policy("robust:huber", kernel="huber", sets=stress, description="every fix with a huber kernel, no monitor"),
        Policy(
            "robust:cauchy",
            kernel="cauchy",
            sets=both | stress,
            description="every fix with a cauchy kernel, no monitor",
        ),
        Policy("robust:dcs", kernel="dcs", sets=stress, description="every fix with a dcs kernel, no monitor"),
        Policy("robust:gm", kernel="gm", sets=stress, description="every fix with a gm kernel, no monitor"),
        Policy("robust:tukey", kernel="tukey", sets=stress, description="every fix with a tukey kernel, no monitor"),
        Policy(
            "gnc",
            solver="gnc",
            modes=_SMOOTH,
            sets=both | stress,
            description="every fix, GNC-TLS, odometry as inliers",
        ),
        Policy(
            "gated+cauchy",
            gate="monitor",
            kernel="cauchy",
            sets=demo | stress | long,
            description="monitor gate, then a Cauchy kernel",
        ),
        Policy(
            "gated+gnc",
            gate="monitor",
            solver="gnc",
            modes=_SMOOTH,
            sets=stress,
            description="monitor gate, then GNC-TLS",
        ),
        Policy(
            "svm",
            gate="svm",
            chi2=True,
            sets=demo,
            description="fixes the SVM baseline accepts, Gaussian (chi-square, as gated)",
        ),
        Policy(
            "np",
            gate="np",
            chi2=True,
            sets=demo,
            description="fixes under the naive precision-matched threshold N_P (chi-square, as gated)",
        ),
        Policy(
            "nr",
            gate="nr",
            chi2=True,
            sets=demo,
            description="fixes under the naive recall-matched threshold N_R (chi-square, as gated)",
        ),
        Policy(
            "hoq",
            backend="hoq",
            gate="monitor",
            modes=_CAUSAL,
            sets=both | long,
            description="HoQ as a graph: the best verified fix of the last 1.5 m plus odometry",
        ),
        Policy(
            "hoq-reference",
            backend="hoq-reference",
            gate="monitor",
            modes=_CAUSAL,
            sets=both,
            description="the paper's History-of-Queries exactly as the authors' code computes it",
        ),
    ]
    ekf = (
        ("ekf-ungated", "vpr", False, "EKF, every fix"),
        ("ekf-gated", "monitor", False, "EKF, fixes the monitor accepts"),
        ("ekf-chi2", "vpr", True, "EKF, fixes that pass a chi-square innovation gate"),
        ("ekf-gated+chi2", "monitor", True, "EKF, the monitor's gate and the chi-square gate"),
        ("ekf-oracle", "oracle", False, "EKF, only the truly in-tolerance fixes (ground truth)"),
    )
    for name, gate, chi2, text in ekf:
        base_sets = {"ekf-gated": cmp, "ekf-gated+chi2": long}.get(name, frozenset())
        reg.append(Policy(name, backend="ekf", gate=gate, chi2=chi2, modes=_CAUSAL, sets=base_sets, description=text))
        rts_sets = demo if name == "ekf-gated+chi2" else frozenset()
        reg.append(
            Policy(
                f"{name}+rts",
                backend="ekf",
                gate=gate,
                chi2=chi2,
                rts=True,
                modes=_SMOOTH,
                sets=rts_sets,
                description=f"{text}, RTS-smoothed",
            )
        )
    reg += [
        Policy(
            "topo",
            backend="topo",
            weighting="mixture",
            sets=both | stress | long,
            description="Bayes filter / forward-backward over the route's arc length; monitor's p on accepted matches",
        ),
        Policy(
            "topo:vpr",
            backend="topo",
            sets=stress,
            description="the topometric filter with every frame weighted alike (no monitor)",
        ),
        Policy(
            "topo+graph",
            backend="topo-graph",
            weighting="mixture",
            kernel="cauchy",
            odometry_bias=True,
            sets=both | long,
            description="the topometric filter's confident positions as Cauchy fixes in the graph (2-D pose)",
        ),
        Policy(
            "oracle",
            gate="oracle",
            sets=both | stress | long,
            description="only the truly in-tolerance fixes (ground truth)",
        ),
    ]
    return reg


#: Name -> policy, in display order.
POLICIES: dict[str, Policy] = {p.name: p for p in _registry()}


def available_policies() -> list[str]:
    """Every policy name, in registry (display) order."""
    return list(POLICIES)


def policy_set(name: str, mode: str | None = None) -> tuple[str, ...]:
    """The policies of a named list (``"compare"``, ``"demo"``, ``"stress"``) in display order that run in ``mode``."""
    return tuple(
        p.name for p in POLICIES.values() if name in p.sets and (mode is None or mode == "smooth" or mode in p.modes)
    )


def get_policy(policy: str | Policy) -> Policy:
    """The policy called ``policy`` (a :class:`Policy` is returned as it is).

    Raises
    ------
    ConfigError
        Unknown name.
    """
    if isinstance(policy, Policy):
        return policy
    if policy in POLICIES:
        return POLICIES[policy]
    raise ConfigError(f"unknown policy {policy!r}; choose from: {', '.join(POLICIES)}")
