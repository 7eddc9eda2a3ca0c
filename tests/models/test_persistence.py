"""Persistence baseline: returns the current state, under jit and vmap, for any window."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.estimators.base import make_window
from koopjax.models import persistence_estimator


def test_persistence_predicts_current_state_under_jit_and_vmap():
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(6, 9)).astype(np.float32), rng.uniform(.2, .35, (6, 2))
    est = persistence_estimator()
    w = make_window(X[:5], U[:5], X[1:6], weights=np.array([0, 1, 1, 0, 1.]))
    params = jax.jit(est.fit)(est.init(w), w)
    assert int(params.count) == 3
    np.testing.assert_array_equal(jax.jit(est.predict)(params, X[5], U[5]), X[5])
    stacked = jax.tree.map(lambda a: jnp.stack([a, a]), w)
    batched = jax.vmap(est.fit, (None, 0))(params, stacked)
    np.testing.assert_array_equal(batched.count, [3, 3])
    out = jax.vmap(est.predict, (None, 0, 0))(params, X, U[:6].astype(np.float32))
    assert out.dtype == jnp.float32
    np.testing.assert_array_equal(out, X)
