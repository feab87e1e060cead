"""Settings of every localizer, in one object: :class:`LocalizerConfig`. Units: metres, radians, seconds.

The parts every back end shares (the odometry noise model and the VPR fix sigma) sit at the top level; each back
end's own settings in a section (``graph``, ``ekf``, ``hoq``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.stats import chi2 as _chi2

from vprfuse.errors import ConfigError
from vprfuse.fusion.core.noise import OdometryNoise
from vprfuse.fusion.core.observations import VPRObservations
from vprfuse.fusion.core.policies import DEFAULT_KERNEL_PARAMS

__all__ = ["EKFConfig", "GraphConfig", "HoQConfig", "LocalizerConfig", "OdometryNoise", "TopoConfig"]


def _number(
    section: str,
    name: str,
    v: object,
    low: float,
    low_open: bool = False,
    high: float = math.inf,
    high_open: bool = False,
) -> None:
    """Raise :class:`~vprfuse.errors.ConfigError` unless ``v`` is a finite number in the given range."""
    ok = False
    if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v):
        ok = bool((v > low if low_open else v >= low) and (v < high if high_open else v <= high))
    if not ok:
        left, right = "(" if low_open else "[", ")" if high_open else "]"
        hi = "inf)" if math.isinf(high) else f"{high:g}{right}"
        raise ConfigError(f"config: {section} field '{name}' must be a number in {left}{low:g}, {hi}, got {v!r}")


@dataclass(frozen=True)
class GraphConfig:
    """Settings of the factor-graph back end (:mod:`vprfuse.fusion.core.graph`).

    Parameters
    ----------
    fix_factor : {"position", "pose"}
        The factor of a VPR fix: ``"position"``, ``PoseTranslationPrior2D`` (default); ``"pose"``,
        ``PriorFactorPose2`` with ``fix_yaw_sigma_rad``.
    fix_yaw_sigma_rad : float
        Yaw sigma of a full-pose fix (and of HoQ's fix prior), rad.
    heading_prior_sigma_rad : float
        Yaw sigma of the weak prior on the anchor frame, rad.
    anchor_position_sigma_m : float
        Position sigma of the weak prior on the anchor frame, m.
    kernel_params : dict
        M-estimator widths (whitened units) by kernel name.
    soft_min_probability : float
        Floor on the monitor probability p before a soft policy's fix sigma / p.
    mixture_outlier_sigma_m : float
        Sigma of the outlier component of ``soft:mixture``, m.
    mixture_iterations : int
        EM iterations of ``soft:mixture`` at most.
    mixture_tol : float
        EM of ``soft:mixture`` stops when no responsibility changes by more than this.
    gnc_inlier_probability : float
        GNC inlier threshold as a chi-square probability (0.99 matches GNC's default).
    chi2_probability : float
        Policies with ``chi2`` (the gated Gaussian ones: ``gated``, ``svm``, ``np``, ``nr``) keep a gated fix only
        where it lies within this chi-square region (df = 2) of its noise about the trajectory: in smooth mode the
        Cauchy solution over the gated fixes, in causal mode the odometry prediction (innovation test). A gate at
        0.97 precision still passes clusters of aliased fixes tens of metres off, which a Gaussian solve follows.
    chi2_window : int
        Causal mode, ``chi2`` policies: a fix is rejected only while no more than half of the last this many gated
        fixes failed the test (once most fail, the estimate may be what is wrong). Smooth mode drops no fix where
        more than half would fail.
    chi2_min_agreeing : int
        Causal mode, ``chi2`` policies: a fix is rejected only once this many of the last ``chi2_window`` gated
        fixes passed (an estimate no fix has confirmed is no reference). Chosen on the graph tests' synthetic log and
        the Nordland route: 0 let Nordland's early wrong estimate reject right fixes, 10 let a wrong fix through.
    max_iterations : int
        Levenberg-Marquardt iterations at most.
    relative_error_tol : float
        Levenberg-Marquardt stops when the error's relative decrease is below this.
    ordering : {"METIS", "COLAMD"}
        Elimination ordering of the batch solve. METIS, because COLAMD overflows the stack near 100k poses.
    diagonal_damping : bool
        Marquardt's damping (lambda times the Hessian's diagonal) instead of GTSAM's lambda I. On a Gaussian graph
        full of wrong fixes the default stops at an objective tens of times above the one this reaches; off by
        default, as on robust graphs it may end in a worse minimum (``benchmarks/nordland_route --solve-further``).
    backfill : bool
        Smooth mode: frames before the anchor (the first used fix) get the anchor's posterior carried back along the
        odometry, instead of being left not localized. Off by default: it is only as good as the odometry's noise
        model, and on a real log (TUC Corridor) 33 keyframes carried back were 8.8 m off where their sigma said 2.7.
    init : {"auto", "causal", "forward", "dead_reckoning"}
        Where the smooth-mode solve starts. ``causal``: the policy's own causal solution (a smooth-only
        policy: its gate's fixes in a causal pass under a Cauchy kernel); ``forward``: that Cauchy pass with one fix
        per ``warm_start_fix_spacing_m``; ``dead_reckoning``: odometry from the anchor; ``auto``: solve from ``causal``
        and from ``dead_reckoning`` and keep the lower final objective (twice the cost). The solve never ends above
        its start. Default ``causal``.
    warm_start_fix_spacing_m : float
        The ``forward`` start keeps one used fix per this much odometry (metres).
    causal_lag_s : float
        Fixed lag of the causal smoother, seconds of keyframes kept un-marginalised.
    causal_update_interval_s : float
        Seconds between the causal smoother's optimiser runs; 0: at every accepted fix (the causal MAP at each
        keyframe). A positive value buffers
        fixes and runs it at most once per interval: every fix is still used, but frames in between use the last
        run's estimate composed with odometry, so a fix reaches the estimate up to that much later.
    odometry_bias : bool or None
        Whether causal mode also estimates the odometry's scale and heading-rate bias: True for every policy, False
        for none, None (default) where the policy says so (``Policy.odometry_bias``: ``topo+graph``). Prior and
        random walk from ``OdometryNoise.bias_sigma`` and ``bias_walk`` (:mod:`vprfuse.fusion.core.odometry_bias`).
        Its factor is Python code, several times slower per keyframe.
    relinearize_threshold : float
        iSAM2 (inside the fixed-lag smoother) relinearizes a variable whose update exceeds this.
    relinearize_skip : int
        iSAM2 relinearizes at most once per this many updates.
    wildfire_threshold : float
        iSAM2's back-substitution stops where a change is below this. GTSAM's default (1e-3) stopped it early,
        which on a long chain under position-only fixes left the newest heading a few mrad off the batch answer;
        0 propagates every update.
    position_sigma : {"sampled", "full", "none"}
        How smooth mode computes the position sigma (see :mod:`vprfuse.fusion.core.batch`). Causal mode always
        propagates it, unless ``"none"``.
    sigma_samples : int
        Frames evaluated by ``"sampled"``.
    big_stack_min_frames : int
        Batch solves on more frames than this run in a worker thread with a larger stack (recursive elimination).
    stack_bytes : int
        That worker thread's stack size, bytes.
    """

    fix_factor: Literal["position", "pose"] = "position"
    fix_yaw_sigma_rad: float = 0.3
    heading_prior_sigma_rad: float = 0.5
    anchor_position_sigma_m: float = 100.0
    kernel_params: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_KERNEL_PARAMS))
    soft_min_probability: float = 0.02
    mixture_outlier_sigma_m: float = 30.0
    mixture_iterations: int = 8
    mixture_tol: float = 1e-3
    gnc_inlier_probability: float = 0.99
    chi2_probability: float = 0.999
    chi2_window: int = 50
    chi2_min_agreeing: int = 5
    max_iterations: int = 100
    relative_error_tol: float = 1e-5
    ordering: Literal["METIS", "COLAMD"] = "METIS"
    diagonal_damping: bool = False
    backfill: bool = False
    init: Literal["auto", "causal", "forward", "dead_reckoning"] = "causal"
    warm_start_fix_spacing_m: float = 2.0
    causal_lag_s: float = 5.0
    causal_update_interval_s: float = 0.2
    odometry_bias: bool | None = None
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 10
    wildfire_threshold: float = 0.0
    position_sigma: Literal["sampled", "full", "none"] = "sampled"
    sigma_samples: int = 256
    big_stack_min_frames: int = 20000
    stack_bytes: int = 512 * 1024 * 1024

    def validate(self) -> None:
        """Raise :class:`~vprfuse.errors.ConfigError` naming the first bad field."""
        if self.fix_factor not in ("position", "pose"):
            raise ConfigError(f"config: graph field 'fix_factor' must be position or pose, got {self.fix_factor!r}")
        if self.init not in ("auto", "causal", "forward", "dead_reckoning"):
            raise ConfigError(
                f"config: graph field 'init' must be auto, causal, forward or dead_reckoning, got {self.init!r}"
            )
        if self.position_sigma not in ("sampled", "full", "none"):
            raise ConfigError(
                f"config: graph field 'position_sigma' must be sampled, full or none, got {self.position_sigma!r}"
            )
        if self.ordering not in ("METIS", "COLAMD"):
            raise ConfigError(f"config: graph field 'ordering' must be METIS or COLAMD, got {self.ordering!r}")
        if not isinstance(self.diagonal_damping, (bool, np.bool_)):
            raise ConfigError(
                f"config: graph field 'diagonal_damping' must be True or False, got {self.diagonal_damping!r}"
            )
        if not isinstance(self.backfill, (bool, np.bool_)):
            raise ConfigError(f"config: graph field 'backfill' must be True or False, got {self.backfill!r}")
        if self.odometry_bias is not None and not isinstance(self.odometry_bias, (bool, np.bool_)):
            raise ConfigError(
                f"config: graph field 'odometry_bias' must be True, False or None, got {self.odometry_bias!r}"
            )
        for name in (
            "fix_yaw_sigma_rad",
            "heading_prior_sigma_rad",
            "anchor_position_sigma_m",
            "mixture_outlier_sigma_m",
            "mixture_tol",
            "causal_lag_s",
            "warm_start_fix_spacing_m",
        ):
            _number("graph", name, getattr(self, name), low=0.0, low_open=True)
        for name in ("relative_error_tol", "causal_update_interval_s", "relinearize_threshold", "wildfire_threshold"):
            _number("graph", name, getattr(self, name), low=0.0)
        _number("graph", "soft_min_probability", self.soft_min_probability, low=0.0, low_open=True, high=1.0)
        _number("graph", "gnc_inlier_probability", self.gnc_inlier_probability, 0.0, True, 1.0, high_open=True)
        _number("graph", "chi2_probability", self.chi2_probability, 0.0, True, 1.0, high_open=True)
        # relinearize_skip = 0 makes GTSAM's iSAM2 divide by zero: the process dies of SIGFPE
        for name, least in (
            ("max_iterations", 1),
            ("relinearize_skip", 1),
            ("sigma_samples", 1),
            ("stack_bytes", 1),
            ("mixture_iterations", 0),
            ("chi2_window", 1),
            ("chi2_min_agreeing", 0),
            ("big_stack_min_frames", 0),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
                raise ConfigError(f"config: graph field '{name}' must be an int >= {least}, got {v!r}")
        if self.chi2_min_agreeing > self.chi2_window:
            raise ConfigError(
                f"config: graph field 'chi2_min_agreeing' {self.chi2_min_agreeing} exceeds 'chi2_window' "
                f"{self.chi2_window}: the test would never reject"
            )
        if not isinstance(self.kernel_params, dict):
            raise ConfigError(f"config: graph field 'kernel_params' must be a dict, got {self.kernel_params!r}")
        for kernel, width in self.kernel_params.items():
            _number("graph", f"kernel_params.{kernel}", width, low=0.0, low_open=True)

    @property
    def chi2_threshold(self) -> float:
        """Chi-square (df = 2) bound on a fix's whitened squared residual for ``chi2_probability``."""
        return float(_chi2.ppf(self.chi2_probability, df=2))


