"""The online modelling loop: at every step refit on the last ``N_T`` pairs, predict one step.

For ``t = 0 .. T-1`` the model used to predict ``x_{t+1}`` from ``(x_t, u_t)`` is fitted on the
pairs ``t - N_T .. t - 1`` (paper Alg. 1 and §V-C: "every ``ξ_{t-N_T-1}^t`` are used to predict
``ξ_{t+1}``"). A prediction exists once a full window has been seen (``t >= N_T``), the window
holds at least one valid pair and ``x_t``, ``u_t`` are finite; elsewhere the output is NaN.

The loop is one jitted ``lax.scan`` whose carry is the estimator's parameters (so warm starts
and priors toward the previous model work); ``N_T`` is a traced value inside a static-capacity
window, so a sequence of ``N_T`` values is one ``vmap`` of the same compiled scan, and a batch
of equal-length trials ``(B, T + 1, n)`` one more ``vmap``. Each trial is its own trajectory:
a window never spans two trials.

Per-call cost: :func:`online_predictions` checks its arguments on the host in NumPy (shapes,
window lengths, at least one finite pair per trial) and then makes exactly one jitted call
that builds the pair buffer, the initial parameters and every window inside the compiled
program — no eager JAX operations and no host round trips before or after it. Calls with the same
shapes, dtypes, options and dictionary spec reuse one compilation (``TRACE_COUNT``).
"""

from __future__ import annotations

import warnings
from functools import partial
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.dictionaries.base import Dictionary
from koopjax.errors import ConfigError, DataError, RankWarning, ShapeError
from koopjax.estimators.base import Estimator, Window
from koopjax.estimators.edmd import edmd_estimator
from koopjax.online.kernel import kernel_online_fit
from koopjax.online.windows import pair_arrays, sliding_window

METHODS = ("auto", "scan", "vmap", "kernel")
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
        raise ValueError(f"online_scan: method must be 'scan' or 'vmap'; got {method!r}")
    return jnp.concatenate([jnp.full((1, X.shape[1]), jnp.nan, P.dtype), P], axis=0)


# online_predictions(solver=...) -> the kernel route's solver ("dual": pinv semantics exactly)
_KERNEL_SOLVER = {"auto": "auto", "cholesky": "cholesky", "dual": "jacobi"}


# Largest capacity at which method="auto" takes the kernel route, per kernel solver. Its cost
# grows with the capacity (every window's Gram is capacity x capacity, padding included), the
# per-window LAPACK route's with the dictionary size. Measured on one 220-step trajectory,
# N_T = 5, 29 terms (2-core machine, ms per call, kernel / vmap): pseudo-inverse 0.9 / 1.3 at
# capacity 10, 3.6 / 2.3 at 16, 34 / 8 at 32, and 128 s / 19 ms at 200 (the two-sided Jacobi
# above FACTORED_MAX); ridge (Cholesky) 1.1 / 1.7 at 16, 6.8 / 13 at 32, 1.06 s / 18 ms at 200.
AUTO_KERNEL_MAX = {"jacobi": 12, "cholesky": 32}


def _kernel_takes(solver, ridge) -> bool:
    """Whether the kernel route has ``solver`` at this ``ridge`` (its Cholesky needs ridge > 0)."""
    return solver in _KERNEL_SOLVER and not (solver == "cholesky" and ridge <= 0)


def auto_takes_kernel(solver, ridge, capacity: int) -> bool:
    """Whether ``method="auto"`` takes the kernel route: it has the solver and the capacity is small.

    The one rule for the automatic choice; the sweep's design builder applies it too.
    """
    if not _kernel_takes(solver, ridge):
        return False
    if solver == "dual" and ridge > 0:
        # The kernel route's prediction k·(S + MλI)⁻¹R carries the rounding of the inner products
        # k and S at the regularised Gram's condition; the per-window route does not. FASTER
        # rows 1000-3000, float32, N_T = 10, ridge 1e-6: 2.16e-4 mm² on d against the per-window
        # route's 1.01e-4 (float64, both: 9.97e-5). Its Cholesky ("auto") warns and falls back.
        return False
    kernel_solver = "jacobi" if solver == "dual" or ridge <= 0 else "cholesky"
    return capacity <= AUTO_KERNEL_MAX[kernel_solver]


def _as_estimator(model, rcond, ridge, prior, solver) -> Estimator:
    if isinstance(model, Dictionary):
        return edmd_estimator(model, rcond=rcond, ridge=ridge, prior=prior, solver=solver)
    if isinstance(model, Estimator):
        if rcond is not None or ridge or prior is not None or solver != "auto":
            raise ValueError("online_predictions: rcond/ridge/prior/solver configure the EDMD "
                             "estimator built from a Dictionary; set them on your Estimator instead")
        return model
    raise TypeError(f"online_predictions: model must be a Dictionary or an Estimator; got {type(model).__name__}")


