"""The paper's integrity monitor: an MLP regressing P(in tolerance) under the weighted MSE of Eq. 1 (docs/paper.md §3).

Network (``n_layers=4``, ``hidden=128``, 192 inputs: 74,369 parameters, as the authors' ``BasicMLPNN``)::

    Linear(n_in -> hidden) -> [ReLU -> Dropout -> Linear(hidden -> hidden)] x (n_layers - 1)
                           -> ReLU -> Dropout -> Linear(hidden -> 1) -> Sigmoid

Inputs are standardised with a scaler fitted on all training rows (scikit-learn ``StandardScaler`` semantics,
stored as plain mean/scale arrays). Training: Adam, the weighted MSE of :func:`weighted_mse`, fixed epochs and the
state after the last epoch (no early stopping), as in the authors' code. Accept where the output is ``>= 0.5``.

vprfuse's additions: :func:`vprfuse.integrity.training.train_monitor` may attach a
:class:`~vprfuse.integrity.calibration.Calibration` fitted on held-out scores (then :meth:`MLPMonitor.predict_proba`
is calibrated and :meth:`MLPMonitor.raw_proba` is the network output) and set :attr:`threshold` for a target
precision; ``fit(..., on_epoch=...)`` lets model selection read several epochs of one run.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, Self

import numpy as np
import torch
from scipy.special import expit
from torch import nn
from tqdm.auto import tqdm

from vprfuse.errors import ConfigError, DataError
from vprfuse.integrity.calibration import Calibration
from vprfuse.integrity.monitor import (
    Monitor,
    check_layout,
    check_probability_threshold,
    fit_standard_scaler,
)
from vprfuse.integrity.self_calibration import sequence_thresholds, whole_log_threshold

#: Fewer rows than this are refused by :meth:`MLPMonitor.fit` (as is data of one class).
MIN_FIT_ROWS = 10
#: Batching schemes accepted by :class:`MLPMonitor` (see its ``batching`` parameter).
BATCHING = ("authors", "shuffle")


def weighted_mse(pred: torch.Tensor, target: torch.Tensor, alpha: float) -> torch.Tensor:
    """Weighted MSE of the paper's Eq. 1: ``mean(w * (target - pred)**2)``, ``w = alpha`` where target is 0, else 1.

    The authors' ``WeightedMSELoss(weight_fp=w)`` computes ``mean((y-p)^2) + w * mean(min(y-p, 0)^2)``; with binary
    targets that is this loss with ``alpha = 1 + w`` (the second term is non-zero only for ``y = 0``).

    Parameters
    ----------
    pred, target : Tensor, shape (B,)
        Predicted probabilities and binary labels (1 = in tolerance).
    alpha : float
        Weight of the out-of-tolerance (``target == 0``) samples; ``alpha > 1`` makes the monitor cautious.

    Returns
    -------
    Tensor
        Scalar loss, the mean over the batch.
    """
    weight = torch.where(target == 0, torch.as_tensor(alpha, dtype=pred.dtype), torch.ones((), dtype=pred.dtype))
    return torch.mean(weight * (target - pred) ** 2)


def build_network(n_in: int, hidden: int = 128, n_layers: int = 4, dropout: float = 0.1) -> nn.Sequential:
    """The authors' ``BasicMLPNN`` layout (see the module docstring); PyTorch default initialisation."""
    layers: list[nn.Module] = [nn.Linear(n_in, hidden)]
    for _ in range(n_layers - 1):
        layers += [nn.ReLU(), nn.Dropout(dropout), nn.Linear(hidden, hidden)]
    layers += [nn.ReLU(), nn.Dropout(dropout), nn.Linear(hidden, 1), nn.Sigmoid()]
    return nn.Sequential(*layers)


def _split_count(n: int, validation_fraction: float) -> int:
    """How many of ``n`` items train: ``int((1 - f) * n)`` (the authors' rule), at least one."""
    return max(1, int(np.floor((1.0 - validation_fraction) * n + 1e-9)))


class _TorchThreads:
    """Run a block with one torch thread (deterministic and faster on tiny batches), then restore the setting."""

    def __enter__(self) -> None:
        self._old = torch.get_num_threads()
        torch.set_num_threads(1)

    def __exit__(self, *exc: object) -> None:
        torch.set_num_threads(self._old)