@dataclass(frozen=True)
class EKFConfig:
    """Settings of the Kalman-filter back end (:mod:`vprfuse.fusion.core.kalman`).

    Parameters
    ----------
    init_heading_sigma_rad : float
        1-sigma of the initial heading, rad. The heading is taken from the matched reference pose's yaw (the query
        is assumed to travel the reference route in the same direction). The initial position sigma is the fix
        sigma.
    chi2_probability : float
        Acceptance probability of the chi-square gate (df = 2): 0.99 gives the threshold 9.210.
    lockout_rejections : int
        Consecutive chi-square rejections (of fixes that passed the verdict gate) after which the filter is assumed
        lost (the lockout guard; 0 disables it). Its position covariance is then inflated by ``|y|^2 I`` (y the current
        innovation, so the current fix now passes with ``d^2 < 1``) and its heading variance by
        ``lockout_heading_sigma_rad^2``; the fix is then applied.
    lockout_heading_sigma_rad : float
        Heading 1-sigma added at a lockout reset, rad.
    update_backend : {"filterpy", "numpy"}
        The filter update: ``"filterpy"``, ``ExtendedKalmanFilter.update``; ``"numpy"``, the same Joseph-form update
        written out here (same numbers to rounding, faster; the benchmark compares them).
    """

    init_heading_sigma_rad: float = 0.2
    chi2_probability: float = 0.99
    lockout_rejections: int = 10
    lockout_heading_sigma_rad: float = 0.2
    update_backend: Literal["filterpy", "numpy"] = "filterpy"

    def validate(self) -> None:
        """Raise :class:`~vprfuse.errors.ConfigError` naming the first bad field."""
        _number("ekf", "init_heading_sigma_rad", self.init_heading_sigma_rad, low=0.0, low_open=True)
        _number("ekf", "chi2_probability", self.chi2_probability, 0.0, True, 1.0, high_open=True)
        if int(self.lockout_rejections) != self.lockout_rejections or self.lockout_rejections < 0:
            raise ConfigError(
                f"config: ekf field 'lockout_rejections' must be an int >= 0, got {self.lockout_rejections}"
            )
        _number("ekf", "lockout_heading_sigma_rad", self.lockout_heading_sigma_rad, low=0.0)
        if self.update_backend not in ("filterpy", "numpy"):
            raise ConfigError(
                f"config: ekf field 'update_backend' must be filterpy or numpy, got {self.update_backend!r}"
            )

    @property
    def chi2_threshold(self) -> float:
        """Chi-square (df = 2) acceptance threshold on d^2 for ``chi2_probability``."""
        return float(_chi2.ppf(self.chi2_probability, df=2))


