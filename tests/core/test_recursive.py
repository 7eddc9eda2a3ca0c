"""Recursive least squares: both forms against batch ridge fits and float64 NumPy oracles,
the square-root form's float32 accuracy, the downdate primitive, argument checks, jit/vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.errors import ConfigError, DataError, ShapeError
from koopjax.estimators.linalg import weighted_lstsq
from koopjax.estimators.numpy_reference import gripper_lift
from koopjax.online.recursive import sqrt_rls_downdate, sqrt_rls_init, sqrt_rls_predict, sqrt_rls_update
from koopjax.plants.synthetic import synthetic_gripper_trajectory

BOUNDS = ((-100.0, 100.0), (0.2, 0.35))
FORMS = ("sqrt", "covariance")


def _dictionary():
    return kj.gripper_dictionary().with_bounds(*BOUNDS)


@pytest.mark.parametrize("form", FORMS)
def test_sliding_window_matches_batch_ridge(x64, trajectory, form):
    X, U = trajectory
    d = _dictionary()
    n_t, delta = 8, 1e-3
    R = kj.recursive_online_predictions(d, X, U, n_t, delta=delta, form=form)
    B = kj.online_predictions(d, X, U, n_t, ridge=delta / n_t, solver="primal")
    np.testing.assert_allclose(R, B, rtol=1e-6, atol=1e-6, equal_nan=True)


@pytest.mark.parametrize("form", FORMS)
def test_forgetting_matches_exponentially_weighted_batch(x64, trajectory, form):
    X, U = trajectory
    d = _dictionary()
    beta, delta, t = 0.8, 1e-4, 20
    R = kj.recursive_online_predictions(d, X, U, None, forgetting=beta, delta=delta, form=form)
    Psi = d.lift_batch(jnp.asarray(X[:t]), jnp.asarray(U[:t]))
    w = beta ** np.arange(t - 1, -1, -1.0)
    W = weighted_lstsq(Psi, d.normalize_state(jnp.asarray(X[1:t + 1])), jnp.asarray(w),
                       ridge=delta * beta ** t / w.sum(), solver="primal").W
    pred = d.denormalize_state(d.lift(X[t], U[t]) @ W)
    np.testing.assert_allclose(R[t + 1], pred, rtol=1e-6, atol=1e-6)


def _float64_batch(d, X, U, n_t, delta):
    """Per-window ridge fits ``(ΨᵀΨ + δ I) W = ΨᵀY`` over the window's finite pairs, NumPy float64
    with the NumPy gripper lift: the oracle of both forms."""
    shift, scale = np.asarray(d.params["shift"], np.float64), np.asarray(d.params["scale"], np.float64)
    n = X.shape[1]
    lift = lambda x, u: gripper_lift((x - shift[:n]) / scale[:n], (u - shift[n:]) / scale[n:])
    ok = np.all(np.isfinite(X[:-1]), 1) & np.all(np.isfinite(U), 1) & np.all(np.isfinite(X[1:]), 1)
    Psi = np.stack([lift(np.nan_to_num(X[t]), U[t]) for t in range(len(U))])
    Y = (X[1:] - shift[:n]) / scale[:n]
    P = np.full(X.shape, np.nan)
    for t in range(n_t, len(U)):
        keep = np.flatnonzero(ok[t - n_t:t]) + t - n_t
        A, B = Psi[keep], Y[keep]
        W = np.linalg.solve(A.T @ A + delta * np.eye(A.shape[1]), A.T @ B)
        if np.all(np.isfinite(X[t])):
            P[t + 1] = Psi[t] @ W * scale[:n] + shift[:n]
    return P


@pytest.mark.parametrize("n_t, bound_mm", [(10, 1.0), (40, 0.05)])
def test_square_root_form_keeps_float32_at_the_float64_answer(n_t, bound_mm):
    """Where the covariance form's downdates blow up in float32 (measured: 6e12 mm at N_T = 10),
    the square-root form stays within a millimetre of the float64 oracle (measured 0.26 / 0.005 mm)."""
    X, U = synthetic_gripper_trajectory(np.random.default_rng(0), 200, noise_mm=0.05)
    d = _dictionary()
    ref = _float64_batch(d, X, U, n_t, 1e-6)
    X32, U32 = X.astype(np.float32), U.astype(np.float32)
    S = np.asarray(kj.recursive_online_predictions(d, X32, U32, n_t, delta=1e-6))
    with pytest.warns(RuntimeWarning, match="form='covariance' with a sliding window in float32"):
        C = np.asarray(kj.recursive_online_predictions(d, X32, U32, n_t, delta=1e-6, form="covariance"))
    assert S.dtype == np.float32 and np.array_equal(np.isnan(S), np.isnan(ref))
    assert np.nanmax(np.abs(S - ref)) < bound_mm
    assert not np.nanmax(np.abs(C - ref)) < 100 * bound_mm           # what the square-root form is for


def test_downdate_and_update_against_numpy_cholesky(x64):
    rng = np.random.default_rng(3)
    N, k = 7, 2
    rows, targets = rng.normal(size=(12, N)), rng.normal(size=(12, k))
    state = sqrt_rls_init(N, k, 0.5)
    for r, y in zip(rows, targets):
        state = sqrt_rls_update(state, jnp.asarray(r), jnp.asarray(y))
    state, ok = sqrt_rls_downdate(state, jnp.asarray(rows[0]), jnp.asarray(targets[0]))
    R = rows[1:].T @ rows[1:] + 0.5 * np.eye(N)
    b = rows[1:].T @ targets[1:]
    F = np.asarray(state.F)
    assert bool(ok)
    np.testing.assert_allclose(F.T @ F, R, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.triu(F), F, atol=0)
    assert np.all(np.diag(F) > 0)
    np.testing.assert_allclose(F.T @ np.asarray(state.Z), b, rtol=1e-12, atol=1e-12)
    x = rng.normal(size=N)
    np.testing.assert_allclose(sqrt_rls_predict(state, jnp.asarray(x)), x @ np.linalg.solve(R, b), rtol=1e-10)
    # Removing what was never added would leave R indefinite: refused, state unchanged.
    big = 10 * np.linalg.norm(rows, axis=1).max() * np.ones(N)
    after, ok = sqrt_rls_downdate(state, jnp.asarray(big), jnp.zeros(k))
    assert not bool(ok)
    np.testing.assert_array_equal(after.F, state.F)
    np.testing.assert_array_equal(after.Z, state.Z)


def test_a_masked_pair_leaves_the_fit_and_jit_vmap_agree(x64, trajectory):
    X, U = trajectory
    X = X.copy()
    X[7, 2] = np.nan                                  # pairs 6 and 7 are masked, no prediction of x_8
    d = _dictionary()
    P = np.asarray(kj.recursive_online_predictions(d, X, U, 6, delta=1e-3))
    ref = _float64_batch(d, X, U, 6, 1e-3)
    assert np.array_equal(np.isnan(P), np.isnan(ref))
    np.testing.assert_allclose(P, ref, rtol=1e-8, atol=1e-8, equal_nan=True)
    Xb, Ub = np.stack([X, X + 1.0]), np.stack([U, U])
    f = jax.jit(jax.vmap(lambda x, u: kj.recursive_online_predictions(d, x, u, 6, delta=1e-3)))
    both = np.asarray(f(Xb, Ub))
    np.testing.assert_allclose(both[0], P, rtol=1e-10, atol=1e-10, equal_nan=True)
    np.testing.assert_allclose(both[1], kj.recursive_online_predictions(d, Xb[1], Ub[1], 6, delta=1e-3),
                               rtol=1e-10, atol=1e-10, equal_nan=True)


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(window=0), DataError, "1 <= N_T <= T"),
    (dict(window=100), DataError, "1 <= N_T <= T"),
    (dict(window=[3, 5]), ConfigError, "window must be an int"),
    (dict(window=None, forgetting=0.0), ConfigError, r"forgetting must be in \(0, 1\]"),
    (dict(window=None, forgetting=1.5), ConfigError, r"forgetting must be in \(0, 1\]"),
    (dict(window=5, forgetting=0.9), ConfigError, "sliding window needs forgetting = 1"),
    (dict(window=5, delta=0.0), ConfigError, "delta"),
    (dict(window=5, form="qr"), ConfigError, "form must be one of"),
])
def test_bad_arguments_are_refused_by_name(trajectory, kwargs, error, message):
    X, U = trajectory
    with pytest.raises(error, match=message):
        kj.recursive_online_predictions(_dictionary(), X[:41], U[:40], **kwargs)


def test_bad_shapes_and_empty_data_are_refused(trajectory):
    X, U = trajectory
    d = _dictionary()
    with pytest.raises(ShapeError, match="U must be"):
        kj.recursive_online_predictions(d, X, U[:-1], 5)
    with pytest.raises(ShapeError, match="X must be"):
        kj.recursive_online_predictions(d, X[:, :8], U, 5)
    with pytest.raises(DataError, match="no finite"):
        kj.recursive_online_predictions(d, np.full_like(X, np.nan), U, 5)


FASTER_SLICE = __import__("pathlib").Path(__file__).resolve().parents[1] / "data" / "faster_slice.csv"


@pytest.mark.parametrize("n_t", [5, 20])
def test_square_root_form_in_float32_on_real_data_stays_at_the_float64_answer(n_t):
    """The real FASTER log (128 Hz, an 18-term order-2 dictionary, δ = 1e-6): in float32 the
    downdates once lost positive definiteness at step ~100 and every later row was NaN; a
    refactor on such a step and every N_T steps keeps the float32 predictions at the float64
    ridge oracle (NumPy solve per window on float64 lifts)."""
    A = np.genfromtxt(FASTER_SLICE, delimiter=",", skip_header=1)
    X, U = A[:, [3, 4]], A[:-1, [2]]
    pad = lambda lo, hi: (lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))  # noqa: E731
    d = kj.acd_dictionary(("R", "R"), order=2, input_dim=1).with_bounds(pad(X.min(0), X.max(0)),
                                                                         pad(U.min(0), U.max(0)))
    S = np.asarray(kj.recursive_online_predictions(d, X.astype(np.float32), U.astype(np.float32), n_t,
                                                   delta=1e-6))
    jax.config.update("jax_enable_x64", True)
    try:
        d64 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), d)
        Psi = np.asarray(jax.vmap(d64.lift)(jnp.asarray(X[:-1]), jnp.asarray(U)))
        Y = np.asarray(d64.normalize_state(jnp.asarray(X[1:])))
        ref = np.full(X.shape, np.nan)
        for t in range(n_t, len(U)):
            Pw, Yw = Psi[t - n_t:t], Y[t - n_t:t]
            W = np.linalg.solve(Pw.T @ Pw + 1e-6 * np.eye(d.dim), Pw.T @ Yw)
            ref[t + 1] = np.asarray(d64.denormalize_state(jnp.asarray(Psi[t] @ W)))
    finally:
        jax.config.update("jax_enable_x64", False)
    assert np.isfinite(S[n_t + 1:]).all() and np.array_equal(np.isnan(S), np.isnan(ref))
    mse = lambda P: np.mean((P[n_t + 1:] - X[n_t + 1:]) ** 2, 0)  # noqa: E731
    np.testing.assert_allclose(mse(S), mse(ref), rtol=0.05)
    assert mse(S).mean() < np.mean((X[n_t + 1:] - X[n_t:-1]) ** 2)   # and beats persistence, pooled


def test_covariance_form_with_forgetting_in_float32_warns(trajectory):
    X, U = trajectory
    d = _dictionary()
    X32, U32 = np.asarray(X, np.float32), np.asarray(U, np.float32)
    with pytest.warns(RuntimeWarning, match="forgetting 0.99 < 1 in float32"):
        kj.recursive_online_predictions(d, X32, U32, None, forgetting=0.99, delta=1e-6, form="covariance")
