"""Fixtures for the control tests: float64 mode and a linear model of the common interface."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from koopjax.estimators.base import Estimator


@pytest.fixture
def x64():
    """Runs the test in float64 and restores the previous setting."""
    previous = jax.config.read("jax_enable_x64")
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)


def linear_estimator(ridge: float = 1e-6) -> Estimator:
    """``x+ = A x + B u + c`` fitted by weighted ridge least squares (a test-only model)."""

    def init(window):
        n, m = window.X.shape[-1], window.U.shape[-1]
        return jnp.zeros((n + m + 1, n), window.X.dtype)

    def fit(params, window):
        Phi = jnp.concatenate([window.X, window.U, jnp.ones_like(window.X[:, :1])], axis=1)
        w = window.weights[:, None]
        G = Phi.T @ (w * Phi) + ridge * jnp.eye(Phi.shape[1], dtype=Phi.dtype)
        return jnp.linalg.solve(G, Phi.T @ (w * window.X_next))

    def predict(params, x, u):
        return jnp.concatenate([x, u, jnp.ones((1,), x.dtype)]) @ params

    return Estimator(init, fit, predict)


@pytest.fixture
def make_linear_estimator():
    return linear_estimator


def random_offline_params():
    """A random but finite offline model on the grasp config's gripper dictionary, float32
    (the anchor of ``adaptive_acd_edmd`` in tests that need no real fit)."""
    import numpy as np

    from koopjax.config import load_config
    from koopjax.control.factory import gripper_model_dictionary
    from koopjax.estimators.edmd import EDMDModel, EDMDParams

    d = gripper_model_dictionary(load_config("grasp"))
    rng = np.random.default_rng(0)
    readout = jnp.asarray(0.05 * rng.normal(size=(d.dim, d.state_dim)), jnp.float32)
    d = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), d)
    model = EDMDModel(d, readout, None, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32),
                      jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32))
    return EDMDParams(model, readout)


@pytest.fixture
def make_offline_params():
    return random_offline_params
