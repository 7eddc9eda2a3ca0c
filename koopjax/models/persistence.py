"""The persistence baseline ``x_{t+1} = x_t``: the floor every learned model must beat."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from koopjax.estimators.base import Estimator, Window

Array = jax.Array


class PersistenceParams(NamedTuple):
    """Attributes: count: ``()`` number of pairs in the last window (kept for diagnostics)."""

    count: Array


def persistence_estimator() -> Estimator:
    """Persistence as an :class:`~koopjax.estimators.base.Estimator`.

    Returns:
      ``Estimator(init, fit, predict)``; ``predict(params, x, u)`` returns ``x`` (``(n,)``)
      whatever the window, so it is defined even for empty windows. Pure and jittable.
    """

    def init(window: Window) -> PersistenceParams:
        return PersistenceParams(jnp.zeros((), jnp.int32))

    def fit(params: PersistenceParams, window: Window) -> PersistenceParams:
        del params
        return PersistenceParams(window.count().astype(jnp.int32))

    def predict(params: PersistenceParams, x: Array, u: Array) -> Array:
        del params, u
        return jnp.asarray(x)

    return Estimator(init, fit, predict)