@dataclass(frozen=True)
class HoQConfig:
    """History-of-Queries settings (the paper's values).

    Parameters
    ----------
    history_m : float
        Odometry looked back over at each decision, metres.
    start_m : float
        Odometry travelled before the first decision, metres.
    """

    history_m: float = 1.5
    start_m: float = 10.0

    def validate(self) -> None:
        """Raise :class:`~vprfuse.errors.ConfigError` naming the first bad field."""
        _number("hoq", "history_m", self.history_m, low=0.0, low_open=True)
        _number("hoq", "start_m", self.start_m, low=0.0)


@dataclass(frozen=True)
class TopoConfig:
    """Settings of the topometric filter and smoother (:mod:`vprfuse.fusion.core.topo`).

    Parameters
    ----------
    cell_m : float or None
        Grid cell along the route, metres; None: the median reference spacing within [tolerance/10, tolerance/2].
    temperature_scale : float
        Temperature tau of the distance likelihood ``exp(-(d - d_min) / tau)``, as a share of the frame's spread of
        distances (row median minus best).
    weight : float
        Probability that a frame's distance vector points at the place at all (else it says nothing).
    weight_min, weight_max : float
        The range the monitor's probability is clipped to where it replaces the best match's share of the distance
        likelihood (on the frames the monitor accepts). No best match is ever fully trusted or fully ruled out (a
        monitor is rarely calibrated off its training data).
    monitor_frames : {"accepted", "all"}
        The frames whose monitor probability is read: ``"accepted"``, those whose match the monitor accepts (the
        others keep the distance vector's own share); ``"all"``, every frame (misleads the filter where places
        repeat: ``docs/topometric.md``).
    decorrelation_m : float or None
        Odometry over which the images count as one independent look at the scene, metres; None: two tolerances. A
        frame's log-likelihood is scaled by ``min(1, step / decorrelation_m)``, so the evidence per metre does not
        depend on the frame rate (two tolerances were chosen on Nordland places 0-1787 and the synthetic worlds: one
        tolerance let single aliased frames flip the belief, four made the causal filter lag).
    motion_sigma0_m : float
        Floor of the odometry step noise along the route, m: ``sigma^2 = sigma0^2 + q^2 |dx| + (k dx)^2``.
    motion_sigma_per_sqrt_m : float
        Random-walk term q of that step noise, m/sqrt(m).
    motion_scale_sigma : float
        Relative scale uncertainty k of that step noise (dimensionless).
    kidnap_length_m : float
        Mean distance between "the robot was moved" events, metres. Each metre driven spreads
        ``1 / kidnap_length_m`` of the mass uniformly, so the filter can recover from a wrong belief.
    localized_confidence : float
        A frame is reported localized from the first one whose belief holds this much mass within one tolerance.
    fix_confidence : float
        ``topo+graph``: frames whose confidence reaches this give a fix to the graph.
    fix_spacing_m : float or None
        ``topo+graph``: at most one fix per this much odometry (metres; the filter's estimates are correlated along
        the route); None: the tolerance.
    """

    cell_m: float | None = None
    temperature_scale: float = 0.2
    weight: float = 0.5
    weight_min: float = 0.05
    weight_max: float = 0.95
    monitor_frames: Literal["accepted", "all"] = "accepted"
    decorrelation_m: float | None = None
    motion_sigma0_m: float = 0.02
    motion_sigma_per_sqrt_m: float = 0.05
    motion_scale_sigma: float = 0.05
    kidnap_length_m: float = 1000.0
    localized_confidence: float = 0.5
    fix_confidence: float = 0.9
    fix_spacing_m: float | None = None

    def validate(self) -> None:
        """Raise :class:`~vprfuse.errors.ConfigError` naming the first bad field."""
        for name in ("cell_m", "decorrelation_m", "fix_spacing_m"):  # None: derived from the data
            if getattr(self, name) is not None:
                _number("topo", name, getattr(self, name), low=0.0, low_open=True)
        for name in ("temperature_scale", "kidnap_length_m"):
            _number("topo", name, getattr(self, name), low=0.0, low_open=True)
        for name in ("motion_sigma0_m", "motion_sigma_per_sqrt_m", "motion_scale_sigma"):
            _number("topo", name, getattr(self, name), low=0.0)
        for name in ("weight", "weight_min", "weight_max", "localized_confidence", "fix_confidence"):
            # a confidence of 1 (all the mass within one tolerance) is reachable; a weight of 1 is not allowed
            _number("topo", name, getattr(self, name), 0.0, True, 1.0, high_open=not name.endswith("confidence"))
        if self.monitor_frames not in ("accepted", "all"):
            raise ConfigError(
                f"config: topo field 'monitor_frames' must be 'accepted' or 'all', got {self.monitor_frames!r}"
            )
        if self.weight_min > self.weight_max:
            raise ConfigError(
                f"config: topo field 'weight_min' {self.weight_min} exceeds 'weight_max' {self.weight_max}"
            )


