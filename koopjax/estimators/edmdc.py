"""EDMDc (Korda & Mezić 2018): the lifted linear model ``z+ = A z + B u``, ``x = C z``.

The dictionary lifts the state only (``input_dim == 0``); inputs enter the lifted model
linearly. ``[A B]`` solves ``min Σ ‖Ψ(x_{m+1}) - A Ψ(x_m) - B u_m‖²`` and ``C`` solves
``min Σ ‖x̃_m - C Ψ(x_m)‖²`` (the selection of the raw states when the dictionary holds
them), both with the same tolerance and ridge as EDMD. The two problems share the weights:
they are solved by one batched factorisation (:func:`~koopjax.estimators.linalg.weighted_lstsq_many`,
``Ψ(X)`` zero-padded to the width of ``[Ψ(X), U]``), never two independent LAPACK calls.
Rollouts stay in the lifted space, which is what makes the model usable in a linear MPC.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from koopjax import _validation as V
from koopjax.dictionaries.base import Dictionary
from koopjax.errors import DataError, ShapeError
from koopjax.estimators.base import Estimator, Window, make_window
from koopjax.estimators.edmd import EDMDOptions, _lift_pairs, check_pairs, warn_rank_loss
from koopjax.estimators.linalg import choose_route, weighted_lstsq_many


class EDMDcModel(NamedTuple):
    """A fitted lifted linear model (pytree).

    Attributes:
      dictionary: the state-only dictionary.
      A: ``(N, N)`` lifted state matrix.
      B: ``(N, m)`` lifted input matrix (physical input units).
      C: ``(n, N)`` readout to the normalised state.
      rank: ``()`` numerical rank of the weighted ``[Ψ(X), U]`` (the ``[A B]`` solve).
      count: ``()`` pairs used.
      discarded_energy: ``()`` fraction of the ``[A B]`` Gram's trace discarded.
      condition: ``()`` condition number of the kept part of the ``[A B]`` Gram.
      readout_rank: ``()`` numerical rank of the weighted ``Ψ(X)`` (the ``C`` solve).
      readout_discarded_energy: ``()`` fraction of the ``C`` Gram's trace discarded.
    """

    dictionary: Dictionary
    A: jax.Array
    B: jax.Array
    C: jax.Array
    rank: jax.Array
    count: jax.Array
    discarded_energy: jax.Array | None = None
    condition: jax.Array | None = None
    readout_rank: jax.Array | None = None
    readout_discarded_energy: jax.Array | None = None

    def predict_one(self, x, u):
        """One step ``x̂+ = C (A Ψ(x) + B u)`` in physical units."""
        z = self.dictionary.lift(x)
        return self.dictionary.denormalize_state(self.C @ (self.A @ z + self.B @ u))

    def rollout(self, x0, U):
        """Lifted-space rollout: ``z_0 = Ψ(x0)``, ``z_{k+1} = A z_k + B u_k``; ``(T + 1, n)``."""
        def _step(z, u):
            z = self.A @ z + self.B @ u
            return z, z

        x0 = jnp.asarray(x0)
        z0 = self.dictionary.lift(x0)
        _, Z = jax.lax.scan(_step, z0, jnp.asarray(U, z0.dtype))
        X = jax.vmap(lambda z: self.dictionary.denormalize_state(self.C @ z))(Z)
        return jnp.concatenate([x0[None], X], axis=0)


def fit_edmdc_window(dictionary: Dictionary, window: Window, options: EDMDOptions = EDMDOptions()) -> EDMDcModel:
    """Fits EDMDc on a masked window (pure, jittable; ``options`` static)."""
    N = dictionary.dim
    Z = _lift_pairs(dictionary, window.X, None)
    Z_next = _lift_pairs(dictionary, window.X_next, None)
    regressors = jnp.concatenate([Z, window.U.astype(Z.dtype)], axis=1)
    res, out = weighted_lstsq_many([(regressors, Z_next, None), (Z, dictionary.normalize_state(window.X), None)],
                                   window.weights, rcond=options.rcond, ridge=options.ridge,
                                   solver=options.solver)
    return EDMDcModel(dictionary, res.W[:N].T, res.W[N:].T, out.W.T, res.rank, res.count,
                      res.discarded_energy, res.condition, out.rank, out.discarded_energy)


_fit_jit = jax.jit(fit_edmdc_window, static_argnums=(2,))


def fit_edmdc(dictionary: Dictionary, X, U, X_next, *, weights=None, rcond=None,
              ridge: float = 0.0, solver: str = "auto") -> EDMDcModel:
    """Fits ``z+ = A z + B u``, ``x = C z`` on snapshot pairs.

    Args:
      dictionary: a *state-only* dictionary (``input_dim == 0``), e.g.
        ``rbf_dictionary(centers)`` or ``polynomial_dictionary(n, 2)``.
      X: ``(M, n)``; U: ``(M, m)``; X_next: ``(M, n)``.
      weights, rcond, ridge, solver: as :func:`koopjax.estimators.edmd.fit_edmd`.

    Returns:
      :class:`EDMDcModel`; use :func:`koopjax.predict` / :func:`koopjax.rollout`.
    """
    if dictionary.input_dim:
        raise ShapeError(f"fit_edmdc: the dictionary must lift the state only (input_dim=0); it has "
                         f"input_dim={dictionary.input_dim}. Build it with input_dim=0.")
    check_pairs(dictionary, X, None, X_next)
    if U is None or jnp.ndim(U) != 2 or jnp.shape(U)[0] != jnp.shape(X)[0]:
        raise ShapeError(f"fit_edmdc: U must be (M, m) with M = {jnp.shape(X)[0]}; got {jnp.shape(U) if U is not None else None}")
    V.check_fit_options("fit_edmdc", jnp.shape(X)[0], weights=weights, ridge=ridge, rcond=rcond)
    window = make_window(X, U, X_next, U, weights)
    if int(window.count()) == 0:
        raise DataError("fit_edmdc: every snapshot pair has a non-finite entry or zero weight")
    model = _fit_jit(dictionary, window, EDMDOptions(rcond=rcond, ridge=float(ridge), solver=solver))
    m = jnp.shape(U)[1]
    route = choose_route(window.capacity, dictionary.dim + m, solver)   # one route for both solves
    warn_rank_loss("fit_edmdc ([A B] solve)", model.rank, model.count, dictionary.dim + m, float(ridge),
                   model.discarded_energy, route, rcond)
    warn_rank_loss("fit_edmdc (C solve)", model.readout_rank, model.count, dictionary.dim, float(ridge),
                   model.readout_discarded_energy, route, rcond)
    return model


def edmdc_estimator(dictionary: Dictionary, *, rcond=None, ridge: float = 0.0,
                    solver: str = "auto") -> Estimator:
    """EDMDc as an :class:`Estimator`; params are an :class:`EDMDcModel`."""
    if dictionary.input_dim:
        raise ShapeError("edmdc_estimator: the dictionary must be state-only (input_dim=0)")
    options = EDMDOptions(rcond=rcond, ridge=float(ridge), solver=solver)
    N, n = dictionary.dim, dictionary.state_dim

    def init(window: Window) -> EDMDcModel:
        dtype = window.X.dtype
        m = window.U.shape[-1]
        d = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), dictionary)
        zero_i, zero_f = jnp.zeros((), jnp.int32), jnp.zeros((), dtype)
        return EDMDcModel(d, jnp.zeros((N, N), dtype), jnp.zeros((N, m), dtype),
                          jnp.zeros((n, N), dtype), zero_i, zero_i, zero_f, zero_f, zero_i, zero_f)

    return Estimator(init, _EDMDcFit(options), lambda p, x, u: p.predict_one(x, u))


@dataclasses.dataclass(frozen=True)
class _EDMDcFit:
    """``fit(params, window)`` of :func:`edmdc_estimator`; hashable by its options (jit-able directly)."""

    options: EDMDOptions

    def __call__(self, params: EDMDcModel, window: Window) -> EDMDcModel:
        model = fit_edmdc_window(params.dictionary, window, self.options)
        dtype = window.X.dtype
        return model._replace(rank=model.rank.astype(jnp.int32), count=model.count.astype(jnp.int32),
                              discarded_energy=model.discarded_energy.astype(dtype),
                              condition=model.condition.astype(dtype),
                              readout_rank=model.readout_rank.astype(jnp.int32),
                              readout_discarded_energy=model.readout_discarded_energy.astype(dtype))
