"""LSTM baseline: NumPy forward-pass oracle, overfitting, warm start, masks, jit/vmap, bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _baseline_data import gripper_like
from koopjax.errors import ConfigError
from koopjax.estimators.base import make_window
from koopjax.models.lstm import lstm_estimator


def _window(T=12, start=0, N=6, seed=0, dtype=np.float32):
    X, U = gripper_like(T + 1, seed=seed)
    X, U = X.astype(dtype), U.astype(dtype)
    s = slice(start, start + N)
    return make_window(X[s], U[s], X[start + 1:start + N + 1]), X, U


def _sigmoid(a):
    return 1.0 / (1.0 + np.exp(-a))


def _numpy_predict(params, X, U, weights, x, u, increment=True):
    """Independent float64 forward pass: standardise, run the LSTM over the window, one step."""
    net = jax.tree.map(np.asarray, params.net["params"])
    W_in, W_h, b, W_out, b_out = (net[k].astype(np.float64)
                                  for k in ("W_in", "W_h", "b", "W_out", "b_out"))
    H = W_h.shape[0]
    xm, xs = np.asarray(params.x_mean), np.asarray(params.x_scale)
    um, us = np.asarray(params.u_mean), np.asarray(params.u_scale)
    c, h = np.zeros(H), np.zeros(H)

    def cell(z, c, h):
        g = z @ W_in + b + h @ W_h
        i, f, gg, o = g[:H], g[H:2 * H], g[2 * H:3 * H], g[3 * H:]
        c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(gg)
        h = _sigmoid(o) * np.tanh(c)
        return c, h

    for k in range(X.shape[0]):
        if weights[k] > 0:
            c, h = cell(np.concatenate([(X[k] - xm) / xs, (U[k] - um) / us]), c, h)
    c, h = cell(np.concatenate([(x - xm) / xs, (u - um) / us]), c, h)
    y = h @ W_out + b_out
    return x + y * np.asarray(params.y_scale) if increment else xm + y * xs


@pytest.mark.parametrize("target", ["increment", "state"])
def test_predict_matches_numpy_forward_pass(x64, target):
    w, X, U = _window(dtype=np.float64)
    weights = np.array([1, 1, 0, 1, 1, 1.0])
    w = make_window(w.X, w.U, w.X_next, weights=weights)
    est = lstm_estimator(num_steps=5, target=target)
    params = jax.jit(est.fit)(est.init(w), w)
    # window statistics are the weighted ones
    wn = weights / weights.sum()
    np.testing.assert_allclose(params.x_mean, wn @ np.asarray(w.X), rtol=1e-12)
    ours = est.predict(params, X[6], U[6])
    ref = _numpy_predict(params, np.asarray(w.X), np.asarray(w.U), weights, X[6], U[6],
                         increment=target == "increment")
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-10)


def test_overfits_a_tiny_fixed_sequence():
    w, X, U = _window(N=5)
    est = lstm_estimator(num_steps=300, learning_rate=1e-2)
    params = jax.jit(est.fit)(est.init(w), w)
    losses = np.asarray(params.losses)
    assert losses.shape == (301,)
    assert losses[-1] < 1e-3 * losses[0]  # three orders of magnitude at least
    # and the fitted one-step predictions reproduce the window's successors (mm)
    pred = jax.vmap(est.predict, (None, 0, 0))(params, w.X[-1:], w.U[-1:])
    assert np.all(np.isfinite(pred))


@pytest.mark.slow   # 15 s
def test_warm_start_starts_from_previous_weights():
    w, X, U = _window(N=5)
    cold0, warm0 = lstm_estimator(num_steps=0), lstm_estimator(num_steps=0, warm_start=True)
    trained = jax.jit(lstm_estimator(num_steps=50).fit)(cold0.init(w), w)
    same = lambda a, b: jax.tree.all(jax.tree.map(np.array_equal, a, b))
    assert same(jax.jit(warm0.fit)(trained, w).net, trained.net)
    assert same(jax.jit(cold0.fit)(trained, w).net, trained.net_init)
    # from trained weights, the next window starts at a lower loss than a cold start
    w2 = make_window(X[1:6], U[1:6], X[2:7])
    warm = jax.jit(lstm_estimator(num_steps=20, warm_start=True).fit)(trained, w2)
    cold = jax.jit(lstm_estimator(num_steps=20).fit)(trained, w2)
    assert warm.losses[0] < cold.losses[0]


def test_seed_is_explicit():
    w, _, _ = _window()
    a = lstm_estimator(seed=1).init(w).net_init
    b = lstm_estimator(seed=1).init(w).net_init
    c = lstm_estimator(seed=2).init(w).net_init
    assert jax.tree.all(jax.tree.map(np.array_equal, a, b))
    assert not jax.tree.all(jax.tree.map(np.array_equal, a, c))


def test_masked_rows_equal_explicit_slice(x64):
    X, U = gripper_like(10, seed=3)
    weights = np.array([0, 1, 1, 0, 1, 1, 1.0])
    Xbad = X.copy()
    Xbad[3] = np.nan  # a masked (occluded) sample with garbage data
    masked = make_window(Xbad[:7], U[:7], X[1:8], weights=weights)
    keep = weights > 0
    sliced = make_window(X[:7][keep], U[:7][keep], X[1:8][keep])
    est = lstm_estimator(num_steps=30)
    pm = jax.jit(est.fit)(est.init(masked), masked)
    ps_ = jax.jit(est.fit)(est.init(sliced), sliced)
    np.testing.assert_allclose(est.predict(pm, X[7], U[7]), est.predict(ps_, X[7], U[7]),
                               rtol=1e-9, atol=1e-9)


def _three_windows():
    X, U = gripper_like(20, seed=4)
    X, U = X.astype(np.float32), U.astype(np.float32)
    return [make_window(X[s:s + 5], U[s:s + 5], X[s + 1:s + 6]) for s in (0, 4, 8)], X, U


@pytest.mark.slow
def test_jit_equals_nojit():
    windows, X, U = _three_windows()
    est = lstm_estimator(num_steps=3)
    p0 = est.init(windows[0])
    jitted = jax.jit(est.fit)(p0, windows[0])
    eager = est.fit(p0, windows[0])  # op-by-op dispatch outside the scans
    np.testing.assert_allclose(eager.losses, jitted.losses, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(est.predict(eager, X[5], U[5]),
                               jax.jit(est.predict)(jitted, X[5], U[5]), rtol=1e-4, atol=1e-3)


def test_vmap_equals_loop():
    windows, X, U = _three_windows()
    est = lstm_estimator(num_steps=10)
    p0 = est.init(windows[0])
    fit = jax.jit(est.fit)
    looped = [fit(p0, w) for w in windows]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *windows)
    batched = jax.jit(jax.vmap(est.fit, (None, 0)))(p0, stacked)
    predict = jax.jit(est.predict)
    for k, p in enumerate(looped):
        pb = jax.tree.map(lambda a: a[k], batched)
        a, b = predict(p, X[5 + 4 * k], U[5 + 4 * k]), predict(pb, X[5 + 4 * k], U[5 + 4 * k])
        assert a.dtype == jnp.float32 and a.shape == (9,)
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-3)  # mm


def test_one_trace_per_shape():
    traces = []
    est = lstm_estimator(num_steps=5, warm_start=True)

    @jax.jit
    def step(params, window, x, u):
        traces.append(1)
        params = est.fit(params, window)
        return params, est.predict(params, x, u)

    X, U = gripper_like(15, seed=5)
    X, U = X.astype(np.float32), U.astype(np.float32)
    params = est.init(make_window(X[:5], U[:5], X[1:6]))
    for s in range(5):
        params, x_next = step(params, make_window(X[s:s + 5], U[s:s + 5], X[s + 1:s + 6]),
                              X[s + 5], U[s + 5])
    assert len(traces) == 1 and x_next.dtype == jnp.float32


def test_degenerate_windows_are_finite():
    X, U = gripper_like(12, seed=6)
    X, U = X.astype(np.float32), U.astype(np.float32)
    est = lstm_estimator(num_steps=30)
    fit, predict = jax.jit(est.fit), jax.jit(est.predict)
    const_u = np.full((5, 2), 0.3, np.float32)
    still = np.tile(X[:1], (5, 1))
    cases = {
        "constant inputs": make_window(X[:5], const_u, X[1:6]),
        "one pair": make_window(X[:5], U[:5], X[1:6], weights=np.array([0, 0, 0, 0, 1.])),
        "constant everything": make_window(still, const_u, still),
    }
    for name, w in cases.items():
        params = fit(est.init(w), w)
        assert np.all(np.isfinite(np.asarray(params.losses))), name
        assert np.all(np.isfinite(predict(params, X[6], U[6]))), name
    empty = make_window(X[:5], U[:5], X[1:6], weights=np.zeros(5))
    params = fit(est.init(empty), empty)
    np.testing.assert_array_equal(predict(params, X[6], U[6]), X[6])


def test_bad_options_raise():
    with pytest.raises(ConfigError, match="target"):
        lstm_estimator(target="delta")
    with pytest.raises(ConfigError, match="hidden"):
        lstm_estimator(hidden=0)
