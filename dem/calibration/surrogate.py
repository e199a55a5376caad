"""Neural-network surrogate of the calibration response (scikit-learn estimators).

The reference (Xia et al. 2025) fits a three-layer feed-forward network (one hidden
layer) to the Box-Behnken runs: inputs min-max normalised, a 7:3 random train/test
split, and a hidden size s = sqrt(n + l) + c, c = 1..11 (n inputs, l outputs), chosen by
trial. Here the hidden size is chosen by k-fold cross-validation on the training set
only, so the test set stays an honest estimate. Because ~20 training points leave a
network badly determined, :class:`MLPEnsemble` fits several networks (bootstrap
resamples, different seeds) and reports the spread of their predictions.

Solver: the default is L-BFGS, which converges on a few dozen points where stochastic
back-propagation with a 0.01 learning rate and 100 epochs (the reference's setting,
available as ``solver="sgd", learning_rate_init=0.01, max_iter=100``) usually does not.
The response is standardised internally; predictions are in the response's units.

Fitting runs with BLAS limited to one thread (:func:`single_thread_blas`): these networks
are tiny, and multi-threaded BLAS on a busy machine made each fit tens of times slower in
our measurements (0.8 s -> 40 s for one surrogate on 2 cores with one core loaded). Wrap
long prediction loops (the GA) in the same context; it costs ~1 ms to enter, so
``predict`` itself does not.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.exceptions import ConvergenceWarning
from sklearn.metrics import mean_squared_error, r2_score
from sklearn.model_selection import KFold, train_test_split
from sklearn.neural_network import MLPRegressor
from threadpoolctl import threadpool_limits


def single_thread_blas():
    """Context manager limiting BLAS to one thread (see the module docstring)."""
    return threadpool_limits(limits=1, user_api="blas")


def hidden_size_candidates(n_inputs: int, n_outputs: int = 1, c_values=range(1, 12)) -> list[int]:
    """Hidden sizes round(sqrt(n + l)) + c for c in ``c_values`` (reference's rule)."""
    base = int(round(math.sqrt(n_inputs + n_outputs)))
    return sorted({base + int(c) for c in c_values})


def _check_xy(X, y=None):
    X = np.atleast_2d(np.asarray(X, dtype=float))
    if not np.all(np.isfinite(X)):
        raise ValueError("inputs must be finite numbers")
    if y is None:
        return X
    y = np.asarray(y, dtype=float).ravel()
    if y.size != X.shape[0]:
        raise ValueError(f"need one response per row ({X.shape[0]}), got {y.size}")
    if not np.all(np.isfinite(y)):
        raise ValueError("responses must be finite numbers")
    return X, y


class MLPSurrogate(RegressorMixin, BaseEstimator):
    """One-hidden-layer MLP with min-max inputs and a cross-validated hidden size.

    Parameters
    ----------
    hidden_neurons : fixed hidden size; if None, chosen among ``hidden_candidates``
        (default :func:`hidden_size_candidates`) by ``cv_folds``-fold cross-validated MSE
        on the data given to :meth:`fit`.
    input_bounds : (k, 2) [low, high] per input for the min-max scaling (e.g. the design
        box); default the min/max of the training inputs.
    activation, solver, learning_rate_init, max_iter, alpha : passed to MLPRegressor.
    random_state : seed of the weight initialisation and of the CV folds.
    """

    def __init__(self, hidden_neurons=None, hidden_candidates=None, cv_folds=5,
                 input_bounds=None, activation="tanh", solver="lbfgs",
                 learning_rate_init=0.01, max_iter=2000, alpha=1e-4, random_state=0):
        self.hidden_neurons = hidden_neurons
        self.hidden_candidates = hidden_candidates
        self.cv_folds = cv_folds
        self.input_bounds = input_bounds
        self.activation = activation
        self.solver = solver
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.alpha = alpha
        self.random_state = random_state

    # -- scaling
    def _scale(self, X):
        return (X - self.input_low_) / self.input_span_

    def _network(self, hidden: int, seed: int) -> MLPRegressor:
        return MLPRegressor(hidden_layer_sizes=(int(hidden),), activation=self.activation,
                            solver=self.solver, learning_rate_init=self.learning_rate_init,
                            max_iter=self.max_iter, alpha=self.alpha, random_state=seed)

    @staticmethod
    def _fit_network(net, X, y):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            return net.fit(X, y)

    def fit(self, X, y):
        with single_thread_blas():
            return self._fit(X, y)

    def _fit(self, X, y):
        X, y = _check_xy(X, y)
        n, k = X.shape
        if self.input_bounds is not None:
            bounds = np.asarray(self.input_bounds, dtype=float)
            if bounds.shape != (k, 2):
                raise ValueError(f"input_bounds must be ({k}, 2), got {bounds.shape}")
            low, high = bounds[:, 0], bounds[:, 1]
        else:
            low, high = X.min(axis=0), X.max(axis=0)
        span = high - low
        if np.any(span <= 0):
            raise ValueError("every input needs a range (high > low) for min-max scaling")
        self.input_low_, self.input_span_ = low, span
        self.y_mean_ = float(y.mean())
        self.y_scale_ = float(y.std()) or 1.0
        Xs = self._scale(X)
        ys = (y - self.y_mean_) / self.y_scale_
        self.n_features_in_ = k
        seed = int(self.random_state or 0)
        candidates = (list(self.hidden_candidates) if self.hidden_candidates is not None
                      else hidden_size_candidates(k, 1))
        if not candidates or any(int(h) < 1 for h in candidates):
            raise ValueError(f"hidden_candidates must be positive sizes, got {candidates}")
        if self.hidden_neurons is not None or len(candidates) == 1:
            hidden = int(self.hidden_neurons if self.hidden_neurons is not None else candidates[0])
            if hidden < 1:
                raise ValueError(f"hidden_neurons must be >= 1, got {hidden}")
            self.cv_mse_ = {}
        else:
            folds = min(int(self.cv_folds), n)
            if folds < 2:
                raise ValueError(f"cross-validation needs at least 2 training rows, got {n}")
            splitter = KFold(n_splits=folds, shuffle=True, random_state=seed)
            self.cv_mse_ = {}
            for h in candidates:
                errors = []
                for fold, (tr, va) in enumerate(splitter.split(Xs)):
                    net = self._fit_network(self._network(h, seed + fold), Xs[tr], ys[tr])
                    errors.append(np.mean((net.predict(Xs[va]) - ys[va]) ** 2))
                self.cv_mse_[int(h)] = float(np.mean(errors)) * self.y_scale_ ** 2
            hidden = min(self.cv_mse_, key=lambda h: (self.cv_mse_[h], h))
        self.hidden_neurons_ = int(hidden)
        self.network_ = self._fit_network(self._network(hidden, seed), Xs, ys)
        return self

    def predict(self, X):
        X = _check_xy(X)
        return self.network_.predict(self._scale(X)) * self.y_scale_ + self.y_mean_


class MLPEnsemble(RegressorMixin, BaseEstimator):
    """Several :class:`MLPSurrogate` members (bootstrap resamples and/or seeds).

    The hidden size is chosen once by cross-validation (unless ``hidden_neurons`` is set)
    and shared by all members. ``predict(X, return_std=True)`` gives the members' mean
    and standard deviation, the spread of the prediction.
    """

    def __init__(self, n_members=8, bootstrap=True, hidden_neurons=None,
                 hidden_candidates=None, cv_folds=5, input_bounds=None, activation="tanh",
                 solver="lbfgs", learning_rate_init=0.01, max_iter=2000, alpha=1e-4,
                 random_state=0):
        self.n_members = n_members
        self.bootstrap = bootstrap
        self.hidden_neurons = hidden_neurons
        self.hidden_candidates = hidden_candidates
        self.cv_folds = cv_folds
        self.input_bounds = input_bounds
        self.activation = activation
        self.solver = solver
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.alpha = alpha
        self.random_state = random_state

    def _member(self, hidden, seed):
        return MLPSurrogate(hidden_neurons=hidden, input_bounds=self.input_bounds,
                            activation=self.activation, solver=self.solver,
                            learning_rate_init=self.learning_rate_init,
                            max_iter=self.max_iter, alpha=self.alpha, random_state=seed)

    def fit(self, X, y):
        with single_thread_blas():
            return self._fit(X, y)

    def _fit(self, X, y):
        X, y = _check_xy(X, y)
        if int(self.n_members) < 1:
            raise ValueError(f"n_members must be >= 1, got {self.n_members}")
        seed = int(self.random_state or 0)
        if self.input_bounds is None:
            # Share one scaling across members, whatever their bootstrap sample.
            self.input_bounds_ = np.column_stack([X.min(axis=0), X.max(axis=0)])
        else:
            self.input_bounds_ = np.asarray(self.input_bounds, dtype=float)
        if self.hidden_neurons is None:
            selector = MLPSurrogate(hidden_candidates=self.hidden_candidates,
                                    cv_folds=self.cv_folds, input_bounds=self.input_bounds_,
                                    activation=self.activation, solver=self.solver,
                                    learning_rate_init=self.learning_rate_init,
                                    max_iter=self.max_iter, alpha=self.alpha,
                                    random_state=seed).fit(X, y)
            hidden = selector.hidden_neurons_
            self.cv_mse_ = selector.cv_mse_
        else:
            hidden = int(self.hidden_neurons)
            self.cv_mse_ = {}
        self.hidden_neurons_ = hidden
        rng = np.random.default_rng(seed)
        self.members_ = []
        n = X.shape[0]
        for i in range(int(self.n_members)):
            idx = rng.integers(0, n, n) if self.bootstrap else np.arange(n)
            member = self._member(hidden, seed + 1000 + i)
            member.input_bounds = self.input_bounds_
            self.members_.append(member.fit(X[idx], y[idx]))
        self.n_features_in_ = X.shape[1]
        return self

    def predict_members(self, X) -> np.ndarray:
        """(n_members, n) predictions of every member."""
        X = _check_xy(X)
        return np.vstack([m.predict(X) for m in self.members_])

    def predict(self, X, return_std=False):
        preds = self.predict_members(X)
        mean = preds.mean(axis=0)
        if return_std:
            return mean, preds.std(axis=0, ddof=1) if preds.shape[0] > 1 else np.zeros_like(mean)
        return mean


@dataclass
class SurrogateReport:
    """A fitted surrogate with its train/test metrics (metrics of the single network
    and of the ensemble that the optimiser uses)."""

    model: MLPSurrogate
    ensemble: MLPEnsemble
    hidden_neurons: int
    cv_mse: dict
    train_index: np.ndarray
    test_index: np.ndarray
    r2_train: float
    r2_test: float
    mse_train: float
    mse_test: float
    ensemble_r2_train: float
    ensemble_r2_test: float
    ensemble_mse_train: float
    ensemble_mse_test: float
    predicted_train: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    predicted_test: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def metrics(self) -> dict:
        return {
            "hidden_neurons": self.hidden_neurons,
            "r2_train": self.r2_train, "r2_test": self.r2_test,
            "mse_train": self.mse_train, "mse_test": self.mse_test,
            "ensemble_r2_train": self.ensemble_r2_train,
            "ensemble_r2_test": self.ensemble_r2_test,
            "ensemble_mse_train": self.ensemble_mse_train,
            "ensemble_mse_test": self.ensemble_mse_test,
            "n_train": int(self.train_index.size), "n_test": int(self.test_index.size),
            "cv_mse": {str(k): v for k, v in self.cv_mse.items()},
        }


def _r2(y, p) -> float:
    return float(r2_score(y, p)) if len(y) > 1 else float("nan")


def fit_surrogate(X, y, test_fraction: float = 0.3, seed: int = 0, n_members: int = 8,
                  bootstrap: bool = True, input_bounds=None, **mlp_params) -> SurrogateReport:
    """Split 7:3 (``test_fraction``), pick the hidden size by CV on the training part,
    fit one network and an ensemble on it, and score both on train and test."""
    X, y = _check_xy(X, y)
    if not 0 < float(test_fraction) < 1:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    n = X.shape[0]
    n_test = int(math.ceil(float(test_fraction) * n))
    if n - n_test < 4 or n_test < 2:
        raise ValueError(f"too few rows for a train/test split: {n} rows, need at least 6")
    idx = np.arange(n)
    train_idx, test_idx = train_test_split(idx, test_size=n_test, random_state=int(seed))
    train_idx, test_idx = np.sort(train_idx), np.sort(test_idx)
    if input_bounds is None:
        input_bounds = np.column_stack([X.min(axis=0), X.max(axis=0)])
    model = MLPSurrogate(input_bounds=input_bounds, random_state=seed, **mlp_params)
    model.fit(X[train_idx], y[train_idx])
    ensemble = MLPEnsemble(n_members=n_members, bootstrap=bootstrap,
                           hidden_neurons=model.hidden_neurons_, input_bounds=input_bounds,
                           random_state=seed, **{k: v for k, v in mlp_params.items()
                                                 if k not in ("hidden_neurons", "hidden_candidates", "cv_folds")})
    ensemble.fit(X[train_idx], y[train_idx])
    ensemble.cv_mse_ = model.cv_mse_
    p_tr, p_te = model.predict(X[train_idx]), model.predict(X[test_idx])
    e_tr, e_te = ensemble.predict(X[train_idx]), ensemble.predict(X[test_idx])
    y_tr, y_te = y[train_idx], y[test_idx]
    return SurrogateReport(
        model=model, ensemble=ensemble, hidden_neurons=model.hidden_neurons_,
        cv_mse=model.cv_mse_, train_index=train_idx, test_index=test_idx,
        r2_train=_r2(y_tr, p_tr), r2_test=_r2(y_te, p_te),
        mse_train=float(mean_squared_error(y_tr, p_tr)),
        mse_test=float(mean_squared_error(y_te, p_te)),
        ensemble_r2_train=_r2(y_tr, e_tr), ensemble_r2_test=_r2(y_te, e_te),
        ensemble_mse_train=float(mean_squared_error(y_tr, e_tr)),
        ensemble_mse_test=float(mean_squared_error(y_te, e_te)),
        predicted_train=e_tr, predicted_test=e_te,
    )
