"""SVM baseline monitor after Carson et al. 2022 (the authors' ``RobotMonitor2D``, docs/paper.md §4).

Input: layout ``"svm"``, the two factors ``[grad, va]`` of each raw distance vector
(:func:`vprfuse.integrity.features.svm_factors`). The factors are standardised (``StandardScaler`` semantics) and an RBF
``SVC(C=1, gamma="scale", class_weight="balanced")`` is fitted. The decision is the SVC's own: accept where its
decision function is ``>= 0`` (class 1), as the authors used ``model.predict`` and never the probabilities.

Probabilities: the authors' ``SVC(probability=True)`` is deprecated in scikit-learn 1.9 (removed in 1.11), so the
Platt sigmoid ``P = 1 / (1 + exp(a * f + b))`` on the decision value ``f`` is fitted with
``CalibratedClassifierCV(method="sigmoid", cv=5, ensemble=False)`` — the replacement scikit-learn recommends: Platt
scaling on 5-fold cross-validated decision values, then the SVC refitted on all rows. The SVC and therefore the
decision are the same as with ``probability=True``; the Platt parameters differ only by the folds used.

Files hold no pickle: support vectors, dual coefficients, intercept, gamma, the Platt ``a``/``b`` and the scaler;
the decision function ``sum_i dual_i * exp(-gamma * ||x - sv_i||^2) + intercept`` is evaluated in numpy, after
fitting as after loading, so a reloaded monitor gives the same numbers as the one that was saved.
"""

from __future__ import annotations

from typing import Any, Self

import numpy as np
from scipy.special import expit

from vprfuse.errors import ConfigError, DataError
from vprfuse.integrity.monitor import Monitor, check_probability_threshold, fit_standard_scaler

#: Rows per block when evaluating the kernel (bounds the (rows, n_support, 2) temporary).
_BLOCK_ROWS = 4096


