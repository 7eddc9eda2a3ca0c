"""A thin scikit-learn-style facade over the functional core (NumPy in, NumPy out).

For users coming from pysindy or pykoop: ``fit`` returns ``self``, fitted attributes end in
``_``, ``predict`` gives one-step predictions, ``score`` the coefficient of determination
R² of those predictions, ``simulate`` a multi-step rollout. Everything underneath is the
pure JAX code; these classes only hold the fitted parameters.

Data may be given as a trajectory, ``fit(X, U)`` with ``X (T+1, n)`` and ``U (T, m)``, or as
explicit snapshot pairs, ``fit(X, U, X_next)`` with all three of length ``M``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from koopjax import _validation as V
from koopjax.dictionaries.base import Dictionary
from koopjax.dictionaries.gripper import gripper_dictionary
from koopjax.errors import KoopjaxError
from koopjax.estimators.base import Estimator, make_window
from koopjax.estimators.edmd import fit_edmd, rollout
from koopjax.estimators.edmdc import fit_edmdc


class NotFittedError(KoopjaxError, AttributeError):
    """A facade method that needs a fitted model was called before ``fit``."""


def _pairs(X, U, X_next):
    X = np.asarray(X, dtype=float)
    U = np.asarray(U, dtype=float)
    if X_next is None:
        V.check_matrix("X", X, where="fit (trajectory form)")
        V.check_matrix("U", U, rows=X.shape[0] - 1, where="fit (trajectory form: U has one row less than X)")
        return X[:-1], U, X[1:]
    X_next = np.asarray(X_next, dtype=float)
    rows, _ = V.check_matrix("X", X, where="fit")
    V.check_matrix("U", U, rows=rows, where="fit")
    V.check_matrix("X_next", X_next, rows=rows, cols=X.shape[1], where="fit")
    return X, U, X_next


def r2_score(Y_true, Y_pred) -> float:
    """Coefficient of determination over all outputs (uniform average of ``1 - SS_res/SS_tot``)."""
    Y_true, Y_pred = np.asarray(Y_true, float), np.asarray(Y_pred, float)
    ok = np.all(np.isfinite(Y_true), 1) & np.all(np.isfinite(Y_pred), 1)
    Y_true, Y_pred = Y_true[ok], Y_pred[ok]
    ss_res = np.sum((Y_true - Y_pred) ** 2, axis=0)
    ss_tot = np.sum((Y_true - Y_true.mean(axis=0)) ** 2, axis=0)
    r2 = np.where(ss_tot > 0, 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, 1.0), 0.0)
    return float(np.mean(r2))


class _Base:
    """Shared ``predict`` / ``score`` / ``simulate`` for a fitted one-step model."""

    def _check_fitted(self):
        if not hasattr(self, "model_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted yet; call fit(X, U) first")

    def _predict_one(self):
        raise NotImplementedError

    def predict(self, X, U):
        """One-step predictions: ``X (M, n)``, ``U (M, m)`` -> ``(M, n)`` NumPy array."""
        self._check_fitted()
        rows, _ = V.check_matrix("X", X, cols=self.n_states_, where="predict")
        V.check_matrix("U", U, rows=rows, cols=self.n_inputs_, where="predict")
        f = jax.vmap(self._predict_one())
        return np.asarray(f(jnp.asarray(X, self.dtype_), jnp.asarray(U, self.dtype_)))

    def score(self, X, U, X_next=None) -> float:
        """R² of one-step predictions on a trajectory or on pairs (as ``fit``)."""
        Xc, Uc, Xn = _pairs(X, U, X_next)
        return r2_score(Xn, self.predict(Xc, Uc))

    def simulate(self, x0, U):
        """Multi-step rollout from ``x0 (n,)`` under ``U (T, m)``: ``(T + 1, n)``."""
        self._check_fitted()
        return np.asarray(rollout(self.model_, jnp.asarray(x0, self.dtype_), jnp.asarray(U, self.dtype_)))


def _data_box(bounds, *arrays, margin: float = 0.1):
    """``bounds`` if given, else each column's finite range of ``arrays`` widened by ``margin``."""
    if bounds is not None:
        return bounds
    A = np.concatenate([np.asarray(a, np.float64) for a in arrays])
    lo, hi = np.nanmin(A, axis=0), np.nanmax(A, axis=0)
    span = np.maximum(hi - lo, 1e-6)
    return lo - margin * span, hi + margin * span


