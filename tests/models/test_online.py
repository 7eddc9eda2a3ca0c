"""The baselines through the core's online loop: identical windows, vmapped N_T, NaN policy."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from conftest import gripper_like
from koopjax.estimators.base import make_window
from koopjax.models import lstm_estimator, persistence_estimator, sindy_estimator
from koopjax.online import online_predictions

T = 12
N_TS = (3, 5)


def _explicit(est, X, U, n_t):
    """Oracle: at each t, fit on the explicit slice of the last n_t pairs, predict x_{t+1}."""
    fit, predict = jax.jit(est.fit), jax.jit(est.predict)
    out = np.full_like(X, np.nan)
    params = None
    for t in range(n_t, T):
        w = make_window(X[t - n_t:t], U[t - n_t:t], X[t - n_t + 1:t + 1])
        params = fit(est.init(w) if params is None else params, w)
        out[t + 1] = predict(params, X[t], U[t])
    return out


@pytest.mark.parametrize("name", ["sindy", "lstm", "persistence"])
def test_online_predictions_equal_explicit_windows(x64, name):
    X, U = gripper_like(T, seed=11)
    est = {"sindy": sindy_estimator(alpha=1e-2, num_iters=100),
           "lstm": lstm_estimator(num_steps=10),
           "persistence": persistence_estimator()}[name]
    P = np.asarray(online_predictions(est, X, U, list(N_TS)))
    assert P.shape == (len(N_TS), T + 1, 9)
    for k, n_t in enumerate(N_TS):
        assert np.all(np.isnan(P[k, :n_t + 1])) and np.all(np.isfinite(P[k, n_t + 1:]))
        np.testing.assert_allclose(P[k], _explicit(est, X, U, n_t), rtol=1e-7, atol=1e-7)


def test_online_lstm_warm_start_and_occlusion_stay_finite():
    X, U = gripper_like(T, seed=12)
    X, U = X.astype(np.float32), U.astype(np.float32)
    X[6, 2] = np.nan  # an occluded marker: its pairs are masked, its own prediction is NaN
    P = np.asarray(online_predictions(lstm_estimator(num_steps=10, warm_start=True), X, U, 4))
    assert P.shape == (T + 1, 9)
    finite_rows = [t for t in range(5, T + 1) if t != 7]  # x_7 is predicted from the NaN x_6
    assert np.all(np.isfinite(P[finite_rows]))
    assert np.all(np.isnan(P[7]))