class SVMMonitor(Monitor):
    """RBF-SVM integrity monitor on ``[grad, va]`` (Carson et al. 2022).

    Parameters
    ----------
    C : float
        SVC regularisation (authors 1).
    gamma : "scale", "auto" or float
        RBF width as in scikit-learn: ``"scale"`` = 1 / (n_features * var(X_scaled)) over all entries.
    class_weight : "balanced" or None
        SVC class weights (authors ``"balanced"``).
    threshold : float, optional
        Probability threshold for ``predict_proba``-based decisions. Default (None): after fitting, the Platt
        probability at the SVC's decision boundary, ``1 / (1 + exp(b))``, so that ``predict_proba >= threshold``
        agrees with the SVC's own decision (the Platt map is increasing in the decision value when ``a < 0``, the
        normal case). :meth:`predict` without a threshold always uses the SVC's decision sign.
    cv : int
        Folds of the Platt calibration; each class needs at least ``cv`` samples.

    Attributes
    ----------
    support_vectors_ : ndarray, shape (n_support, 2)
        In standardised units.
    dual_coef_ : ndarray, shape (n_support,)
    intercept_, gamma_, prob_a_, prob_b_ : float
    scaler_mean_, scaler_scale_ : ndarray, shape (2,)
    svc_ : sklearn.svm.SVC or None
        The fitted scikit-learn SVC (None after loading), kept for inspection.
    calibrated_ : sklearn.calibration.CalibratedClassifierCV or None
        The fitted calibration wrapper (None after loading); its ``predict_proba`` on standardised rows equals
        :meth:`predict_proba`.
    """

    kind = "svm"
    _PARAMS = ("C", "gamma", "class_weight", "cv")

    def __init__(
        self,
        C: float = 1.0,
        gamma: str | float = "scale",
        class_weight: str | None = "balanced",
        threshold: float | None = None,
        cv: int = 5,
    ) -> None:
        self.layout = "svm"
        if not (np.isfinite(C) and C > 0):
            raise ConfigError(f"C: expected a positive regularisation constant, got {C!r}")
        if not (gamma in ("scale", "auto") or (isinstance(gamma, int | float) and np.isfinite(gamma) and gamma > 0)):
            raise ConfigError(f"gamma: expected 'scale', 'auto' or a positive number, got {gamma!r}")
        if class_weight not in ("balanced", None):
            raise ConfigError(f"class_weight: expected 'balanced' or None, got {class_weight!r}")
        if int(cv) != cv or cv < 2:
            raise ConfigError(f"cv: expected an integer >= 2, got {cv!r}")
        self.C = float(C)
        self.gamma = gamma if isinstance(gamma, str) else float(gamma)
        self.class_weight = class_weight
        self.cv = int(cv)
        self._user_threshold = None if threshold is None else check_probability_threshold(threshold)
        self.threshold = 0.5 if self._user_threshold is None else self._user_threshold
        self.svc_: Any = None
        self.calibrated_ = None
        self.support_vectors_: np.ndarray | None = None
        self.dual_coef_: np.ndarray | None = None
        self.intercept_ = float("nan")
        self.gamma_ = float("nan")
        self.prob_a_ = float("nan")
        self.prob_b_ = float("nan")
        self.scaler_mean_: np.ndarray | None = None
        self.scaler_scale_: np.ndarray | None = None

    def get_params(self) -> dict[str, Any]:
        """Constructor parameters (scikit-learn style)."""
        params = {k: getattr(self, k) for k in self._PARAMS}
        params["threshold"] = self._user_threshold
        return params

    def fit(self, X: np.ndarray, y: np.ndarray) -> Self:
        """Standardise ``X`` (N, 2) = [grad, va], fit the SVC and its Platt sigmoid; ``y`` (N,) 1 = in tolerance."""
        from sklearn.calibration import CalibratedClassifierCV
        from sklearn.svm import SVC

        X, y = self._check_Xy(X, y)
        counts = np.bincount(y, minlength=2)
        if counts.min() < self.cv:
            raise DataError(
                f"y: the SVM needs at least {self.cv} samples of each class (cv={self.cv}), got {counts[0]} "
                f"out-of-tolerance (0) and {counts[1]} in-tolerance (1)"
            )
        mean, scale = fit_standard_scaler(X)
        xs = (X - mean) / scale
        svc = SVC(kernel="rbf", C=self.C, gamma=self.gamma, class_weight=self.class_weight)
        cal = CalibratedClassifierCV(svc, method="sigmoid", cv=self.cv, ensemble=False).fit(xs, y)
        fitted = cal.calibrated_classifiers_[0]
        self.calibrated_ = cal
        self.svc_ = fitted.estimator
        sigmoid = fitted.calibrators[0]
        self.prob_a_, self.prob_b_ = float(sigmoid.a_), float(sigmoid.b_)
        self.support_vectors_ = np.array(self.svc_.support_vectors_, dtype=np.float64)
        self.dual_coef_ = np.array(self.svc_.dual_coef_[0], dtype=np.float64)
        self.intercept_ = float(self.svc_.intercept_[0])
        self.gamma_ = _resolve_gamma(self.gamma, xs)
        self.scaler_mean_, self.scaler_scale_ = mean, scale
        if self._user_threshold is None:
            self.threshold = float(expit(-self.prob_b_))
        return self

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """SVC decision value per row (positive = in tolerance), shape (N,), evaluated in numpy."""
        self._require_fitted()
        xs = (self._check_X(X) - self.scaler_mean_) / self.scaler_scale_
        out = np.empty(xs.shape[0], dtype=np.float64)
        assert self.support_vectors_ is not None  # fitted
        for start in range(0, xs.shape[0], _BLOCK_ROWS):
            block = xs[start : start + _BLOCK_ROWS]
            sq = np.sum((block[:, None, :] - self.support_vectors_[None, :, :]) ** 2, axis=2)
            out[start : start + _BLOCK_ROWS] = np.exp(-self.gamma_ * sq) @ self.dual_coef_ + self.intercept_
        return out

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Platt probability of being in tolerance, ``1 / (1 + exp(a * f + b))``, shape (N,)."""
        return expit(-(self.prob_a_ * self.decision_function(X) + self.prob_b_))

    def predict(self, X: np.ndarray, threshold: float | None = None) -> np.ndarray:
        """Accept (True) per row: the SVC's own decision (``decision_function >= 0``), as the authors use it.

        With ``threshold`` given, accept where ``predict_proba(X) >= threshold`` instead.
        """
        if threshold is not None:
            return super().predict(X, threshold)
        return self.decision_function(X) >= 0.0

    # --- persistence ---------------------------------------------------------------------------------------------
    def _is_fitted(self) -> bool:
        return self.support_vectors_ is not None

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        assert self.support_vectors_ is not None and self.dual_coef_ is not None  # fitted
        assert self.scaler_mean_ is not None and self.scaler_scale_ is not None
        meta = {
            "params": self.get_params(),
            "intercept": self.intercept_,
            "gamma_value": self.gamma_,
            "prob_a": self.prob_a_,
            "prob_b": self.prob_b_,
        }
        arrays = {
            "support_vectors": self.support_vectors_,
            "dual_coef": self.dual_coef_,
            "scaler_mean": self.scaler_mean_,
            "scaler_scale": self.scaler_scale_,
        }
        return meta, arrays

    @classmethod
    def _from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        mon = cls(**meta["params"])
        mon.threshold = float(meta["threshold"])
        sv = np.asarray(arrays["support_vectors"], dtype=np.float64)
        dual = np.asarray(arrays["dual_coef"], dtype=np.float64)
        if sv.ndim != 2 or sv.shape[1] != mon.n_features or dual.shape != (sv.shape[0],):
            raise ValueError(f"support vectors {sv.shape} and dual coefficients {dual.shape} do not match")
        mon.support_vectors_, mon.dual_coef_ = sv, dual
        mon.scaler_mean_ = np.asarray(arrays["scaler_mean"], dtype=np.float64)
        mon.scaler_scale_ = np.asarray(arrays["scaler_scale"], dtype=np.float64)
        mon.intercept_ = float(meta["intercept"])
        mon.gamma_ = float(meta["gamma_value"])
        mon.prob_a_, mon.prob_b_ = float(meta["prob_a"]), float(meta["prob_b"])
        return mon


def _resolve_gamma(gamma: str | float, xs: np.ndarray) -> float:
    """The RBF gamma scikit-learn uses for ``gamma`` on the (standardised) training matrix ``xs``."""
    if gamma == "scale":
        var = float(xs.var())
        return 1.0 / (xs.shape[1] * var) if var != 0 else 1.0
    if gamma == "auto":
        return 1.0 / xs.shape[1]
    return float(gamma)