class EDMD(_Base):
    """(ACD-)EDMD with inputs in the dictionary; defaults to the paper's gripper dictionary.

    Args:
      dictionary: a :class:`~koopjax.dictionaries.Dictionary`; ``None`` builds
        ``gripper_dictionary()`` normalised by ``state_bounds`` / ``input_bounds``.
      rcond, ridge: see :func:`koopjax.fit_edmd`.
      state_bounds, input_bounds: ``(lo, hi)`` normalisation boxes for the default dictionary
        (physical units); ``None`` (default) takes each from the training data: every
        column's range plus 10 % on each side, as ``koopjax evaluate`` does.

    Fitted attributes: ``model_`` (:class:`~koopjax.EDMDModel`), ``koopman_matrix_``
    ``(N, N)``, ``readout_`` ``(N, n)``, ``rank_``, ``feature_names_``, ``n_states_``,
    ``n_inputs_``.
    """

    def __init__(self, dictionary: Dictionary | None = None, *, rcond=None, ridge: float = 0.0,
                 state_bounds=None, input_bounds=None):
        self.dictionary = dictionary
        self.rcond = rcond
        self.ridge = ridge
        self.state_bounds = state_bounds
        self.input_bounds = input_bounds

    def fit(self, X, U, X_next=None):
        """Fits on a trajectory ``(X (T+1, n), U (T, m))`` or pairs ``(X, U, X_next)``."""
        Xc, Uc, Xn = _pairs(X, U, X_next)
        d = self.dictionary or gripper_dictionary().with_bounds(
            _data_box(self.state_bounds, Xc, Xn), _data_box(self.input_bounds, Uc))
        U_next = np.vstack([Uc[1:], Uc[-1:]]) if X_next is None else None
        self.model_ = fit_edmd(d, Xc, Uc, Xn, U_next, rcond=self.rcond, ridge=self.ridge)
        self.koopman_matrix_ = None if self.model_.K is None else np.asarray(self.model_.K)
        self.readout_ = np.asarray(self.model_.readout)
        self.rank_ = int(self.model_.rank)
        self.feature_names_ = d.names
        self.n_states_, self.n_inputs_ = Xc.shape[1], Uc.shape[1]
        self.dtype_ = self.model_.readout.dtype
        return self

    def _predict_one(self):
        from koopjax.estimators.edmd import predict
        model = self.model_
        return lambda x, u: predict(model, x, u)


class EDMDc(_Base):
    """Korda–Mezić lifted linear model ``z+ = A z + B u``, ``x = C z``.

    Fitted attributes: ``model_``, ``A_``, ``B_``, ``C_``, ``rank_``, ``n_states_``, ``n_inputs_``.
    """

    def __init__(self, dictionary: Dictionary, *, rcond=None, ridge: float = 0.0):
        self.dictionary = dictionary
        self.rcond = rcond
        self.ridge = ridge

    def fit(self, X, U, X_next=None):
        Xc, Uc, Xn = _pairs(X, U, X_next)
        self.model_ = fit_edmdc(self.dictionary, Xc, Uc, Xn, rcond=self.rcond, ridge=self.ridge)
        self.A_, self.B_, self.C_ = (np.asarray(a) for a in (self.model_.A, self.model_.B, self.model_.C))
        self.rank_ = int(self.model_.rank)
        self.n_states_, self.n_inputs_ = Xc.shape[1], Uc.shape[1]
        self.dtype_ = self.model_.A.dtype
        return self

    def _predict_one(self):
        model = self.model_
        return lambda x, u: model.predict_one(x, u)


class EstimatorRegressor(_Base):
    """Any :class:`~koopjax.Estimator` (SINDy, LSTM, persistence, ...) behind the same facade.

    Args:
      estimator: e.g. ``koopjax.models.sindy_estimator(alpha=1e-3)``.

    Fitted attributes: ``params_`` (the estimator's parameter pytree), ``n_states_``, ``n_inputs_``.
    """

    def __init__(self, estimator: Estimator):
        if not isinstance(estimator, Estimator):
            raise TypeError(f"EstimatorRegressor needs a koopjax Estimator; got {type(estimator).__name__}")
        self.estimator = estimator

    def fit(self, X, U, X_next=None):
        Xc, Uc, Xn = _pairs(X, U, X_next)
        window = make_window(jnp.asarray(Xc), jnp.asarray(Uc), jnp.asarray(Xn))
        self.params_ = jax.jit(self.estimator.fit)(self.estimator.init(window), window)
        self.model_ = self.params_
        self.n_states_, self.n_inputs_ = Xc.shape[1], Uc.shape[1]
        self.dtype_ = window.X.dtype
        return self

    def _predict_one(self):
        params, predict = self.params_, self.estimator.predict
        return lambda x, u: predict(params, x, u)

    def simulate(self, x0, U):
        self._check_fitted()
        params, predict = self.params_, self.estimator.predict

        def _step(x, u):
            x = predict(params, x, u)
            return x, x

        x0 = jnp.asarray(x0, self.dtype_)
        _, X = jax.lax.scan(_step, x0, jnp.asarray(U, self.dtype_))
        return np.asarray(jnp.concatenate([x0[None], X]))


__all__ = ["EDMD", "EDMDc", "EstimatorRegressor", "NotFittedError", "r2_score"]
