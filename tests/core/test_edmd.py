"""EDMD / EDMDc against float64 NumPy references and exact recovery of linear systems."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.errors import ConfigError, DataError, ShapeError
from koopjax.estimators.linalg import weighted_lstsq
from koopjax.estimators.numpy_reference import edmd_pinv

RTOL = 1e-9  # float64 agreement of two exact minimum-norm routes


def _linear_data(rng, M=60, n=3, m=2):
    A = rng.normal(size=(n, n)) * 0.3
    B = rng.normal(size=(n, m))
    X = rng.normal(size=(M, n))
    U = rng.normal(size=(M, m))
    return A, B, X, U, X @ A.T + U @ B.T


@pytest.mark.parametrize("M", [5, 10, 60])
@pytest.mark.parametrize("solver", ["primal", "dual", "auto"])
def test_fit_matches_numpy_pinv_of_G_times_A(x64, rng, M, solver):
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    X = rng.normal(size=(M, 9)) * 40
    U = rng.uniform(0.2, 0.35, (M, 2))
    Xn = X + rng.normal(size=(M, 9))
    Un = rng.uniform(0.2, 0.35, (M, 2))
    model = kj.fit_edmd(d, X, U, Xn, Un, rcond=1e-12, solver=solver)
    Psi = np.asarray(d.lift_batch(X, U))
    Psi_y = np.asarray(d.lift_batch(Xn, Un))
    K_ref = edmd_pinv(Psi, Psi_y, rcond=1e-12)
    np.testing.assert_allclose(model.K, K_ref, rtol=1e-7, atol=1e-8)
    assert int(model.rank) == np.linalg.matrix_rank(Psi)
    # K B (state columns of K) is the one-step readout.
    np.testing.assert_allclose(model.K[:, :9], model.readout, rtol=RTOL, atol=1e-10)


def test_dual_and_primal_agree_with_ridge_and_prior(x64, rng):
    Psi = rng.normal(size=(6, 20))
    Y = rng.normal(size=(6, 4))
    W0 = rng.normal(size=(20, 4))
    w = np.array([1, 1, 0, 1, 1, 1.0])
    sols = [weighted_lstsq(jnp.asarray(Psi), jnp.asarray(Y), jnp.asarray(w), ridge=0.3, prior=W0, solver=s).W
            for s in ("primal", "dual", "cholesky")]
    keep = w > 0
    G = Psi[keep].T @ Psi[keep] / keep.sum() + 0.3 * np.eye(20)
    A = Psi[keep].T @ Y[keep] / keep.sum()
    ref = W0 + np.linalg.solve(G, A - Psi[keep].T @ Psi[keep] @ W0 / keep.sum())
    for s in sols:
        np.testing.assert_allclose(s, ref, rtol=1e-9, atol=1e-10)


def test_exact_recovery_of_linear_system_with_inputs(x64, rng):
    A, B, X, U, Xn = _linear_data(rng)
    d = kj.identity_dictionary(3, 2)
    model = kj.fit_edmd(d, X, U, Xn)
    np.testing.assert_allclose(model.readout, np.vstack([A.T, B.T]), atol=1e-12)
    c = kj.fit_edmdc(kj.identity_dictionary(3), X, U, Xn)
    np.testing.assert_allclose(c.A, A, atol=1e-12)
    np.testing.assert_allclose(c.B, B, atol=1e-12)
    np.testing.assert_allclose(c.C, np.eye(3), atol=1e-12)
    x, Useq = X[0], U[:7]
    ref = [x]
    for u in Useq:
        ref.append(A @ ref[-1] + B @ u)
    np.testing.assert_allclose(kj.rollout(model, x, Useq), np.stack(ref), atol=1e-10)
    np.testing.assert_allclose(kj.rollout(c, x, Useq), np.stack(ref), atol=1e-10)


def test_edmdc_with_rbf_lifting_fits_lifted_linear_model(x64, rng):
    centers = rng.uniform(-1, 1, (8, 2))
    d = kj.rbf_dictionary(centers)
    X = rng.uniform(-1, 1, (100, 2))
    U = rng.uniform(-1, 1, (100, 1))
    Xn = np.stack([0.9 * X[:, 0] + 0.1 * X[:, 1] ** 2, 0.8 * X[:, 1] + 0.2 * U[:, 0]], axis=1)
    model = kj.fit_edmdc(d, X, U, Xn)
    Z = np.asarray(d.lift_batch(X))
    Zn = np.asarray(d.lift_batch(Xn))
    R = np.hstack([Z, U])
    AB = np.linalg.lstsq(R, Zn, rcond=None)[0].T
    np.testing.assert_allclose(np.hstack([model.A, model.B]), AB, rtol=1e-6, atol=1e-7)
    pred = jax.vmap(lambda x, u: kj.predict(model, x, u))(X, U)
    assert np.mean((np.asarray(pred) - Xn) ** 2) < 0.1 * np.mean((X - Xn) ** 2)


@pytest.mark.parametrize("case", ["constant_pwm", "repeated_samples"])
def test_rank_deficient_windows_give_finite_minimum_norm_model(x64, rng, case):
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    X = rng.normal(size=(5, 9)) * 40
    U = np.full((5, 2), 0.27)
    if case == "repeated_samples":
        X[:] = X[0]
    Xn = X + 1.0
    model = kj.fit_edmd(d, X, U, Xn, rcond=1e-12)
    assert np.all(np.isfinite(model.readout))
    Psi = np.asarray(d.lift_batch(X, U))
    ref = np.linalg.pinv(Psi, rcond=1e-6) @ np.asarray(d.normalize_state(Xn))
    np.testing.assert_allclose(model.readout, ref, rtol=1e-6, atol=1e-9)
    assert int(model.rank) == np.linalg.matrix_rank(Psi) < 5 or case == "constant_pwm"


def test_tikhonov_prior_pulls_toward_given_model(x64, rng):
    d = kj.identity_dictionary(3, 2)
    A, B, X, U, Xn = _linear_data(rng, M=4)
    prior = kj.fit_edmd(d, *_linear_data(np.random.default_rng(1), M=50)[2:4],
                        _linear_data(np.random.default_rng(1), M=50)[4])
    strong = kj.fit_edmd(d, X, U, Xn, ridge=1e6, prior=prior)
    np.testing.assert_allclose(strong.readout, prior.readout, atol=1e-4)
    weak = kj.fit_edmd(d, X, U, Xn, ridge=1e-12, prior=prior)
    free = kj.fit_edmd(d, X, U, Xn)
    # Under-determined (4 pairs, 5 features): the prior picks the solution closest to it.
    np.testing.assert_allclose(np.asarray(d.lift_batch(X, U)) @ weak.readout, Xn, atol=1e-6)
    assert np.linalg.norm(weak.readout - prior.readout) <= np.linalg.norm(free.readout - prior.readout) + 1e-9


def test_koopman_spectrum_reconstructs_one_step_prediction(x64, rng):
    d = kj.polynomial_dictionary(2, 2, input_dim=1)
    X = rng.uniform(-1, 1, (80, 2))
    U = rng.uniform(-1, 1, (80, 1))
    Xn = np.stack([0.9 * X[:, 0], 0.5 * X[:, 1] + 0.3 * X[:, 0] ** 2 + 0.2 * U[:, 0]], axis=1)
    model = kj.fit_edmd(d, X, U, Xn, U_next=U)
    spec = kj.koopman_spectrum(model)
    K = np.asarray(model.K)
    np.testing.assert_allclose(K @ spec.eigenvectors, spec.eigenvectors * spec.eigenvalues, atol=1e-8)
    phi = kj.eigenfunctions(model, spec, X[:5], U[:5])
    recon = np.real((phi * spec.eigenvalues) @ spec.modes)
    direct = np.asarray(jax.vmap(lambda x, u: kj.predict(model, x, u))(X[:5], U[:5]))
    np.testing.assert_allclose(recon, direct, atol=1e-6)


def test_float32_after_normalisation_is_close_to_float64(rng):
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    X = rng.normal(size=(10, 9)) * 40
    U = rng.uniform(0.2, 0.35, (10, 2))
    Xn = X * 0.95 + 1.0
    m32 = kj.fit_edmd(d, X.astype(np.float32), U.astype(np.float32), Xn.astype(np.float32), rcond=1e-5)
    p32 = kj.predict(m32, jnp.asarray(X[3], jnp.float32), jnp.asarray(U[3], jnp.float32))
    Psi = np.stack([np.asarray(d.lift(x, u), np.float64) for x, u in zip(X, U)])
    W = np.linalg.pinv(Psi, rcond=1e-10) @ ((Xn - 0.0) / 100.0)
    p64 = Psi[3] @ W * 100.0
    np.testing.assert_allclose(p32, p64, rtol=0, atol=1e-2)  # millimetres


def test_bad_input_raises_named_errors(rng):
    d = kj.gripper_dictionary()
    X, U = rng.normal(size=(5, 9)), rng.normal(size=(5, 2))
    with pytest.raises(ShapeError, match="X_next"):
        kj.fit_edmd(d, X, U, X[:4])
    with pytest.raises(ShapeError, match="U"):
        kj.fit_edmd(d, X, U[:, :1], X)
    with pytest.raises(DataError, match="non-finite"):
        kj.fit_edmd(d, X, U, np.full_like(X, np.nan))
    with pytest.raises(ShapeError, match="state only"):
        kj.fit_edmdc(d, X, U, X)
    with pytest.raises(DataError, match="square K"):
        kj.koopman_spectrum(kj.fit_edmd(d, X, U, X))


@pytest.mark.parametrize("call, error, message", [
    (lambda d, X, U: kj.fit_edmd(kj.polynomial_dictionary(9, 1), X, U, X), ShapeError, "it takes no inputs"),
    (lambda d, X, U: kj.fit_edmd(d, X, U, X, weights=np.ones(4)), ShapeError, r"weights in fit_edmd must have shape \(5,\)"),
    (lambda d, X, U: kj.fit_edmd(d, X, U, X, weights=-np.ones(5)), DataError, r"weights\[0\] = -1"),
    (lambda d, X, U: kj.fit_edmd(d, X, U, X, ridge=np.nan), ConfigError, "ridge in fit_edmd must be finite"),
    (lambda d, X, U: kj.fit_edmd(d, X, U, X, rcond=2.0), ConfigError, r"rcond in fit_edmd must be None .* \[0, 1\)"),
    (lambda d, X, U: kj.fit_edmd(d, X, U, X, rcond=-1.0), ConfigError, "rcond in fit_edmd"),
    (lambda d, X, U: kj.fit_edmd(d, X, U, X, prior="previous"), ConfigError, "prior must be an EDMDModel"),
    (lambda d, X, U: kj.fit_edmdc(kj.identity_dictionary(9), X, U, X, weights=np.ones(3)), ShapeError,
     "weights in fit_edmdc"),
    (lambda d, X, U: kj.fit_prior(d, X, U, X, ridge=-1.0), ConfigError, "ridge in fit_prior"),
])
def test_bad_fit_options_are_refused_by_name(rng, call, error, message):
    X, U = rng.normal(size=(5, 9)), rng.uniform(0.2, 0.35, size=(5, 2))
    with pytest.raises(error, match=message):
        call(kj.gripper_dictionary(), X, U)


def test_nan_pairs_are_masked_in_fit(x64, rng):
    A, B, X, U, Xn = _linear_data(rng, M=20)
    Xn_bad = Xn.copy()
    Xn_bad[[3, 7]] = np.nan
    model = kj.fit_edmd(kj.identity_dictionary(3, 2), X, U, Xn_bad)
    assert int(model.count) == 18
    np.testing.assert_allclose(model.readout, np.vstack([A.T, B.T]), atol=1e-12)


def test_every_estimator_s_fit_can_be_jitted_directly(x64, rng):
    """``jax.jit(est.fit)`` (not only a lambda around it) for the estimators built from options."""
    from koopjax.estimators.adaptive import adaptive_estimator, fit_prior
    from koopjax.estimators.base import make_window
    from koopjax.estimators.edmdc import edmdc_estimator

    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    X, U = rng.normal(0, 30, (30, 9)), rng.uniform(0.2, 0.35, (30, 2))
    Xn = X + rng.normal(0, 1, X.shape)
    window = make_window(*(jnp.asarray(a) for a in (X, U, Xn)))
    prior = fit_prior(d, X, U, Xn, ridge=1e-3)
    for est in (kj.edmd_estimator(d, ridge=1e-3), edmdc_estimator(kj.identity_dictionary(9), ridge=1e-3),
                adaptive_estimator(d, prior, "prior", ridge=1.0)):
        params = est.init(window)
        jitted, plain = jax.jit(est.fit)(params, window), est.fit(params, window)
        x_next = jax.jit(est.predict)(jitted, window.X[0], window.U[0])
        np.testing.assert_allclose(x_next, est.predict(plain, window.X[0], window.U[0]), rtol=1e-9, atol=1e-9)


def test_predict_rollout_and_the_spectrum_name_what_is_wrong(rng):
    X, U = rng.normal(size=(30, 3)), rng.normal(size=(30, 1))
    edmdc = kj.fit_edmdc(kj.identity_dictionary(3), X, U, X, ridge=1e-3)
    edmd = kj.fit_edmd(kj.identity_dictionary(3, 1), X, U, X, U_next=U, ridge=1e-3)
    with pytest.raises(ShapeError, match=r"predict: u must have shape \(1,\)"):
        kj.predict(edmdc, X[0], U[0, :0])
    with pytest.raises(ShapeError, match=r"predict: x must have shape \(3,\)"):
        kj.predict(edmd, X[0, :2], U[0])
    with pytest.raises(ShapeError, match=r"rollout: U must be \(T, 1\)"):
        kj.rollout(edmd, X[0], U[0])
    with pytest.raises(ConfigError, match="takes an EDMDModel"):
        kj.koopman_spectrum(edmdc)
    with pytest.raises(ShapeError, match="X in eigenfunctions"):
        kj.eigenfunctions(edmd, kj.koopman_spectrum(edmd), X[0], U[0])
    assert kj.predict(edmdc, X[0], U[0]).shape == (3,) and kj.rollout(edmdc, X[0], U[:5]).shape == (6, 3)
    assert jax.jit(lambda x, u: kj.predict(edmd, x, u))(X[0], U[0]).shape == (3,)


def test_make_window_refuses_pairs_of_different_shapes(rng):
    from koopjax.estimators.base import make_window

    X, U = rng.normal(size=(5, 9)), rng.normal(size=(5, 2))
    with pytest.raises(ShapeError, match=r"U must have shape \(5, 2\)"):
        make_window(X, U[:4], X)
    with pytest.raises(ShapeError, match=r"X_next must have shape \(5, 9\)"):
        make_window(X, U, X[:, :8])
    with pytest.raises(ShapeError, match=r"weights must have shape \(5,\)"):
        make_window(X, U, X, weights=np.ones(3))
    assert jax.jit(make_window)(X, U, X).weights.shape == (5,)