def _predict_many(fit, predict, params0, X, U, n_ts, capacity, method):
    """``(K, T + 1, n)`` predictions of one trajectory for every ``N_T`` in ``n_ts``."""
    return _batched(lambda nt: online_scan(fit, predict, X, U, nt, params0, capacity=capacity, method=method), n_ts)


def _init_params(init, X, U, capacity):
    return init(sliding_window(pair_arrays(X, U, capacity), 0, capacity, capacity))


def _online_many(fit, predict, X, U, n_ts, params0, capacity, method):
    return _predict_many(fit, predict, params0, X, U, n_ts, capacity, method)


# Kept for callers that fit their own estimator (benchmarks): params0 given, one trajectory.
_online_jit = jax.jit(_online_many, static_argnums=(0, 1, 6, 7))


def _batched(fn, *args):
    """``jax.vmap(fn)(*args)`` over the leading axis; a leading axis of size 1 is mapped by hand.

    Same result; XLA CPU compiles a size-1 batch axis into markedly slower code (measured: a
    200-step kernel-route call 0.64 ms under ``vmap`` of size 1 against 0.33 ms without).
    """
    if args[0].shape[0] == 1:
        return jax.tree_util.tree_map(lambda a: a[None], fn(*(a[0] for a in args)))
    return jax.vmap(fn)(*args)


def _shaped(P, squeeze):
    """``P (B, K, T + 1, n)`` without the axes named in ``squeeze`` ("window", "batch"), in-program."""
    if "window" in squeeze:
        P = P[:, 0]
    return P[0] if "batch" in squeeze else P


@partial(jax.jit, static_argnames=("options", "capacity", "method", "squeeze"))
def _dictionary_call(dictionary, prior, X, U, n_ts, *, options, capacity, method, squeeze=()):
    """EDMD on ``dictionary`` for a batch ``X (B, T + 1, n)``: ``(B, K, T + 1, n)`` (one program)."""
    TRACE_COUNT["online"] += 1
    rcond, ridge, prior_mode, solver = options
    dictionary = jax.tree_util.tree_map(lambda a: jnp.asarray(a, X.dtype), dictionary)
    prior_arg = "previous" if prior_mode == "previous" else prior
    est = edmd_estimator(dictionary, rcond=rcond, ridge=ridge, prior=prior_arg, solver=solver)

    def _one(x, u):
        return _predict_many(est.fit, est.predict, _init_params(est.init, x, u, capacity), x, u, n_ts, capacity, method)

    return _shaped(_batched(_one, X, U), squeeze)


def _params_from_shapes(init, X, U, capacity: int):
    """An estimator's initial parameters, from an empty window of the data's shapes and dtype.

    ``init`` depends only on the window's shapes (the :class:`Estimator` contract), so it runs
    once on the host and its parameters enter the compiled call as arrays: estimators that
    differ only in the numbers they close over then share one compilation.
    """
    dtype = jax.dtypes.canonicalize_dtype(X.dtype)     # float64 host data run as float32 without x64
    zeros = lambda k: jnp.zeros((capacity, k), dtype)  # noqa: E731
    n, m = X.shape[-1], U.shape[-1]
    return init(Window(zeros(n), zeros(m), zeros(n), zeros(m), jnp.zeros((capacity,), dtype)))


@partial(jax.jit, static_argnames=("fit", "predict", "capacity", "method", "squeeze"))
def _estimator_call(X, U, n_ts, params0, *, fit, predict, capacity, method, squeeze=()):
    """Any estimator for a batch ``X (B, T + 1, n)``: ``(B, K, T + 1, n)`` (one program)."""
    TRACE_COUNT["online"] += 1
    return _shaped(_batched(lambda x, u: _predict_many(fit, predict, params0, x, u, n_ts, capacity, method), X, U),
                   squeeze)


@partial(jax.jit, static_argnames=("capacity", "ridge", "solver", "squeeze"))
def _kernel_call(dictionary, prior_readout, X, U, n_ts, rcond=None, *, capacity, ridge, solver="auto", squeeze=()):
    """The kernel route for a batch ``X (B, T + 1, n)``: ``(B, K, T + 1, n)`` (one program), and the
    number of windows whose Cholesky dropped an unresolved sample (:class:`KernelOnlineResult`)."""
    TRACE_COUNT["online"] += 1
    dictionary = jax.tree_util.tree_map(lambda a: jnp.asarray(a, X.dtype), dictionary)
    readout = None if prior_readout is None else prior_readout.astype(X.dtype)

    def _one(x, u):
        def _fit(nt):
            res = kernel_online_fit(dictionary, x, u, nt, capacity=capacity, ridge=ridge, prior_readout=readout,
                                    rcond=rcond, solver=solver)
            return res.predictions, jnp.sum(res.dropped > 0)

        return _batched(_fit, n_ts)

    P, unresolved = _batched(_one, X, U)
    return _shaped(P, squeeze), jnp.sum(unresolved)


