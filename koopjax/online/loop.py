"""The online modelling loop: at every step refit on the last ``N_T`` pairs, predict one step.

For ``t = 0 .. T-1`` the model used to predict ``x_{t+1}`` from ``(x_t, u_t)`` is fitted on the
pairs ``t - N_T .. t - 1`` (paper Alg. 1 and §V-C: "every ``ξ_{t-N_T-1}^t`` are used to predict
``ξ_{t+1}``"). A prediction exists once a full window has been seen (``t >= N_T``), the window
holds at least one valid pair and ``x_t``, ``u_t`` are finite; elsewhere the output is NaN.

The loop is one jitted ``lax.scan`` whose carry is the estimator's parameters (so warm starts
and priors toward the previous model work); ``N_T`` is a traced value inside a static-capacity
window, so a sequence of ``N_T`` values is one ``vmap`` of the same compiled scan.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from koopjax import _validation as V
from koopjax.dictionaries.base import Dictionary
from koopjax.errors import ConfigError, DataError, ShapeError
from koopjax.estimators.base import Estimator
from koopjax.estimators.edmd import edmd_estimator
from koopjax.online.kernel import kernel_online_predictions
from koopjax.online.windows import pair_arrays, sliding_window

METHODS = ("scan", "vmap", "kernel")
TRACE_COUNT = {"online": 0}  # incremented at trace time; tests use it to prove no recompiles


def online_scan(fit, predict, X, U, n_t, params0, *, capacity: int, method: str = "scan"):
    """Pure core of :func:`online_predictions` for one ``N_T`` (jit with static callables).

    Args:
      fit, predict: an estimator's pure functions.
      X: ``(T + 1, n)`` states (NaN allowed); U: ``(T, m)`` inputs.
      n_t: ``()`` int window length (traced ok).
      params0: initial estimator parameters.
      capacity: static window capacity ``>= n_t``.
      method: ``"scan"`` (sequential, carries parameters) or ``"vmap"`` (all steps in parallel;
        only for estimators whose ``fit`` ignores the previous parameters).

    Returns:
      ``(T + 1, n)`` predictions, row 0 and rows without a prediction NaN.
    """
    TRACE_COUNT["online"] += 1
    pairs = pair_arrays(X, U, capacity)
    T = U.shape[0]
    U = U.astype(X.dtype)

    def _predict_at(params, t):
        window = sliding_window(pairs, t, n_t, capacity)
        params = fit(params, window)
        x_t, u_t = X[t], U[t]
        ok = ((t >= n_t) & (window.count() > 0)
              & jnp.all(jnp.isfinite(x_t)) & jnp.all(jnp.isfinite(u_t)))
        x_hat = predict(params, jnp.where(jnp.isfinite(x_t), x_t, 0.0), jnp.where(jnp.isfinite(u_t), u_t, 0.0))
        return params, jnp.where(ok, x_hat, jnp.nan)

    steps = jnp.arange(T)
    if method == "scan":
        _, P = jax.lax.scan(_predict_at, params0, steps)
    elif method == "vmap":
        P = jax.vmap(lambda t: _predict_at(params0, t)[1])(steps)
    else:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    return jnp.concatenate([jnp.full((1, X.shape[1]), jnp.nan, P.dtype), P], axis=0)


def _online_many(fit, predict, X, U, n_ts, params0, capacity, method):
    return jax.vmap(lambda nt: online_scan(fit, predict, X, U, nt, params0,
                                           capacity=capacity, method=method))(n_ts)


_online_jit = jax.jit(_online_many, static_argnums=(0, 1, 6, 7))


def _kernel_many(dictionary, X, U, n_ts, prior_readout, capacity, ridge, rcond=None, solver="auto"):
    TRACE_COUNT["online"] += 1
    return jax.vmap(lambda nt: kernel_online_predictions(dictionary, X, U, nt, capacity=capacity, ridge=ridge,
                                                         prior_readout=prior_readout, rcond=rcond,
                                                         solver=solver))(n_ts)


_kernel_jit = jax.jit(_kernel_many, static_argnums=(5, 6, 8))
_KERNEL_SOLVER = {"auto": "auto", "cholesky": "cholesky", "dual": "jacobi"}  # online_predictions solver='...'


def _as_estimator(model, rcond, ridge, prior, solver) -> Estimator:
    if isinstance(model, Dictionary):
        return edmd_estimator(model, rcond=rcond, ridge=ridge, prior=prior, solver=solver)
    if isinstance(model, Estimator):
        if rcond is not None or ridge or prior is not None or solver != "auto":
            raise ValueError("online_predictions: rcond/ridge/prior/solver configure the EDMD "
                             "estimator built from a Dictionary; set them on your Estimator instead")
        return model
    raise TypeError(f"online_predictions: model must be a Dictionary or an Estimator; got {type(model).__name__}")


def online_predictions(model, X, U, window: int | Sequence[int], *, capacity: int | None = None,
                       rcond=None, ridge: float = 0.0, prior=None, solver: str = "auto",
                       method: str = "scan"):
    """One-step online predictions over a whole trajectory (paper Alg. 1, modelling part).

    Args:
      model: a :class:`~koopjax.dictionaries.Dictionary` (ACD-EDMD with the options below)
        or any :class:`~koopjax.estimators.base.Estimator` (EDMDc, SINDy, LSTM, ...).
      X: ``(T + 1, n)`` states, NaN for occluded samples (such pairs are masked out).
      U: ``(T, m)`` inputs.
      window: ``N_T``, or a sequence of ``N_T`` values evaluated together by ``vmap``.
      capacity: static window capacity (default ``max(window)``); keep it fixed across calls
        to reuse one compilation.
      rcond, ridge, prior, solver: EDMD options, see :func:`koopjax.estimators.edmd.edmd_estimator`.
      method: ``"scan"`` (default; sequential, any estimator, any prior), ``"vmap"`` (all
        steps in parallel; estimators that ignore the previous fit) or ``"kernel"`` (the
        sliding-window dual route of :mod:`koopjax.online.kernel`, fastest; needs a
        Dictionary and no ``"previous"`` prior; ``ridge > 0`` uses its Cholesky solver,
        ``ridge = 0`` or ``solver="dual"`` its LAPACK-free Jacobi pseudo-inverse).

    Returns:
      ``(T + 1, n)`` — or ``(len(window), T + 1, n)`` for a sequence — with NaN where no
      prediction exists yet (``t + 1 <= N_T``) or could not be made.

    Raises:
      ShapeError: bad shapes or lengths. DataError: a window longer than the data, or no
      finite pair at all.
    """
    n = V.check_matrix("X", X, where="online_predictions")[1]
    T, _ = V.check_matrix("U", U, rows=np.shape(X)[0] - 1, where="online_predictions (U has one row less than X)")
    scalar = np.ndim(window) == 0
    n_ts = np.atleast_1d(np.asarray(window))
    if n_ts.dtype.kind not in "iu" or n_ts.ndim != 1 or len(n_ts) == 0:
        raise ShapeError(f"online_predictions: window must be an int or a sequence of ints; got {window!r}")
    if n_ts.min() < 1 or n_ts.max() > T:
        raise DataError(f"online_predictions: every window N_T must satisfy 1 <= N_T <= T = {T} "
                        f"(the number of pairs); got {n_ts.tolist()}")
    capacity = int(n_ts.max()) if capacity is None else int(capacity)
    if capacity < n_ts.max():
        raise ShapeError(f"online_predictions: capacity {capacity} is smaller than the largest window {n_ts.max()}")
    X = jnp.asarray(X)
    if not jnp.issubdtype(X.dtype, jnp.floating):
        X = X.astype(jnp.result_type(float))
    U = jnp.asarray(U, X.dtype)
    if not bool(jnp.any(jnp.all(jnp.isfinite(X[:-1]), 1) & jnp.all(jnp.isfinite(U), 1)
                        & jnp.all(jnp.isfinite(X[1:]), 1))):
        raise DataError("online_predictions: no snapshot pair is finite; check the data for NaN/inf")
    if method not in METHODS:
        raise ValueError(f"online_predictions: method must be one of {METHODS}; got {method!r}")
    if method == "kernel":
        if not isinstance(model, Dictionary) or ridge < 0 or isinstance(prior, str):
            raise ValueError("online_predictions: method='kernel' needs a Dictionary, ridge >= 0 and "
                             "prior=None or a fitted EDMDModel (not 'previous'); use method='scan'")
        if solver not in _KERNEL_SOLVER or (solver == "cholesky" and ridge <= 0):
            raise ConfigError(f"online_predictions: method='kernel' takes solver 'auto', 'dual' or 'cholesky' "
                              f"(ridge > 0); got solver={solver!r} with ridge={ridge!r}")
        if model.state_dim != n or model.input_dim != U.shape[1]:
            raise ShapeError(f"online_predictions: the dictionary expects {model.state_dim} states and "
                             f"{model.input_dim} inputs; data have {n} and {U.shape[1]}")
        d = jax.tree_util.tree_map(lambda a: jnp.asarray(a, X.dtype), model)
        prior_readout = None if prior is None else jnp.asarray(prior.readout, X.dtype)
        P = _kernel_jit(d, X, U, jnp.asarray(n_ts, jnp.int32), prior_readout, capacity, float(ridge),
                        None if rcond is None else jnp.asarray(rcond, X.dtype), _KERNEL_SOLVER[solver])
        return P[0] if scalar else P
    est = _as_estimator(model, rcond, ridge, prior, solver)
    if isinstance(model, Dictionary) and (model.state_dim != n or model.input_dim not in (0, U.shape[1])):
        raise ShapeError(f"online_predictions: the dictionary expects {model.state_dim} states and "
                         f"{model.input_dim} inputs; data have {n} and {U.shape[1]}")
    pairs = pair_arrays(X, U, capacity)
    params0 = est.init(sliding_window(pairs, 0, capacity, capacity))
    P = _online_jit(est.fit, est.predict, X, U, jnp.asarray(n_ts, jnp.int32), params0, capacity, method)
    return P[0] if scalar else P
