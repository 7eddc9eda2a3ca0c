"""The online loop against a NumPy per-window loop, masks, vmap and traces (RLS: test_recursive.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.errors import DataError, ShapeError
from koopjax.estimators.linalg import weighted_lstsq
from koopjax.estimators.numpy_reference import gripper_lift, online_predictions_numpy
from koopjax.online import (buffer_init, buffer_push, buffer_window, pair_arrays, sliding_window)
from koopjax.online.loop import TRACE_COUNT
from tests.conftest import gripper_like_trajectory

BOUNDS = ((-100.0, 100.0), (0.2, 0.35))


def _dictionary():
    return kj.gripper_dictionary().with_bounds(*BOUNDS)


def _numpy_reference(X, U, n_t):
    d = _dictionary()
    return online_predictions_numpy(gripper_lift, X, U, n_t, rcond=1e-12,
                                    shift=np.asarray(d.params["shift"]), scale=np.asarray(d.params["scale"]))


@pytest.mark.parametrize("n_t", [3, 5, 10])
def test_online_predictions_match_numpy_window_loop(x64, trajectory, n_t):
    X, U = trajectory
    P = kj.online_predictions(_dictionary(), X, U, n_t, rcond=1e-12)
    ref = _numpy_reference(X, U, n_t)
    assert np.array_equal(np.isnan(P), np.isnan(ref))
    np.testing.assert_allclose(P, ref, rtol=1e-6, atol=1e-6)
    assert np.all(np.isnan(P[: n_t + 1])) and np.all(np.isfinite(P[n_t + 1:]))


def test_vmap_over_windows_equals_separate_calls(x64, trajectory):
    X, U = trajectory
    many = kj.online_predictions(_dictionary(), X, U, [3, 5, 10])
    for k, n_t in enumerate((3, 5, 10)):
        single = kj.online_predictions(_dictionary(), X, U, n_t, capacity=10)
        # Two compiled programs agree to the rounding of the window solves, not bitwise: measured
        # 2e-10 relative at N_T = 10 (ill-conditioned windows), as far as either is from LAPACK.
        np.testing.assert_allclose(many[k], single, rtol=1e-8, atol=1e-8, equal_nan=True)


def test_scan_equals_vmap_method_and_jit_equals_eager(x64, trajectory):
    X, U = trajectory
    a = kj.online_predictions(_dictionary(), X, U, 5, method="scan")
    b = kj.online_predictions(_dictionary(), X, U, 5, method="vmap")
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10, equal_nan=True)
    est = kj.edmd_estimator(_dictionary())
    pairs = pair_arrays(jnp.asarray(X), jnp.asarray(U), 5)
    params0 = est.init(sliding_window(pairs, 0, 5, 5))
    from koopjax.online.loop import online_scan
    with jax.disable_jit():
        eager = online_scan(est.fit, est.predict, jnp.asarray(X), jnp.asarray(U), 5, params0, capacity=5)
    np.testing.assert_allclose(a, eager, rtol=1e-9, atol=1e-9, equal_nan=True)


def test_masked_window_equals_explicit_slice(x64, trajectory):
    X, U = trajectory
    d = _dictionary()
    pairs = pair_arrays(jnp.asarray(X), jnp.asarray(U), 10)
    t, n_t = 17, 4
    window = sliding_window(pairs, t, n_t, 10)
    Psi = d.lift_batch(jnp.asarray(X[:-1]), jnp.asarray(U))
    masked = weighted_lstsq(jax.vmap(d.lift)(window.X, window.U), d.normalize_state(window.X_next),
                            window.weights, rcond=1e-12).W
    sl = slice(t - n_t, t)
    explicit = weighted_lstsq(Psi[sl], d.normalize_state(jnp.asarray(X[1:][sl])), jnp.ones(n_t), rcond=1e-12).W
    np.testing.assert_allclose(masked, explicit, rtol=1e-8, atol=1e-10)


def test_nan_samples_are_masked_not_propagated(x64, rng):
    X, U = gripper_like_trajectory(rng, T=40)
    X[12] = np.nan  # occluded: pairs 11 and 12 invalid, no prediction from x_12
    X[25, 3] = np.nan
    P = kj.online_predictions(_dictionary(), X, U, 5, rcond=1e-12)
    ref = _numpy_reference(X, U, 5)
    assert np.array_equal(np.isnan(P), np.isnan(ref))
    np.testing.assert_allclose(P, ref, rtol=1e-6, atol=1e-6, equal_nan=True)
    assert np.isnan(P[13]).all() and np.isfinite(P[14]).all()


def test_one_trace_per_shape():
    rng = np.random.default_rng(3)
    X, U = gripper_like_trajectory(rng, T=30)
    d = _dictionary()
    kj.online_predictions(d, X.astype(np.float32), U.astype(np.float32), [3, 5])
    before = TRACE_COUNT["online"]
    for seed in range(3):
        X2, U2 = gripper_like_trajectory(np.random.default_rng(seed), T=30)
        kj.online_predictions(d.with_bounds((-90, 90)), X2.astype(np.float32), U2.astype(np.float32), [3, 5])
    assert TRACE_COUNT["online"] == before


def test_float32_online_close_to_float64(trajectory):
    X, U = trajectory
    # Same truncation in both: float32 resolves Gram eigenvalues down to ~1e-4 of the largest.
    P32 = np.asarray(kj.online_predictions(_dictionary(), X.astype(np.float32), U.astype(np.float32), 5, rcond=1e-4))
    d = _dictionary()
    ref = online_predictions_numpy(gripper_lift, X, U, 5, rcond=1e-4,
                                   shift=np.asarray(d.params["shift"]), scale=np.asarray(d.params["scale"]))
    err = np.nanmax(np.abs(P32 - ref))
    assert err < 0.05, err  # millimetres, on tips spanning ~80 mm


def test_pair_buffer_matches_sliding_window(x64, trajectory):
    X, U = trajectory
    buf = buffer_init(6, 9, 2, jnp.float64)
    pairs = pair_arrays(jnp.asarray(X), jnp.asarray(U), 6)
    push = jax.jit(buffer_push)
    for t in range(1, 15):
        buf = push(buf, X[t - 1], U[t - 1], X[t])
        w_buf = buffer_window(buf, 4)
        w_ref = sliding_window(pairs, t, 4, 6)
        for a, b in zip(w_buf[:3] + (w_buf.weights,), w_ref[:3] + (w_ref.weights,)):
            np.testing.assert_allclose(a, b)


def test_prior_toward_previous_keeps_tiny_windows_finite(rng):
    X, U = gripper_like_trajectory(rng, T=40, noise=0.5)
    P = kj.online_predictions(_dictionary(), X.astype(np.float32), U.astype(np.float32), 3,
                              ridge=1e-3, prior="previous")
    assert np.all(np.isfinite(P[4:]))


def test_online_rejects_bad_input(trajectory):
    X, U = trajectory
    d = _dictionary()
    with pytest.raises(ShapeError, match="one row less"):
        kj.online_predictions(d, X, U[:-1], 3)
    with pytest.raises(DataError, match="N_T"):
        kj.online_predictions(d, X, U, 400)
    with pytest.raises(DataError, match="no snapshot pair is finite"):
        kj.online_predictions(d, np.full_like(X, np.nan), U, 3)
    with pytest.raises(ShapeError, match="expects 9 states"):
        kj.online_predictions(d, X[:, :6], U, 3)
    with pytest.raises(ShapeError, match=r"rows are samples: is X transposed\?"):
        kj.online_predictions(d, X.T, U, 3)


@pytest.mark.parametrize("with_prior", [False, True])
def test_kernel_route_equals_batch_ridge_refit(x64, rng, with_prior):
    X, U = gripper_like_trajectory(rng, T=40, noise=0.2)
    X[9] = np.nan
    d = _dictionary()
    prior = kj.fit_edmd(d, X[:20][:-1], U[:19], X[1:20]) if with_prior else None
    fast = kj.online_predictions(d, X, U, [3, 5, 10], ridge=1e-4, prior=prior, method="kernel")
    ref = kj.online_predictions(d, X, U, [3, 5, 10], ridge=1e-4, prior=prior, solver="primal")
    assert np.array_equal(np.isnan(fast), np.isnan(ref))
    np.testing.assert_allclose(fast, ref, rtol=1e-7, atol=1e-7, equal_nan=True)


def test_batch_of_trials_equals_separate_calls_for_every_route(x64, rng):
    """``(B, T + 1, n)`` in one call equals B calls; each trial starts its own window."""
    trials = [gripper_like_trajectory(np.random.default_rng(s), T=30, noise=0.1) for s in range(3)]
    Xb, Ub = np.stack([t[0] for t in trials]), np.stack([t[1] for t in trials])
    Xb[1, 12] = np.nan
    d = _dictionary()
    sindy = kj.sindy_estimator(alpha=1e-3)
    for kw, model in ((dict(), d), (dict(method="vmap"), d), (dict(ridge=1e-4, method="kernel"), d),
                      (dict(ridge=1e-3, prior="previous"), d), (dict(), sindy)):
        batched = np.asarray(kj.online_predictions(model, Xb, Ub, [3, 5], **kw))
        assert batched.shape == (3, 2, 31, 9)
        for b in range(3):
            alone = np.asarray(kj.online_predictions(model, Xb[b], Ub[b], [3, 5], **kw))
            np.testing.assert_allclose(batched[b], alone, rtol=1e-9, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(np.asarray(kj.online_predictions(d, Xb, Ub, 5)),
                               np.asarray(kj.online_predictions(d, Xb, Ub, [5]))[:, 0], equal_nan=True)
    # the default route (the kernel route for a Dictionary without the 'previous' prior) is
    # that route, and equals the sequential scan with a LAPACK solve per window
    default = np.asarray(kj.online_predictions(d, Xb, Ub, [3, 5]))
    np.testing.assert_array_equal(default, np.asarray(kj.online_predictions(d, Xb, Ub, [3, 5], method="kernel")))
    np.testing.assert_allclose(default, np.asarray(kj.online_predictions(d, Xb, Ub, [3, 5], method="scan")),
                               rtol=1e-10, atol=1e-10, equal_nan=True)
    # a solver only the per-window routes have still gets them
    np.testing.assert_allclose(np.asarray(kj.online_predictions(d, Xb, Ub, 5, solver="svd")), default[:, 1],
                               rtol=1e-9, atol=1e-9, equal_nan=True)


def test_batched_calls_trace_once_and_check_on_the_host():
    d = _dictionary()
    Xb = np.stack([gripper_like_trajectory(np.random.default_rng(s), T=20)[0] for s in range(2)]).astype(np.float32)
    Ub = np.stack([gripper_like_trajectory(np.random.default_rng(s), T=20)[1] for s in range(2)]).astype(np.float32)
    kj.online_predictions(d, Xb, Ub, 4)
    before = TRACE_COUNT["online"]
    for seed in range(3):
        kj.online_predictions(d.with_bounds((-90 - seed, 90)), Xb + seed, Ub, 4)
    assert TRACE_COUNT["online"] == before
    with pytest.raises(ShapeError, match=r"\(2, 20, m\)"):
        kj.online_predictions(d, Xb, Ub[:, :-1], 4)
    with pytest.raises(ShapeError, match="one row less"):
        kj.online_predictions(d, Xb[0], Ub, 4)
    bad = Xb.copy()
    bad[1] = np.nan
    with pytest.raises(DataError, match=r"trial\(s\) \[1\]"):
        kj.online_predictions(d, bad, Ub, 4)
    assert TRACE_COUNT["online"] == before  # refused calls never reach the compiled program


def test_float64_host_data_with_an_estimator_run_in_float32_without_a_warning(trajectory):
    import warnings

    X, U = trajectory                              # float64 NumPy, JAX without x64
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        P = kj.online_predictions(kj.edmd_estimator(_dictionary(), ridge=1e-3), X, U, 5)
    assert P.dtype == np.float32 and np.isfinite(P[6:]).all()