class MLPMonitor(Monitor):
    """MLP integrity monitor of Claxton et al. (RA-L 2024), defaults as in the paper.

    Parameters
    ----------
    layout : str
        Feature layout read (``"192"`` = the paper's D, R, Q, V statistics; ``"48"`` = distance vector only).
    hidden : int
        Neurons per hidden layer (paper 128).
    n_layers : int
        Hidden linear layers (paper 4), followed by the output layer.
    dropout : float
        Dropout rate after each hidden ReLU (paper 0.1).
    alpha : float
        Weight of out-of-tolerance samples in the loss (Eq. 1). The paper uses 6 (AP-GeM), 3 (NetVLAD), 35 (SALAD).
    lr : float
        Adam learning rate (paper 1e-5).
    batch_size : int
        Mini-batch size (paper 8).
    epochs : int
        Training epochs (paper 50; 100 for SALAD). Without early stopping the last epoch's weights are kept.
    seed : int
        Seeds weight initialisation, dropout and every shuffle: two fits with the same seed and data give identical
        weights. The global torch RNG is left as it was.
    validation_fraction : float
        Share held out to report a validation loss per epoch (0 = train on everything). The authors monitored a 20 %
        "check" split that did not influence training.
    early_stopping : bool
        Stop when the validation loss has not improved for ``patience`` epochs and keep the best epoch's weights.
        Needs ``validation_fraction > 0``. Off in the paper.
    threshold : float
        Accept where ``predict_proba >= threshold`` (paper 0.5).
    progress : bool
        Show a tqdm bar over epochs during :meth:`fit`.
    batching : {"authors", "shuffle"}
        ``"authors"`` (default) reproduces the authors' ``split_train_check_data``: rows are cut into consecutive
        batches of ``batch_size`` (per ``groups`` block, so a batch never spans two traverses; the last batch of a
        block may be short); the validation split, if any, takes whole batches; the list of training batches is
        shuffled once and then visited in that same order every epoch. It is the default because the published
        models were trained this way (CONTRIBUTING: follow the code); with sequential traverses each batch then
        holds temporally adjacent frames. ``"shuffle"`` is ordinary mini-batch SGD: a sample-level validation split
        and a fresh permutation of the training rows every epoch — preferable for data that is not a sequence.
    patience : int
        Epochs without validation improvement before early stopping.
    predict_batch_size : int
        Rows per forward pass in :meth:`predict_proba` (memory bound only; inference is in eval mode).
    self_calibrate : bool
        Judge each log by a threshold re-fitted on that log's own scores (:mod:`vprfuse.integrity.self_calibration`,
        :meth:`log_thresholds`); :meth:`predict` keeps :attr:`threshold`. ``vprfuse train``'s default preset sets it;
        the paper's does not.

    Attributes
    ----------
    history_ : dict
        ``loss`` (mean training loss per epoch, dropout active), ``val_loss`` (per epoch, empty without a
        validation split), ``best_epoch`` (0-based epoch whose weights are kept), ``n_train``, ``n_val``.
    scaler_mean_, scaler_scale_ : ndarray, shape (n_features,)
    network_ : torch.nn.Sequential
    """

    kind = "mlp"
    _PARAMS = (
        "layout",
        "hidden",
        "n_layers",
        "dropout",
        "alpha",
        "lr",
        "batch_size",
        "epochs",
        "seed",
        "validation_fraction",
        "early_stopping",
        "threshold",
        "progress",
        "batching",
        "patience",
        "predict_batch_size",
        "self_calibrate",
    )

    def __init__(
        self,
        layout: str = "192",
        hidden: int = 128,
        n_layers: int = 4,
        dropout: float = 0.1,
        alpha: float = 3.0,
        lr: float = 1e-5,
        batch_size: int = 8,
        epochs: int = 50,
        seed: int = 0,
        validation_fraction: float = 0.0,
        early_stopping: bool = False,
        threshold: float = 0.5,
        progress: bool = True,
        batching: str = "authors",
        patience: int = 10,
        predict_batch_size: int = 4096,
        self_calibrate: bool = False,
    ) -> None:
        self.layout = check_layout(layout)
        for name, value in (("hidden", hidden), ("n_layers", n_layers), ("batch_size", batch_size)):
            if int(value) != value or value < 1:
                raise ConfigError(f"{name}: expected a positive integer, got {value!r}")
        for name, value in (("epochs", epochs), ("patience", patience), ("predict_batch_size", predict_batch_size)):
            if int(value) != value or value < 1:
                raise ConfigError(f"{name}: expected a positive integer, got {value!r}")
        if not 0.0 <= dropout < 1.0:
            raise ConfigError(f"dropout: expected a rate in [0, 1), got {dropout!r}")
        if not (np.isfinite(alpha) and alpha > 0):
            raise ConfigError(f"alpha: expected a positive weight, got {alpha!r}")
        if not (np.isfinite(lr) and lr > 0):
            raise ConfigError(f"lr: expected a positive learning rate, got {lr!r}")
        if not 0.0 <= validation_fraction < 1.0:
            raise ConfigError(f"validation_fraction: expected a share in [0, 1), got {validation_fraction!r}")
        if early_stopping and validation_fraction == 0.0:
            raise ConfigError("early_stopping: needs validation_fraction > 0 (a validation loss to watch)")
        if batching not in BATCHING:
            raise ConfigError(f"batching: expected one of {BATCHING}, got {batching!r}")
        self.hidden = int(hidden)
        self.n_layers = int(n_layers)
        self.dropout = float(dropout)
        self.alpha = float(alpha)
        self.lr = float(lr)
        self.batch_size = int(batch_size)
        self.epochs = int(epochs)
        self.seed = int(seed)
        self.validation_fraction = float(validation_fraction)
        self.early_stopping = bool(early_stopping)
        self.threshold = check_probability_threshold(threshold)
        self.progress = bool(progress)
        self.batching = batching
        self.patience = int(patience)
        self.predict_batch_size = int(predict_batch_size)
        self.self_calibrate = bool(self_calibrate)
        self.network_: nn.Sequential | None = None
        self.scaler_mean_: np.ndarray | None = None
        self.scaler_scale_: np.ndarray | None = None
        self.history_: dict[str, Any] = {}
        self.calibration_: Calibration | None = None

    def get_params(self) -> dict[str, Any]:
        """Constructor parameters (scikit-learn style)."""
        return {k: getattr(self, k) for k in self._PARAMS}

    # --- training ------------------------------------------------------------------------------------------------
    def _batches(
        self, n: int, groups: np.ndarray | None, rng: np.random.Generator
    ) -> tuple[list[np.ndarray] | np.ndarray, np.ndarray]:
        """Training batches (authors: a fixed list; shuffle: the training row indices) and validation rows."""
        if self.batching == "shuffle":
            perm = rng.permutation(n)
            n_train = _split_count(n, self.validation_fraction) if self.validation_fraction > 0 else n
            return np.sort(perm[:n_train]), np.sort(perm[n_train:])
        blocks = [np.arange(n)] if groups is None else [np.flatnonzero(groups == g) for g in _ordered_unique(groups)]
        train: list[np.ndarray] = []
        val: list[np.ndarray] = []
        for rows in blocks:
            chunks = [rows[i : i + self.batch_size] for i in range(0, rows.size, self.batch_size)]
            if self.validation_fraction > 0:
                keep = np.zeros(len(chunks), dtype=bool)
                keep[rng.permutation(len(chunks))[: _split_count(len(chunks), self.validation_fraction)]] = True
            else:
                keep = np.ones(len(chunks), dtype=bool)
            train += [c for c, k in zip(chunks, keep, strict=True) if k]
            val += [c for c, k in zip(chunks, keep, strict=True) if not k]
        order = rng.permutation(len(train))
        val_rows = np.concatenate(val) if val else np.zeros(0, dtype=np.int64)
        return [train[i] for i in order], val_rows

    def fit(
        self,
        X: np.ndarray,
        y: np.ndarray,
        groups: np.ndarray | None = None,
        on_epoch: Callable[[int, MLPMonitor], None] | None = None,
    ) -> Self:
        """Standardise the features, then train the network.

        Parameters
        ----------
        X : ndarray, shape (N, n_features)
            Features of :attr:`layout`.
        y : ndarray, shape (N,)
            1 where the best match is in tolerance, else 0.
        groups : ndarray, shape (N,), optional
            Block id per row (e.g. which training traverse it came from). With ``batching="authors"`` batches never
            span two blocks and the validation split is drawn per block, as the authors did per environment.
        on_epoch : callable, optional
            Called as ``on_epoch(epoch, self)`` after each epoch (0-based) with the network in eval mode, so that
            :meth:`predict_proba` gives that epoch's outputs (model selection reads several epochs of one run).

        Returns
        -------
        MLPMonitor
            ``self``, fitted.
        """
        X, y = self._check_Xy(X, y, min_rows=MIN_FIT_ROWS)
        self.calibration_ = None  # a calibration belongs to the network it was fitted for
        if groups is not None:
            groups = np.asarray(groups)
            if groups.shape != (X.shape[0],):
                raise DataError(f"groups: expected one block id per row of X ({X.shape[0]},), got {groups.shape}")
        self.scaler_mean_, self.scaler_scale_ = fit_standard_scaler(X)
        # float64 throughout training: float32 kernels (AVX2, AVX-512, thread counts) round differently and a few
        # epochs amplify that into other weights; float64 ones differ by ~1e-16, and the weights are rounded to
        # float32 at the end, which hides that (the same file on every machine)
        xs = torch.from_numpy(self._scale(X))
        ys = torch.from_numpy(y.astype(np.float64))
        rng = np.random.default_rng(self.seed)
        batches, val_rows = self._batches(X.shape[0], groups, rng)
        n_train = int(sum(b.size for b in batches)) if isinstance(batches, list) else int(batches.size)
        history: dict[str, Any] = {"loss": [], "val_loss": [], "best_epoch": None, "n_train": n_train}
        history["n_val"] = int(val_rows.size)
        with _TorchThreads(), torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            net = build_network(self.n_features, self.hidden, self.n_layers, self.dropout).double()
            opt = torch.optim.Adam(net.parameters(), lr=self.lr)
            x_val, y_val = xs[val_rows], ys[val_rows]
            best_loss, best_state, stale = np.inf, None, 0
            bar = tqdm(range(self.epochs), desc="MLP monitor", unit="epoch", disable=not self.progress, leave=False)
            for epoch in bar:
                if isinstance(batches, list):
                    epoch_batches = batches
                else:
                    perm = batches[rng.permutation(batches.size)]
                    epoch_batches = [perm[i : i + self.batch_size] for i in range(0, perm.size, self.batch_size)]
                net.train()
                total = 0.0
                for rows in epoch_batches:
                    idx = torch.from_numpy(rows)
                    opt.zero_grad()
                    loss = weighted_mse(net(xs[idx]).squeeze(1), ys[idx], self.alpha)
                    loss.backward()
                    opt.step()
                    total += loss.item() * rows.size
                history["loss"].append(_recorded(total / n_train))
                postfix = {"loss": f"{history['loss'][-1]:.4f}"}
                if val_rows.size:
                    net.eval()
                    with torch.no_grad():
                        val_loss = float(weighted_mse(net(x_val).squeeze(1), y_val, self.alpha))
                    history["val_loss"].append(_recorded(val_loss))
                    postfix["val"] = f"{val_loss:.4f}"
                    if self.early_stopping:
                        if val_loss < best_loss:
                            best_loss, best_state, stale = val_loss, copy.deepcopy(net.state_dict()), 0
                            history["best_epoch"] = epoch
                        else:
                            stale += 1
                            if stale >= self.patience:
                                break
                bar.set_postfix(postfix)
                if on_epoch is not None:
                    net.eval()
                    self.network_ = net
                    on_epoch(epoch, self)
            bar.close()
            if best_state is not None:
                net.load_state_dict(best_state)
            else:
                history["best_epoch"] = len(history["loss"]) - 1
        net.eval()
        self.network_ = net.float()  # the learned parameters rounded to float32, as they are saved
        self.history_ = history
        return self

    # --- inference -----------------------------------------------------------------------------------------------
    def _scale(self, X: np.ndarray) -> np.ndarray:
        assert self.scaler_mean_ is not None and self.scaler_scale_ is not None  # fitted
        return (np.asarray(X, dtype=np.float64) - self.scaler_mean_) / self.scaler_scale_

    def raw_proba(self, X: np.ndarray) -> np.ndarray:
        """Network output (eval mode: no dropout) per row, shape (N,), float64 in [0, 1]: the uncalibrated score.

        The same bits on every machine for the same weights: the forward pass runs in float64 and its output is
        rounded to float32. A float32 pass gives results that differ in the last bits between CPU kernels (AVX2,
        AVX-512) and thread counts, and a threshold in the tail of the scores turns such crumbs into other
        accepted matches; float64 kernels differ by ~1e-16, which the rounding to float32 (6e-8) absorbs.
        """
        self._require_fitted()
        X = self._check_X(X)
        layers = self._layers64()
        out = np.empty(X.shape[0], dtype=np.float64)
        for start in range(0, X.shape[0], self.predict_batch_size):
            stop = start + self.predict_batch_size
            h = self._scale(X[start:stop])
            for kind, w, b in layers:
                if kind == "linear":
                    assert w is not None and b is not None
                    h = h @ w.T + b
                elif kind == "relu":
                    h = np.maximum(h, 0.0)
                elif kind == "sigmoid":
                    h = expit(h)
            out[start:stop] = h[:, 0].astype(np.float32)
        return out

    def _layers64(self) -> list[tuple[str, np.ndarray | None, np.ndarray | None]]:
        """The network in eval mode as float64 arrays: ``(kind, weight, bias)`` per layer (dropout left out)."""
        layers: list[tuple[str, np.ndarray | None, np.ndarray | None]] = []
        net = self.network_
        assert net is not None  # fitted
        for layer in net:
            if isinstance(layer, nn.Linear):
                w = layer.weight.detach().cpu().numpy().astype(np.float64)
                b = layer.bias.detach().cpu().numpy().astype(np.float64)
                layers.append(("linear", w, b))
            elif isinstance(layer, nn.ReLU):
                layers.append(("relu", None, None))
            elif isinstance(layer, nn.Sigmoid):
                layers.append(("sigmoid", None, None))
            elif not isinstance(layer, nn.Dropout):  # identity in eval mode
                raise TypeError(f"MLPMonitor: no float64 pass for layer {type(layer).__name__}")
        return layers

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """``P(in tolerance)`` per row, shape (N,): the calibrated network output where :attr:`calibration_` is set
        (by :func:`vprfuse.integrity.training.train_monitor`), else the raw output (:meth:`raw_proba`)."""
        raw = self.raw_proba(X)
        return raw if self.calibration_ is None else self.calibration_(raw)

    def log_thresholds(self, scores: np.ndarray, causal: bool = False) -> np.ndarray:
        """Per-frame thresholds of one log from its scores, shape (N,) (see :class:`Monitor`)."""
        if not self.self_calibrate:
            return super().log_thresholds(scores, causal)
        if causal:
            return sequence_thresholds(scores, self.threshold)
        return np.full(np.asarray(scores).shape[0], whole_log_threshold(scores, self.threshold))

    def accept_log(self, X: np.ndarray, causal: bool = False) -> np.ndarray:
        """Verdicts on one log's rows in frame order, shape (N,), bool (see :class:`Monitor`)."""
        if not self.self_calibrate:
            return self.predict(X)
        scores = self.predict_proba(X)
        return scores >= self.log_thresholds(scores, causal)

    # --- persistence ---------------------------------------------------------------------------------------------
    def _is_fitted(self) -> bool:
        return self.network_ is not None

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        assert self.network_ is not None and self.scaler_mean_ is not None and self.scaler_scale_ is not None
        arrays: dict[str, np.ndarray] = {"scaler_mean": self.scaler_mean_, "scaler_scale": self.scaler_scale_}
        names = []
        for name, tensor in self.network_.state_dict().items():
            arrays[f"param__{name}"] = tensor.detach().cpu().numpy().copy()
            names.append(name)
        meta = {"params": self.get_params(), "history": self.history_, "state_dict_keys": names}
        if self.calibration_ is not None:
            cal_meta, cal_arrays = self.calibration_.to_state()
            meta["calibration"] = cal_meta
            arrays.update(cal_arrays)
        return meta, arrays

    @classmethod
    def _from_state(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        params = dict(meta["params"])
        params["layout"] = meta["layout"]
        params["threshold"] = meta["threshold"]
        mon = cls(**params)
        mean, scale = np.asarray(arrays["scaler_mean"]), np.asarray(arrays["scaler_scale"])
        if mean.shape != (mon.n_features,) or scale.shape != (mon.n_features,):
            raise ValueError(f"scaler arrays have shapes {mean.shape}, {scale.shape}; expected ({mon.n_features},)")
        with torch.random.fork_rng(devices=[]):  # the throw-away initialisation must not move the global RNG
            net = build_network(mon.n_features, mon.hidden, mon.n_layers, mon.dropout)
        state = {name: torch.from_numpy(np.array(arrays[f"param__{name}"])) for name in meta["state_dict_keys"]}
        net.load_state_dict(state, strict=True)
        net.eval()
        mon.network_, mon.scaler_mean_, mon.scaler_scale_ = net, mean, scale
        mon.history_ = dict(meta.get("history", {}))
        if meta.get("calibration") is not None:
            mon.calibration_ = Calibration.from_state(meta["calibration"], arrays)
        return mon


def _recorded(loss: float) -> float:
    """A loss as the monitor file records it: rounded to float32, like the weights (the same on every machine)."""
    return float(np.float32(loss))


def _ordered_unique(values: np.ndarray) -> list[Any]:
    """Distinct values in order of first appearance."""
    _, first = np.unique(values, return_index=True)
    return [values[i] for i in np.sort(first)]