def _float_array(value, dtype=None):
    """``value`` as a floating NumPy array on the host (integers become the default float)."""
    a = np.asarray(value) if dtype is None else np.asarray(value, dtype)
    if a.dtype.kind not in "f":
        a = a.astype(jnp.result_type(float))
    return a


def _check_inputs(X, U, window, capacity):
    """Host-side (NumPy) checks of :func:`online_predictions`; returns the normalised arguments."""
    where = "online_predictions"
    if np.ndim(X) not in (2, 3):
        raise ShapeError(f"X in {where} must be (T + 1, n) or a batch (B, T + 1, n) of equal-length trials; "
                         f"got shape {np.shape(X)}")
    batched = np.ndim(X) == 3
    X = _float_array(X)
    U = _float_array(U, X.dtype)
    Xb, Ub = (X, U) if batched else (X[None], U[None])
    if U.ndim != X.ndim or Ub.ndim != 3 or Ub.shape[0] != Xb.shape[0] or Ub.shape[1] != Xb.shape[1] - 1:
        want = f"({Xb.shape[0]}, {Xb.shape[1] - 1}, m)" if batched else f"({Xb.shape[1] - 1}, m)"
        hint = ""
        if Ub.ndim == 3 and Ub.shape[1] == Xb.shape[2] - 1:
            hint = f"; X has shape {np.shape(X)}, rows are samples: is X transposed?"
        raise ShapeError(f"U in {where} must have shape {want} (one row less than X per trial); got {np.shape(U)}"
                         + hint)
    T = Ub.shape[1]
    scalar = np.ndim(window) == 0
    n_ts = np.atleast_1d(np.asarray(window))
    if n_ts.dtype.kind not in "iu" or n_ts.ndim != 1 or len(n_ts) == 0:
        raise ShapeError(f"{where}: window must be an int or a sequence of ints; got {window!r}")
    if n_ts.min() < 1 or n_ts.max() > T:
        raise DataError(f"{where}: every window N_T must satisfy 1 <= N_T <= T = {T} "
                        f"(the number of pairs); got {n_ts.tolist()}")
    capacity = int(n_ts.max()) if capacity is None else int(capacity)
    if capacity < n_ts.max():
        raise ShapeError(f"{where}: capacity {capacity} is smaller than the largest window {n_ts.max()}")
    with np.errstate(invalid="ignore"):
        finite = (np.isfinite(Xb[:, :-1]).all(-1) & np.isfinite(Ub).all(-1) & np.isfinite(Xb[:, 1:]).all(-1)).any(-1)
    if not finite.all():
        which = "" if not batched else f" of trial(s) {np.flatnonzero(~finite).tolist()}"
        raise DataError(f"{where}: no snapshot pair{which} is finite; check the data for NaN/inf")
    return Xb, Ub, n_ts.astype(np.int32), capacity, scalar, batched


