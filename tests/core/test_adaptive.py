"""Adaptive estimators against float64 NumPy oracles written from the equations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.errors import ConfigError, ShapeError
from koopjax.estimators.adaptive import (GaussianPrior, adaptive_estimator, fit_prior, gated_update,
                                         anchored_update, prior_model)
from koopjax.estimators.numpy_reference import gripper_lift
from koopjax.online.loop import TRACE_COUNT
from tests.conftest import gripper_like_trajectory

BOUNDS = ((-100.0, 100.0), (0.2, 0.35))
TOL = dict(rtol=1e-8, atol=1e-9)  # float64 paths


def _dictionary():
    return kj.gripper_dictionary().with_bounds(*BOUNDS)


def _norm(d):
    shift, scale = np.asarray(d.params["shift"]), np.asarray(d.params["scale"])
    n = d.state_dim
    return (lambda x: (x - shift[:n]) / scale[:n], lambda u: (u - shift[n:]) / scale[n:],
            lambda y: y * scale[:n] + shift[:n])


def _lifted(d, X, U):
    """NumPy features and normalised targets of the pairs of a trajectory."""
    nx, nu, _ = _norm(d)
    Psi = np.stack([gripper_lift(nx(X[j]), nu(U[j])) for j in range(len(U))])
    return Psi, np.stack([nx(X[j + 1]) for j in range(len(U))])


def _prior(d, seed=1, T=60):
    X, U = gripper_like_trajectory(np.random.default_rng(seed), T=T, noise=0.3)
    return fit_prior(d, X[:-1], U, X[1:]), (X, U)


def _gated_on_trajectory(seed, T):
    """A pure gated fit (``τ = λ = 0``) on one trajectory, with its NumPy features."""
    d = _dictionary()
    prior, _ = _prior(d)
    X, U = gripper_like_trajectory(np.random.default_rng(seed), T=T, noise=0.5)
    window = kj.make_window(X[:-1], U, X[1:])
    est = adaptive_estimator(d, prior, "gated", threshold=0.0, ridge=0.0)
    K = np.asarray(est.fit(est.init(window), window).model.readout)
    return d, prior, X, U, K, _lifted(d, X, U)


def test_fit_prior_matches_numpy(x64):
    d = _dictionary()
    prior, (X, U) = _prior(d)
    Psi, Y = _lifted(d, X, U)
    K0 = np.linalg.lstsq(Psi, Y, rcond=None)[0]
    # the readout is ill-conditioned in weak directions; its fitted values are not
    np.testing.assert_allclose(Psi @ np.asarray(prior.readout), Psi @ K0, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(prior.gram, Psi.T @ Psi, **TOL)
    np.testing.assert_allclose(prior.noise, np.mean((Y - Psi @ K0) ** 2), rtol=1e-6)
    assert int(prior.count) == len(U)


@pytest.mark.parametrize("M", [6, 40])  # dual (M < N = 29) and primal routes
def test_prior_anchored_equals_closed_form(x64, M):
    d = _dictionary()
    prior, _ = _prior(d)
    X, U = gripper_like_trajectory(np.random.default_rng(2), T=M, noise=0.3)
    w = np.ones(M)
    w[1] = 0.0  # a masked pair
    w[3] = 0.5
    lam, beta = 0.3, 1e-3
    est = adaptive_estimator(d, prior, "prior", ridge=lam, prior_weight=beta)
    window = kj.make_window(X[:-1], U, X[1:], weights=w)
    params = jax.jit(est.fit)(est.init(window), window)
    Psi, Y = _lifted(d, X, U)
    K0 = np.asarray(prior.readout)
    A = Psi.T @ (w[:, None] * Psi) + beta * np.asarray(prior.gram) + lam * np.eye(d.dim)
    K = K0 + np.linalg.solve(A, Psi.T @ (w[:, None] * (Y - Psi @ K0)))
    np.testing.assert_allclose(params.model.readout, K, rtol=1e-7, atol=1e-9)


def test_gated_equals_plain_refit_when_every_direction_is_excited(x64):
    d, _, X, U, K, (Psi, Y) = _gated_on_trajectory(3, 60)
    assert np.linalg.matrix_rank(Psi) == d.dim
    # compared through the fitted values: the readout itself is ill-conditioned in weak directions
    fitted = Psi @ K
    np.testing.assert_allclose(fitted, Psi @ np.linalg.lstsq(Psi, Y, rcond=None)[0], rtol=1e-5, atol=1e-7)
    plain = kj.fit_edmd(d, X[:-1], U, X[1:])
    np.testing.assert_allclose(fitted, Psi @ np.asarray(plain.readout), rtol=1e-5, atol=1e-7)


def test_gated_small_window_is_the_minimum_norm_step_from_the_prior(x64):
    _, prior, _, _, K, (Psi, Y) = _gated_on_trajectory(4, 5)
    K0 = np.asarray(prior.readout)
    np.testing.assert_allclose(K, K0 + np.linalg.pinv(Psi) @ (Y - Psi @ K0), rtol=1e-6, atol=1e-8)


def test_gated_leaves_the_prior_where_the_window_excites_nothing(x64):
    d = _dictionary()
    prior, _ = _prior(d)
    K0 = np.asarray(prior.readout)
    x = np.full((8, 9), -60.0)
    u = np.full((8, 2), 0.27)
    rng = np.random.default_rng(5)
    x_next = x + rng.normal(0, 0.5, x.shape)  # stalled fingers, constant PWM: ψ is the same every pair
    window = kj.make_window(x, u, x_next)
    psi = gripper_lift(*(f(v) for f, v in zip(_norm(d)[:2], (x[0], u[0]))))
    sigma = 8 * psi @ psi
    def gated(tau, window=window):
        est = adaptive_estimator(d, prior, "gated", threshold=tau)
        return np.asarray(est.fit(est.init(window), window).model.readout)

    np.testing.assert_allclose(gated(1.01 * sigma), K0, rtol=0, atol=0)  # the only direction is gated off
    K = gated(0.0)
    basis = np.linalg.svd(psi[None, :])[2][1:]  # directions orthogonal to ψ
    np.testing.assert_allclose(basis @ (K - K0), 0.0, atol=1e-10)
    assert np.abs(psi @ (K - K0)).max() > 1e-3  # ... and it did move along ψ
    empty = kj.make_window(x, u, x_next, weights=np.zeros(8))
    np.testing.assert_allclose(gated(0.0, empty), K0, rtol=0, atol=0)


def _kalman_numpy(d, prior, X, U, n_t, q, r, rho, lam, beta, delta=0.0):
    """Textbook random-walk Kalman filter, one pair per step, predicting as the online loop."""
    nx, nu, denorm = _norm(d)
    K = np.asarray(prior.readout, float).copy()
    P = r * np.linalg.inv(beta * np.asarray(prior.gram) + lam * np.eye(d.dim))
    out = np.full((len(X), d.state_dim), np.nan)
    for t in range(len(U)):
        if t >= 1:
            psi, y = gripper_lift(nx(X[t - 1]), nu(U[t - 1])), nx(X[t])
            Q = q * ((1 - delta) * np.eye(d.dim) + delta * np.outer(psi, psi) / (psi @ psi))
            P = P / rho + Q
            k = P @ psi / (psi @ P @ psi + r)
            K = K + np.outer(k, y - psi @ K)
            P = (np.eye(d.dim) - np.outer(k, psi)) @ P
        if t >= n_t:
            out[t + 1] = denorm(gripper_lift(nx(X[t]), nu(U[t])) @ K)
    return out


@pytest.mark.parametrize("q, rho, delta", [(1e-3, 1.0, 0.0), (0.0, 0.9, 0.0), (1e-2, 0.95, 0.0), (1e-2, 1.0, 1.0),
                                           (1e-2, 0.98, 0.5)])
def test_kalman_matches_textbook_loop(x64, q, rho, delta):
    d = _dictionary()
    prior, _ = _prior(d)
    X, U = gripper_like_trajectory(np.random.default_rng(6), T=30, noise=0.3)
    est = adaptive_estimator(d, prior, "kalman", process_noise=q, noise=0.01, forgetting=rho, ridge=1.0,
                             prior_weight=1e-2, directional=delta)
    got = kj.online_predictions(est, X, U, 3)
    ref = _kalman_numpy(d, prior, X, U, 3, q, 0.01, rho, 1.0, 1e-2, delta)
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-7, equal_nan=True)


@pytest.mark.parametrize("kind", ["prior", "gated", "kalman"])
def test_refitting_the_same_window_changes_nothing(x64, kind):
    d = _dictionary()
    prior, _ = _prior(d)
    X, U = gripper_like_trajectory(np.random.default_rng(15), T=8, noise=0.3)
    window = kj.make_window(X[:-1], U, X[1:])
    est = adaptive_estimator(d, prior, kind, threshold=0.1, process_noise=1e-2)
    once = est.fit(est.init(window), window)
    twice = est.fit(once, window)
    np.testing.assert_allclose(twice.model.readout, once.model.readout, rtol=0, atol=0)
    np.testing.assert_allclose(twice.covariance, once.covariance, rtol=0, atol=0)
    if kind == "kalman":  # ... while a new pair is a step
        assert np.abs(np.asarray(once.model.readout) - np.asarray(prior.readout)).max() > 1e-6


def test_rls_is_the_batch_prior_anchored_fit_of_every_pair_seen(x64):
    d = _dictionary()
    prior, _ = _prior(d)
    X, U = gripper_like_trajectory(np.random.default_rng(7), T=25, noise=0.3)
    lam, beta = 0.5, 1e-3
    est = adaptive_estimator(d, prior, "kalman", process_noise=0.0, forgetting=1.0, ridge=lam, prior_weight=beta)
    got = np.asarray(kj.online_predictions(est, X, U, 1))
    Psi, Y = _lifted(d, X, U)
    nx, nu, denorm = _norm(d)
    K0 = np.asarray(prior.readout)
    L0 = beta * np.asarray(prior.gram) + lam * np.eye(d.dim)
    for t in range(2, len(U)):
        A, B = Psi[:t], Y[:t]
        K = K0 + np.linalg.solve(A.T @ A + L0, A.T @ (B - A @ K0))
        np.testing.assert_allclose(got[t + 1], denorm(gripper_lift(nx(X[t]), nu(U[t])) @ K), rtol=1e-7, atol=1e-7)


def test_update_helpers_agree_across_routes(x64):
    rng = np.random.default_rng(8)
    N, n = 12, 3
    C = rng.normal(size=(N, N))
    prec = C @ C.T + np.eye(N)
    cov = np.linalg.inv(prec)
    for M in (5, 20):
        Pw, Rw = rng.normal(size=(M, N)), rng.normal(size=(M, n))
        ref = np.linalg.solve(Pw.T @ Pw + prec, Pw.T @ Rw)
        np.testing.assert_allclose(anchored_update(jnp.asarray(Pw), jnp.asarray(Rw), jnp.asarray(cov),
                                                   jnp.asarray(prec)), ref, **TOL)
        sig, V = np.linalg.eigh(Pw.T @ Pw)
        tau, lam = np.median(sig[sig > 1e-9]), 0.2
        g = np.where(sig > tau, 1.0 / (sig + lam), 0.0)
        delta, kept = gated_update(jnp.asarray(Pw), jnp.asarray(Rw), tau, lam)
        np.testing.assert_allclose(delta, V @ (g[:, None] * (V.T @ Pw.T @ Rw)), **TOL)
        assert int(kept) == int((sig > tau).sum())


def _linear_plant(rng, T, gain_after, change_at):
    """``x+ = 0.8 x + b u + noise`` with ``b`` jumping from 1 to ``gain_after`` at ``change_at``."""
    X = np.zeros((T + 1, 1))
    U = rng.uniform(-1, 1, (T, 1))
    for t in range(T):
        b = 1.0 if t < change_at else gain_after
        X[t + 1] = 0.8 * X[t] + b * U[t] + rng.normal(0, 0.01)
    return X, U


@pytest.mark.parametrize("kind, kw", [("prior", dict(ridge=0.1)), ("gated", dict(threshold=0.05)),
                                      ("kalman", dict(ridge=1.0, process_noise=1e-3, noise=1e-4))])
def test_gain_change_is_tracked_by_adaptive_methods_not_by_the_offline_model(x64, kind, kw):
    rng = np.random.default_rng(9)
    d = kj.polynomial_dictionary(1, 1, 1, inputs="linear").with_bounds(((-5.0,), (5.0,)), ((-1.0,), (1.0,)))
    Xo, Uo = _linear_plant(rng, 200, 1.0, 10 ** 9)  # offline: the gain before the change
    prior = fit_prior(d, Xo[:-1], Uo, Xo[1:])
    X, U = _linear_plant(rng, 120, 2.5, 60)
    offline = np.asarray(kj.online_predictions(adaptive_estimator(d, prior, "gated", threshold=1e30), X, U, 5))
    adapted = np.asarray(kj.online_predictions(adaptive_estimator(d, prior, kind, **kw), X, U, 5))
    before, after = slice(10, 61), slice(75, None)  # rows t + 1 (after: 15 steps to adapt)
    err = lambda P, s: float(np.nanmean((P[s] - X[s]) ** 2))
    np.testing.assert_allclose(err(offline, before), err(adapted, before), rtol=1.0)  # both fine before
    assert err(offline, before) < 1e-3
    assert err(offline, after) > 0.3  # the offline model misses the new gain ...
    assert err(adapted, after) < 0.1 * err(offline, after), (err(adapted, after), err(offline, after))


def test_jit_vmap_and_one_trace_per_shape():
    d = _dictionary()
    prior, _ = _prior(d)
    X, U = gripper_like_trajectory(np.random.default_rng(10), T=20, noise=0.3)
    X, U = X.astype(np.float32), U.astype(np.float32)
    window = kj.make_window(X[:5], U[:5], X[1:6])
    ests = [adaptive_estimator(d, prior, "prior", ridge=lam) for lam in (0.1, 1.0, 10.0)]
    assert len({e.fit for e in ests}) == 1  # equal static options: one compiled fit
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[e.init(window) for e in ests])
    many = jax.jit(jax.vmap(ests[0].fit, in_axes=(0, None)))(stacked, window).model.readout
    for k, e in enumerate(ests):
        np.testing.assert_allclose(many[k], e.fit(e.init(window), window).model.readout, rtol=2e-4, atol=2e-5)
    for kind, kw in (("gated", dict(threshold=0.1)), ("kalman", dict(ridge=1.0, process_noise=1e-3))):
        kj.online_predictions(adaptive_estimator(d, prior, kind, **kw), X, U, [3, 5])
        before = TRACE_COUNT["online"]
        for value in (0.3, 3.0):
            kw2 = {k: value * v for k, v in kw.items()}
            kj.online_predictions(adaptive_estimator(d, prior, kind, **kw2), X, U, [3, 5])
        assert TRACE_COUNT["online"] == before, kind


def test_float32_prior_anchored_close_to_float64():
    d = _dictionary()
    X, U = gripper_like_trajectory(np.random.default_rng(11), T=30, noise=0.3)
    jax.config.update("jax_enable_x64", True)
    try:
        prior64, _ = _prior(d)
        ref = np.asarray(kj.online_predictions(adaptive_estimator(d, prior64, "prior", ridge=0.3), X, U, 5))
    finally:
        jax.config.update("jax_enable_x64", False)
    prior32 = GaussianPrior(*(jnp.asarray(np.asarray(a), jnp.float32) for a in prior64))
    got = np.asarray(kj.online_predictions(adaptive_estimator(d, prior32, "prior", ridge=0.3),
                                           X.astype(np.float32), U.astype(np.float32), 5))
    assert np.nanmax(np.abs(got - ref)) < 0.05  # mm, tips spanning ~80 mm


def test_bad_settings_raise_named_errors():
    d = _dictionary()
    prior, _ = _prior(d)
    with pytest.raises(ConfigError, match="kind"):
        adaptive_estimator(d, prior, "bayes")
    with pytest.raises(ConfigError, match="ridge"):
        adaptive_estimator(d, prior, "prior", ridge=0.0)
    with pytest.raises(ConfigError, match="forgetting"):
        adaptive_estimator(d, prior, "kalman", forgetting=1.5)
    with pytest.raises(ConfigError, match="anchor"):
        adaptive_estimator(d, prior, "gated", anchor="last")
    small = kj.polynomial_dictionary(1, 1, 1, inputs="linear")
    with pytest.raises(ShapeError, match="prior"):
        adaptive_estimator(small, prior, "gated")


def test_prior_model_predicts_the_offline_readout(x64):
    d = _dictionary()
    prior, (X, U) = _prior(d)
    model = prior_model(d, prior)
    np.testing.assert_allclose(kj.predict(model, X[3], U[3]), kj.predict(kj.fit_edmd(d, X[:-1], U, X[1:]), X[3], U[3]),
                               rtol=1e-8, atol=1e-8)


def _batch(X, U, name="t0"):
    from koopjax.evaluation.sweep import TrialBatch

    return TrialBatch((name,), X[None], U[None], np.array([len(X)]), tuple(f"{a}{i}" for i in (1, 2, 3) for a in "xyz"),
                      ("u1", "u2"))


@pytest.mark.parametrize("method, fields, kind, kw", [
    ("acd_edmd_prior", dict(ridge=0.5), "prior", dict(ridge=0.5)),
    ("acd_edmd_gated", dict(threshold=0.1, ridge=0.3, anchor="previous"), "gated",
     dict(threshold=0.1, ridge=0.3, anchor="previous")),
    ("acd_edmd_kalman", dict(ridge=3.0, process_noise=0.1), "kalman", dict(ridge=3.0, process_noise=0.1))])
def test_sweep_rows_equal_the_estimator_run_alone(x64, method, fields, kind, kw):
    from koopjax.evaluation.designs import Design
    from koopjax.evaluation.sweep import run_sweep

    X, U = gripper_like_trajectory(np.random.default_rng(12), T=30, noise=0.3)
    Xo, Uo = gripper_like_trajectory(np.random.default_rng(13), T=40, noise=0.3)
    r = run_sweep([Design(method, dictionary="gripper", **fields), Design("persistence")], _batch(X, U),
                  n_t=(3, 5), prior_data=_batch(Xo, Uo, "prior"), state_bounds=BOUNDS[0], input_bounds=BOUNDS[1],
                  dtype=jnp.float64)
    d = _dictionary()
    est = adaptive_estimator(d, fit_prior(d, Xo[:-1], Uo, Xo[1:]), kind, **kw)
    alone = np.asarray(kj.online_predictions(est, X, U, [3, 5]))
    np.testing.assert_allclose(r.predictions[0, :, 0], alone, rtol=1e-7, atol=1e-7, equal_nan=True)
    np.testing.assert_array_equal(r.count[0], r.count[1])  # scored on persistence's samples


def test_evaluate_needs_a_training_dataset_for_the_prior(tmp_path):
    from koopjax.config import load_config
    from koopjax.data.dataset import Dataset, Trial, write_dataset
    from koopjax.evaluation.runner import prepare

    X, U = gripper_like_trajectory(np.random.default_rng(14), T=20)
    names = tuple(f"{a}{i}" for i in (1, 2, 3) for a in "xyz")
    U_rows = np.concatenate([U, np.full((1, 2), np.nan)])
    trials = [Trial(f"t{k}", 0.5 * np.arange(len(X)), X, U_rows, {}) for k in range(2)]
    write_dataset(tmp_path / "online", Dataset(trials, names, ("u1", "u2"), 0.5, {}, {}))
    config = load_config("adaptive", [])
    with pytest.raises(ConfigError, match="--train"):
        prepare(config, str(tmp_path / "online"))


def test_a_float32_kalman_tracker_with_forgetting_warns():
    d = kj.gripper_dictionary().with_bounds((-110.0, 110.0), (0.2, 0.35))
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 9)) + np.tile([0.0, 60.0, -100.0], 3)
    U = rng.uniform(0.2, 0.35, size=(39, 2))
    prior = kj.fit_prior(d, X[:-1], U, X[1:])
    with pytest.warns(RuntimeWarning, match="forgetting 0.99 < 1 in float32 winds its covariance up"):
        adaptive_estimator(d, prior, "kalman", ridge=3.0, process_noise=0.1, forgetting=0.99)