@dataclass(frozen=True)
class LocalizerConfig:
    """Every setting of :func:`vprfuse.fusion.core.localize.localize`.

    Parameters
    ----------
    odometry : OdometryNoise
        The odometry noise model, shared by every back end.
    fix_sigma_m : float or None
        1-sigma of a VPR position fix per axis, metres; ``None``: ``fix_sigma_scale * obs.tolerance_m`` (a fix
        within tolerance is a position good to about the tolerance).
    fix_sigma_scale : float
        Multiplier of ``obs.tolerance_m`` when ``fix_sigma_m`` is None.
    graph, ekf, hoq, topo : GraphConfig, EKFConfig, HoQConfig, TopoConfig
        Each back end's own settings.
    """

    odometry: OdometryNoise = OdometryNoise()
    fix_sigma_m: float | None = None
    fix_sigma_scale: float = 1.0
    graph: GraphConfig = GraphConfig()
    ekf: EKFConfig = EKFConfig()
    hoq: HoQConfig = HoQConfig()
    topo: TopoConfig = TopoConfig()

    def fix_sigma(self, obs: VPRObservations) -> float:
        """The VPR fix sigma for ``obs``, metres."""
        s = self.fix_sigma_m if self.fix_sigma_m is not None else self.fix_sigma_scale * obs.tolerance_m
        if not np.isfinite(s) or s <= 0:
            raise ConfigError(f"config: fix_sigma_m must be a positive number of metres, got {s}")
        return float(s)

    def validate(self) -> None:
        """Raise :class:`~vprfuse.errors.ConfigError` naming the first bad field."""
        for name, kind in (
            ("odometry", OdometryNoise),
            ("graph", GraphConfig),
            ("ekf", EKFConfig),
            ("hoq", HoQConfig),
            ("topo", TopoConfig),
        ):
            if not isinstance(getattr(self, name), kind):
                got = type(getattr(self, name)).__name__
                raise ConfigError(f"config: field '{name}' must be of type {kind.__name__}, got {got}")
        self.odometry.validate()
        if self.fix_sigma_m is not None and not (math.isfinite(self.fix_sigma_m) and self.fix_sigma_m > 0):
            raise ConfigError(
                f"config: field 'fix_sigma_m' must be a positive number of metres, got {self.fix_sigma_m}"
            )
        if not (math.isfinite(self.fix_sigma_scale) and self.fix_sigma_scale > 0):
            raise ConfigError(f"config: field 'fix_sigma_scale' must be positive, got {self.fix_sigma_scale}")
        self.graph.validate()
        self.ekf.validate()
        self.hoq.validate()
        self.topo.validate()