def online_predictions(model, X, U, window: int | Sequence[int], *, capacity: int | None = None,
                       rcond=None, ridge: float = 0.0, prior=None, solver: str = "auto",
                       method: str = "auto"):
    """One-step online predictions over a whole trajectory (paper Alg. 1, modelling part).

    Args:
      model: a :class:`~koopjax.dictionaries.Dictionary` (ACD-EDMD with the options below)
        or any :class:`~koopjax.estimators.base.Estimator` (EDMDc, SINDy, LSTM, ...).
      X: ``(T + 1, n)`` states, NaN for occluded samples (such pairs are masked out), or a
        batch ``(B, T + 1, n)`` of equal-length trials (each its own trajectory).
      U: ``(T, m)`` inputs, or ``(B, T, m)`` with a batch.
      window: ``N_T``, or a sequence of ``K`` values of ``N_T`` evaluated together by ``vmap``.
      capacity: static window capacity (default ``max(window)``); keep it fixed across calls
        to reuse one compilation.
      rcond, ridge, prior, solver: EDMD options, see :func:`koopjax.estimators.edmd.edmd_estimator`.
      method: ``"auto"`` (default: for a Dictionary with inputs and without the
        ``"previous"`` prior ``"kernel"`` up to a capacity of :data:`AUTO_KERNEL_MAX` (12 for
        the pseudo-inverse, 32 with ``ridge > 0``) and ``"vmap"`` above, or where ``solver``
        names a route only ``"vmap"`` has (``"primal"``, ``"svd"``, and ``"dual"`` with
        ``ridge > 0``, which the kernel route resolves less well in float32); ``"scan"`` otherwise;
        same answers),
        ``"scan"`` (sequential, any estimator, any prior), ``"vmap"`` (all steps in
        parallel; estimators that ignore the previous fit) or ``"kernel"`` (the
        sliding-window dual route of :mod:`koopjax.online.kernel`, fastest; needs a
        Dictionary and no ``"previous"`` prior; ``ridge > 0`` uses its Cholesky solver,
        ``ridge = 0`` or ``solver="dual"`` its LAPACK-free pseudo-inverse).

    Returns:
      ``([B,] [K,] T + 1, n)``: ``(T + 1, n)`` for one trajectory and an int window, with a
      leading ``B`` for a batch and a ``K`` axis for a sequence of windows; NaN where no
      prediction exists yet (``t + 1 <= N_T``) or could not be made.

    Raises:
      ShapeError: bad shapes or lengths. DataError: a window longer than the data, or a
      trajectory without any finite pair.
    """
    Xb, Ub, n_ts, capacity, scalar, batched = _check_inputs(X, U, window, capacity)
    squeeze = ("window",) * scalar + ("batch",) * (not batched)   # dropped inside the one jitted call
    n, m = Xb.shape[-1], Ub.shape[-1]
    if method not in METHODS:
        raise ValueError(f"online_predictions: method must be one of {METHODS}; got {method!r}")
    if isinstance(model, Dictionary) and (model.state_dim != n or model.input_dim not in (0, m)
                                          or (method == "kernel" and model.input_dim != m)):
        raise ShapeError(f"online_predictions: the dictionary expects {model.state_dim} states and "
                         f"{model.input_dim} inputs; data have {n} and {m}")
    automatic = method == "auto"
    if method == "auto":
        if isinstance(model, Dictionary) and not isinstance(prior, str):
            # the kernel route gives the same fits as "vmap" (tests), without a LAPACK call
            method = ("kernel" if model.input_dim == m and ridge >= 0 and auto_takes_kernel(solver, ridge, capacity)
                      else "vmap")
        else:
            method = "scan"
    if method == "kernel":
        if not isinstance(model, Dictionary) or ridge < 0 or isinstance(prior, str):
            raise ValueError("online_predictions: method='kernel' needs a Dictionary, ridge >= 0 and "
                             "prior=None or a fitted EDMDModel (not 'previous'); use method='scan'")
        if not _kernel_takes(solver, ridge):
            raise ConfigError(f"online_predictions: method='kernel' takes solver 'auto', 'dual' or 'cholesky' "
                              f"(ridge > 0); got solver={solver!r} with ridge={ridge!r}")
        readout = None if prior is None else prior.readout
        kernel_solver = _KERNEL_SOLVER[solver]
        P, unresolved = _kernel_call(model, readout, Xb, Ub, n_ts,
                                     None if rcond is None else np.asarray(rcond, Xb.dtype), capacity=capacity,
                                     ridge=float(ridge), solver=kernel_solver, squeeze=squeeze)
        unresolved = int(unresolved)
        if unresolved:
            fallback = automatic and not isinstance(prior, str)
            total = Xb.shape[0] * len(n_ts) * Ub.shape[1]
            warnings.warn(
                f"online_predictions: ridge={ridge:g} is below what {jnp.asarray(P).dtype} resolves in "
                f"{unresolved} of {total} window fits (the kernel route's regularised window Gram does not "
                "resolve every sample there: their fits follow rounding, not the data); "
                + ("recomputed on the per-window LAPACK route (method='vmap'), whose precision floor takes "
                   "over there. " if fallback else "")
                + "Raise the ridge, or compute in float64 (jax_enable_x64)", RankWarning, stacklevel=2)
            if fallback:
                options = (None if rcond is None else float(rcond), float(ridge), "zero" if prior is None else "fixed",
                           solver)
                P = _dictionary_call(model, prior, Xb, Ub, n_ts, options=options, capacity=capacity,
                                     method="vmap", squeeze=squeeze)
    elif isinstance(model, Dictionary):
        if isinstance(prior, str) and prior != "previous":
            raise ValueError(f"online_predictions: prior must be None, 'previous' or an EDMDModel; got {prior!r}")
        mode = "previous" if isinstance(prior, str) else ("zero" if prior is None else "fixed")
        options = (None if rcond is None else float(rcond), float(ridge), mode, solver)
        P = _dictionary_call(model, None if mode != "fixed" else prior, Xb, Ub, n_ts, options=options,
                             capacity=capacity, method=method, squeeze=squeeze)
    else:
        est = _as_estimator(model, rcond, ridge, prior, solver)
        params0 = _params_from_shapes(est.init, Xb, Ub, capacity)
        P = _estimator_call(Xb, Ub, n_ts, params0, fit=est.fit, predict=est.predict, capacity=capacity,
                            method=method, squeeze=squeeze)
    return P
