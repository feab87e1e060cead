"""Gating policies for the factor-graph localizer: which VPR fixes enter the graph, and how they are weighted.

A policy is a small immutable strategy object. It answers three questions for :func:`vprfuse.fusion.core.graph.localize`:

* which frames' fixes are used (:meth:`Policy.fix_mask`, from a gate's verdicts or every frame);
* how much each used fix is trusted (:meth:`Policy.fix_sigma_m`, the monitor's probability for ``soft``);
* how the graph is solved (``kernel``: an M-estimator on the fixes; ``solver``: Levenberg–Marquardt, GNC or HoQ).

Policies are looked up by name in :data:`POLICIES`; :func:`get_policy` also parses ``hoq:<gate>`` (HoQ with any
gate, as the paper's Experiment 2 runs it for every method).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from vprfuse.errors import VprfuseError
from vprfuse.fusion.core.observations import VPRObservations

Kernel = Literal["huber", "cauchy", "dcs", "gm", "tukey"]
Solver = Literal["lm", "gnc", "hoq"]
Weighting = Literal["none", "inflate", "mixture"]

#: Kernels that redescend (an outlier's influence goes to zero): they lock in wrong decisions when started far from
#: the answer, so the localizer first solves with Cauchy and refines from there (library-facts §3.3, point 3).
REDESCENDING: frozenset[str] = frozenset({"dcs", "gm", "tukey"})

#: Default kernel widths, in whitened units (residual / sigma): the usual 95 %-efficiency constants for Huber and
#: Tukey, 1 for Cauchy, Geman–McClure and DCS (Phi = 1, as in library-facts §3.2).
DEFAULT_KERNEL_PARAMS: dict[str, float] = {"huber": 1.345, "cauchy": 1.0, "dcs": 1.0, "gm": 1.0, "tukey": 4.685}


@dataclass(frozen=True)
class Policy:
    """How one policy selects, weights and solves the VPR fixes.

    Parameters
    ----------
    name : str
        Registry name, e.g. ``"gated+cauchy"``.
    gate : str or None
        Verdict key of :attr:`VPRObservations.verdicts` whose accepted frames give fixes; ``None`` uses every
        frame's fix (``ungated``, ``robust:*``, ``gnc``, ``soft``).
    kernel : str or None
        M-estimator applied to the fix factors (never to odometry); ``None`` is Gaussian.
    weighting : {"none", "inflate", "mixture"}
        ``soft`` policies only: how the monitor's probability p shapes a fix (see :func:`vprfuse.fusion.core.graph.localize`).
    solver : {"lm", "gnc", "hoq"}
        Batch/incremental Levenberg–Marquardt, graduated non-convexity (TLS), or the HoQ sub-graph.
    description : str
        One line for listings.
    """

    name: str
    gate: str | None = None
    kernel: Kernel | None = None
    weighting: Weighting = "none"
    solver: Solver = "lm"
    description: str = ""

    @property
    def needs_probability(self) -> bool:
        """True where the policy reads the monitor's probability (``soft``)."""
        return self.weighting != "none"

    def fix_mask(self, obs: VPRObservations) -> np.ndarray:
        """Frames whose VPR fix this policy puts in the graph, shape (N,) bool.

        Raises
        ------
        VprfuseError
            The policy's gate has no verdicts in ``obs``, or a ``soft`` policy finds no probability.
        """
        n = len(obs)
        if self.needs_probability and obs.probability is None:
            raise VprfuseError(f"policy {self.name!r}: observations have no 'probability' (the monitor's P(in tol))")
        if self.gate is None:
            return np.ones(n, dtype=bool)
        if self.gate not in obs.verdicts:
            raise VprfuseError(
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
        if self.needs_probability:
            assert obs.probability is not None
            trusted = obs.probability >= 0.5
            if "monitor" in obs.verdicts:
                trusted = obs.verdicts["monitor"]
            mask = mask & trusted
        return mask

    def fix_sigma_m(self, obs: VPRObservations, sigma_m: float, min_probability: float) -> np.ndarray:
        """Per-frame fix standard deviation before any iterative reweighting, shape (N,), metres.

        ``inflate`` and ``mixture`` both start from sigma / p (p floored at ``min_probability``): ``mixture`` then
        refines the weights by EM in :func:`vprfuse.fusion.core.graph.localize`.
        """
        sig = np.full(len(obs), float(sigma_m))
        if self.needs_probability:
            assert obs.probability is not None
            sig = sig / np.clip(obs.probability, min_probability, 1.0)
        return sig


def _registry() -> dict[str, Policy]:
    reg: list[Policy] = [
        Policy("ungated", description="every VPR fix, Gaussian"),
        Policy("gated", gate="monitor", description="fixes the integrity monitor accepts, Gaussian"),
        Policy(
            "soft", weighting="mixture", description="every fix; inlier/outlier mixture weighted by the monitor's p"
        ),
        Policy("soft:mixture", weighting="mixture", description="alias of soft (EM over an inlier/outlier mixture)"),
        Policy("soft:inflate", weighting="inflate", description="every fix with sigma inflated by 1/p"),
        Policy("gnc", solver="gnc", description="every fix, GNC-TLS with odometry as known inliers"),
        Policy("gated+cauchy", gate="monitor", kernel="cauchy", description="monitor gate, then a Cauchy kernel"),
        Policy("gated+gnc", gate="monitor", solver="gnc", description="monitor gate, then GNC-TLS"),
        Policy("svm", gate="svm", description="fixes the SVM baseline accepts, Gaussian"),
        Policy("np", gate="np", description="fixes under the naive precision-matched threshold N_P, Gaussian"),
        Policy("nr", gate="nr", description="fixes under the naive recall-matched threshold N_R, Gaussian"),
        Policy("oracle", gate="oracle", description="only the truly in-tolerance fixes (ground truth), Gaussian"),
        Policy("hoq", gate="monitor", solver="hoq", description="HoQ sub-graph: best verified fix in the history"),
    ]
    for k in DEFAULT_KERNEL_PARAMS:
        reg.append(Policy(f"robust:{k}", kernel=k, description=f"every fix with a {k} kernel, no monitor"))  # type: ignore[arg-type]
    return {p.name: p for p in reg}


#: Name -> policy. ``hoq:<gate>`` names (e.g. ``"hoq:svm"``, ``"hoq:vpr"``) are built on demand by :func:`get_policy`.
POLICIES: dict[str, Policy] = _registry()


def available_policies() -> list[str]:
    """Registered policy names, in registry order."""
    return list(POLICIES)


def get_policy(name: str) -> Policy:
    """The policy called ``name``; ``hoq:<gate>`` gives HoQ on verdict key ``<gate>``.

    Raises
    ------
    VprfuseError
        Unknown name.
    """
    if name in POLICIES:
        return POLICIES[name]
    if name.startswith("hoq:") and len(name) > 4:
        return Policy(name, gate=name[4:], solver="hoq", description=f"HoQ sub-graph on gate {name[4:]!r}")
    raise VprfuseError(f"policy: unknown name {name!r}; expected one of {available_policies()} or 'hoq:<gate>'")
