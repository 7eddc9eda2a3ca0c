"""The common model interface: windows of snapshot pairs and pure estimators.

Every model family (ACD-EDMD, EDMDc, SINDy, LSTM, persistence) is an :class:`Estimator`, a
NamedTuple of three pure functions closed over the family's hyper-parameters, in the style
of ``optax.GradientTransformation``::

    est = edmd_estimator(gripper_dictionary(), rcond=1e-6)
    params = est.init(window)              # arrays of the right shapes (zeros)
    params = est.fit(params, window)       # refit on a window; previous params available
    x_next = est.predict(params, x, u)     # one-step prediction, (n,)

The library does not jit; callers do (``jax.jit(est.fit)``). Because ``fit`` receives the
previous parameters, warm starts (LSTM) and priors toward the previous model come for free.

A :class:`Window` is a fixed-capacity buffer of snapshot pairs plus weights: padding and
masked (occluded) pairs have weight 0 and *finite* (zeroed) data, so one compiled function
serves every ``N_T`` up to the capacity and ``vmap`` runs many ``N_T`` at once.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from koopjax.errors import ShapeError

Array = jax.Array
Params = Any  # a pytree of arrays


class Window(NamedTuple):
    """A masked window of ``capacity`` snapshot pairs ``(x_m, u_m) -> (x_{m+1}, u_{m+1})``.

    Attributes:
      X: ``(capacity, n)`` states ``x_m``.
      U: ``(capacity, m)`` inputs ``u_m`` applied at ``x_m``.
      X_next: ``(capacity, n)`` successor states ``x_{m+1}``.
      U_next: ``(capacity, m)`` inputs ``u_{m+1}`` (needed for a square Koopman matrix).
      weights: ``(capacity,)`` non-negative pair weights; 0 marks padding or a masked pair.
        Rows with weight 0 hold zeros, never NaN.
    """

    X: Array
    U: Array
    X_next: Array
    U_next: Array
    weights: Array

    @property
    def capacity(self) -> int:
        return self.X.shape[-2]

    def count(self) -> Array:
        """Number of pairs with positive weight, as a scalar array."""
        return jnp.sum(self.weights > 0)


class Estimator(NamedTuple):
    """A model family as three pure functions (see module docstring).

    Attributes:
      init: ``init(window) -> params``; shapes depend only on the window's shapes.
      fit: ``fit(params, window) -> params``; refit on ``window``. ``params`` are the previous
        fit (or ``init``'s), used for warm starts or priors, ignored otherwise.
      predict: ``predict(params, x, u) -> x_next`` with ``x (n,)``, ``u (m,)``.
    """

    init: Callable[[Window], Params]
    fit: Callable[[Params, Window], Params]
    predict: Callable[[Params, Array, Array], Array]


def _check_window_shapes(X, U, X_next, U_next, weights) -> None:
    """Static shape checks of :func:`make_window` (trace time, free under jit)."""
    if len(X) != 2 or len(U) != 2:
        raise ShapeError(f"make_window: X must be (M, n) and U (M, m); got shapes {X} and {U}")
    M = X[0]
    for name, shape, want in (("U", U, (M, U[1])), ("X_next", X_next, X), ("U_next", U_next, (M, U[1])),
                              ("weights", weights, (M,))):
        if shape is not None and tuple(shape) != tuple(want):
            raise ShapeError(f"make_window: {name} must have shape {tuple(want)} (X is {X}, U is {U}); got {shape}")


def make_window(X, U, X_next, U_next=None, weights=None) -> Window:
    """Builds a :class:`Window` from explicit pairs, masking pairs with non-finite entries.

    Args:
      X: ``(M, n)`` states.
      U: ``(M, m)`` inputs.
      X_next: ``(M, n)`` successor states.
      U_next: ``(M, m)`` successor inputs; defaults to ``U`` shifted by one with the last row
        repeated (only the square Koopman matrix of EDMD uses it; a derived next input that
        is missing falls back to ``u_m`` instead of masking the pair).
      weights: ``(M,)`` pair weights, default ones.

    Returns:
      A window whose non-finite pairs have weight 0 and zeroed data. Jittable.
    """
    X, U, X_next = jnp.asarray(X), jnp.asarray(U), jnp.asarray(X_next)
    _check_window_shapes(X.shape, U.shape, X_next.shape, None if U_next is None else jnp.shape(U_next),
                         None if weights is None else jnp.shape(weights))
    derived = U_next is None
    if derived:
        U_next = jnp.concatenate([U[1:], U[-1:]], axis=0)
        # Derived next inputs only feed the square K; a missing one must not drop the pair.
        U_next = jnp.where(jnp.isfinite(U_next), U_next, U)
    U_next = jnp.asarray(U_next)
    if weights is None:
        weights = jnp.ones(X.shape[0], dtype=X.dtype)
    finite = (jnp.all(jnp.isfinite(X), -1) & jnp.all(jnp.isfinite(U), -1)
              & jnp.all(jnp.isfinite(X_next), -1) & jnp.all(jnp.isfinite(U_next), -1))
    weights = jnp.where(finite, jnp.asarray(weights, X.dtype), 0.0)
    keep = (weights > 0)[:, None]
    return Window(jnp.where(keep, X, 0.0), jnp.where(keep, U, 0.0),
                  jnp.where(keep, X_next, 0.0), jnp.where(keep, U_next, 0.0), weights)
