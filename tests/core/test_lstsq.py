"""Least-squares numerics (issue 12 §1–3): NumPy float64 oracles, capacity independence,
one factorisation per fit with unchanged answers, rank reporting and the rank warning."""

import os
import re
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.errors import RankWarning
from koopjax.estimators.base import make_window
from koopjax.estimators.edmd import EDMDOptions, fit_window
from koopjax.estimators.linalg import choose_route, default_rcond, weighted_lstsq, weighted_lstsq_many
from koopjax.evaluation.designs import Design, build_design

FASTER = os.environ.get("KOOPJAX_FASTER", os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared",
                                                       "data", "faster", "faster.csv"))
RTOL_WELL = 1e-9    # float64, condition number of G <= 1e4
RTOL_ILL = 1e-5     # float64, kept condition number of G 1e10 (error ~ eps · κ(G))
RTOL_F32 = 1e-4     # float32 vs float64 predictions at the same tolerance (measured 2.5e-7 .. 1.8e-5)


def numpy_oracle(Psi, Y, w, rcond, ridge=0.0, W0=None):
    """``pinv(G, rcond) A`` (or the Tikhonov solve) and the rank by the eigenvalue rule, float64."""
    Psi, Y, w = (np.asarray(a, np.float64) for a in (Psi, Y, w))
    W0 = np.zeros((Psi.shape[1], Y.shape[1])) if W0 is None else np.asarray(W0, np.float64)
    m = w.sum()
    G = (Psi * w[:, None]).T @ Psi / m
    A = (Psi * w[:, None]).T @ (Y - Psi @ W0) / m
    if ridge > 0:
        W = W0 + np.linalg.solve(G + ridge * np.eye(len(G)), A)
    else:
        W = W0 + np.linalg.pinv(G, rcond=rcond, hermitian=True) @ A
    mu = np.linalg.eigvalsh(G)
    keep = mu > rcond * mu.max()
    discarded = mu[~keep].clip(0).sum() / mu.clip(0).sum()
    return W, int(keep.sum()), discarded, mu.max() / mu[keep].min()


def _problem(rng, M, N=12, k=3, kind="well"):
    r = min(M, N)
    Q, _ = np.linalg.qr(rng.normal(size=(M, r)))
    R = np.linalg.qr(rng.normal(size=(N, N)))[0][:r]
    s = np.logspace(0, -1, r) if kind == "well" else np.logspace(0, -5, r)
    Psi = (Q * s) @ R * np.sqrt(M)
    if kind == "ill":              # two exactly repeated columns: rank N - 2 at most
        Psi[:, -2:] = Psi[:, :2]
    Y = Psi @ rng.normal(size=(N, k)) + 0.01 * rng.normal(size=(M, k))
    w = rng.uniform(0.5, 2.0, M)
    w[rng.random(M) < 0.2] = 0.0
    w[:3] = 1.0                    # at least three pairs
    return Psi, Y, w


@pytest.mark.parametrize("kind", ["well", "ill"])
@pytest.mark.parametrize("M", [3, 10, 100, 1000, 10000])
def test_every_route_matches_numpy_pinv_with_the_stated_tolerance(x64, rng, M, kind):
    Psi, Y, w = _problem(rng, M, kind=kind)
    rcond = default_rcond(jnp.float64, Psi.shape[1])
    W_ref, rank_ref, disc_ref, cond_ref = numpy_oracle(Psi, Y, w, rcond)
    routes = ["auto", "primal", "svd"] + (["dual"] if M <= 1000 else [])
    tol = RTOL_WELL if kind == "well" else RTOL_ILL
    for route in routes:
        res = weighted_lstsq(jnp.asarray(Psi), jnp.asarray(Y), jnp.asarray(w), solver=route)
        err = np.linalg.norm(np.asarray(res.W) - W_ref) / np.linalg.norm(W_ref)
        assert err < tol, (route, err)
        assert int(res.rank) == rank_ref, route
        assert int(res.count) == int((w > 0).sum())
        np.testing.assert_allclose(float(res.discarded_energy), disc_ref, atol=1e-12)
        np.testing.assert_allclose(float(res.condition), cond_ref, rtol=1e-3 if kind == "ill" else 1e-8)
    if kind == "ill" and M >= 12:
        assert rank_ref == 10


def test_ridge_and_prior_match_the_tikhonov_oracle_on_every_route(x64, rng):
    Psi, Y, w = _problem(rng, 40, kind="ill")
    W0 = rng.normal(size=(12, 3))
    W_ref, rank_ref, _, _ = numpy_oracle(Psi, Y, w, default_rcond(jnp.float64, 12), ridge=1e-3, W0=W0)
    for route in ("auto", "primal", "svd", "dual", "cholesky"):
        res = weighted_lstsq(jnp.asarray(Psi), jnp.asarray(Y), jnp.asarray(w), ridge=1e-3, prior=W0, solver=route)
        np.testing.assert_allclose(res.W, W_ref, rtol=1e-8, atol=1e-9, err_msg=route)
        if route != "cholesky":            # the data's rank, reported whatever the ridge
            assert int(res.rank) == rank_ref


def test_route_choice_follows_the_shape():
    assert choose_route(5, 29) == "dual"
    assert choose_route(50, 29) == "primal"
    assert choose_route(45105, 32) == "svd"
    assert choose_route(45105, 32, "primal") == "primal"
    with pytest.raises(ValueError, match="solver"):
        choose_route(5, 5, "qr")


def test_default_tolerance_counts_features_not_pairs():
    eps = float(np.finfo(np.float32).eps)
    assert default_rcond(jnp.float32, 32) == pytest.approx(10 * 32 * eps)
    M = 45105          # issue 12 §1: 10·max(M, N)·eps was 0.054 here
    assert default_rcond(jnp.float32, 32) < 1e-3 * 10 * M * eps


def test_empty_window_returns_the_prior(x64, rng):
    W0 = rng.normal(size=(4, 2))
    for route in ("primal", "svd", "dual"):
        res = weighted_lstsq(jnp.asarray(rng.normal(size=(6, 4))), jnp.asarray(rng.normal(size=(6, 2))),
                             jnp.zeros(6), prior=W0, solver=route)
        np.testing.assert_array_equal(res.W, W0)
        assert int(res.rank) == 0 and float(res.condition) == 0 and float(res.discarded_energy) == 0


# ----------------------------------------------------------------------------- capacity independence


def _padded(Psi, Y, capacity):
    M = Psi.shape[0]
    pad = lambda a: np.concatenate([a, np.zeros((capacity - M,) + a.shape[1:])])
    return pad(Psi), pad(Y), np.concatenate([np.ones(M), np.zeros(capacity - M)])


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_same_window_at_capacity_n_2n_10n_gives_the_same_answer(rng, dtype, x64):
    """Issue 12 §2: padding (weight-0 rows) changes neither W nor the rank."""
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    X = rng.normal(size=(5, 9)) * 30
    U = rng.uniform(0.2, 0.35, (5, 2))
    Psi = np.asarray(d.lift_batch(jnp.asarray(X), jnp.asarray(U)))
    Y = rng.normal(size=(5, 9))
    dt = jnp.dtype(dtype)
    outs = []
    for capacity in (5, 10, 50):
        P, Yp, w = _padded(Psi, Y, capacity)
        outs.append(weighted_lstsq(jnp.asarray(P, dt), jnp.asarray(Yp, dt), jnp.asarray(w, dt)))
    W_ref, rank_ref, _, _ = numpy_oracle(Psi, Y, np.ones(5), default_rcond(dt, Psi.shape[1]))
    tol = 2e-3 if dtype == "float32" else 1e-8
    for res in outs:
        assert int(res.rank) == rank_ref == 5
        pred, pred_ref = Psi @ np.asarray(res.W, np.float64), Psi @ W_ref
        assert np.linalg.norm(pred - pred_ref) / np.linalg.norm(pred_ref) < tol


def test_online_predictions_do_not_depend_on_capacity_or_on_other_windows(rng):
    """Issue 12 §2 regression: N_T = 5 at capacity 5 / 50 / 200, and window=[3,5,10] vs 3 (float32)."""
    from tests.conftest import gripper_like_trajectory
    X, U = gripper_like_trajectory(rng, T=220, noise=0.05)
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    P = [np.asarray(kj.online_predictions(d, X, U, 5, capacity=c)) for c in (5, 50, 200)]
    ok = np.isfinite(P[0]).all(1)
    scale = np.abs(P[0][ok]).max()
    for other in P[1:]:
        np.testing.assert_array_equal(np.isfinite(other).all(1), ok)
        assert np.abs(other[ok] - P[0][ok]).max() < 1e-3 * scale
    both = np.asarray(kj.online_predictions(d, X, U, [3, 5, 10]))
    alone = np.asarray(kj.online_predictions(d, X, U, 3))
    ok3 = np.isfinite(alone).all(1)
    assert np.abs(both[0][ok3] - alone[ok3]).max() < 1e-3 * scale


# ----------------------------------------------------------------------------- one factorisation, same answers


def test_many_problems_equal_separate_solves_ranks_included(x64, rng):
    Psi, Y, w = _problem(rng, 30, N=10, kind="ill")
    Z = Psi[:, :7]
    for ridge in (0.0, 1e-4):
        for route in ("auto", "primal", "svd", "dual"):
            a, b = weighted_lstsq_many([(Psi, Y, None), (Z, Y[:, :1], None)], jnp.asarray(w), ridge=ridge,
                                       solver=route)
            for res, (P, T) in ((a, (Psi, Y)), (b, (Z, Y[:, :1]))):
                alone = weighted_lstsq(jnp.asarray(P), jnp.asarray(T), jnp.asarray(w), ridge=ridge, solver=route)
                W_ref, rank_ref, _, _ = numpy_oracle(P, T, w, default_rcond(jnp.float64, P.shape[1]), ridge=ridge)
                np.testing.assert_allclose(res.W, alone.W, rtol=1e-9, atol=1e-9)
                np.testing.assert_allclose(res.W, W_ref, rtol=1e-6, atol=1e-6)
                assert int(res.rank) == int(alone.rank) == rank_ref


def test_edmdc_matches_separate_numpy_solves(x64, rng):
    d = kj.polynomial_dictionary(2, 2)
    X = rng.uniform(-1, 1, (40, 2))
    U = rng.uniform(-1, 1, (40, 1))
    Xn = np.stack([0.9 * X[:, 0] + 0.1 * X[:, 1] ** 2, 0.8 * X[:, 1] + 0.2 * U[:, 0]], axis=1)
    model = kj.fit_edmdc(d, X, U, Xn, rcond=1e-12)
    Z, Zn = np.asarray(d.lift_batch(jnp.asarray(X))), np.asarray(d.lift_batch(jnp.asarray(Xn)))
    AB, rank_ab, _, _ = numpy_oracle(np.hstack([Z, U]), Zn, np.ones(40), 1e-12)
    C, rank_c, _, _ = numpy_oracle(Z, np.asarray(d.normalize_state(jnp.asarray(X))), np.ones(40), 1e-12)
    N = d.dim
    np.testing.assert_allclose(model.A, AB[:N].T, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(model.B, AB[N:].T, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(model.C, C.T, rtol=1e-8, atol=1e-9)
    assert int(model.rank) == rank_ab and int(model.readout_rank) == rank_c


def test_fit_edmd_with_a_prior_model_pulls_readout_and_K_in_one_solve(x64, rng):
    d = kj.polynomial_dictionary(3, 2, input_dim=1).with_bounds((-2, 2), (-1, 1))
    X, U = rng.uniform(-2, 2, (8, 3)), rng.uniform(-1, 1, (8, 1))
    Xn, Un = 0.9 * X + 0.1 * U, rng.uniform(-1, 1, (8, 1))
    prior = kj.fit_edmd(d, rng.uniform(-2, 2, (50, 3)), rng.uniform(-1, 1, (50, 1)),
                        rng.uniform(-2, 2, (50, 3)), rng.uniform(-1, 1, (50, 1)))
    model = kj.fit_edmd(d, X, U, Xn, Un, ridge=1e-2, prior=prior)
    Psi = np.asarray(d.lift_batch(jnp.asarray(X), jnp.asarray(U)))
    Psi_y = np.asarray(d.lift_batch(jnp.asarray(Xn), jnp.asarray(Un)))
    Yx = np.asarray(d.normalize_state(jnp.asarray(Xn)))
    r_ref = numpy_oracle(Psi, Yx, np.ones(8), 0.0, ridge=1e-2, W0=np.asarray(prior.readout))[0]
    K_ref = numpy_oracle(Psi, Psi_y, np.ones(8), 0.0, ridge=1e-2, W0=np.asarray(prior.K))[0]
    np.testing.assert_allclose(model.readout, r_ref, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(model.K, K_ref, rtol=1e-8, atol=1e-9)


# ----------------------------------------------------------------------------- rank reporting and warning


def test_host_fit_warns_once_when_a_direction_is_discarded(x64, rng):
    d = kj.identity_dictionary(3, 1)
    X = rng.normal(size=(30, 3))
    X[:, 2] = X[:, 0] + 1e-5 * rng.normal(size=30)   # a real but weak direction
    U = rng.normal(size=(30, 1))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = kj.fit_edmd(d, X, U, X + 0.1, rcond=1e-8)
    ranks = [w for w in caught if issubclass(w.category, RankWarning)]
    assert len(ranks) == 1 and "rank 3 of" in str(ranks[0].message)
    assert int(model.rank) == 3 and float(model.discarded_energy) > 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", RankWarning)
        kj.fit_edmd(d, X, U, X + 0.1, rcond=1e-13)            # keeps it: no warning
        kj.fit_edmd(d, X, U, X + 0.1, rcond=1e-8, ridge=1e-6)   # regularised, nothing truncated
        repeated = np.repeat(X[:1], 5, 0)                        # exactly rank 1: nothing lost
        kj.fit_edmd(d, repeated, np.repeat(U[:1], 5, 0), repeated + 0.1)
        # jitted fits never warn, whatever they truncate
        jax.jit(lambda w: fit_window(d, w, EDMDOptions(rcond=1e-8)))(make_window(X, U, X + 0.1))


def test_following_the_float32_warning_s_advice_recovers_the_float64_fit():
    """The README's ten-line example in float32: the Gram route drops two real directions and
    says so; the svd route at the rcond the warning names keeps them and matches float64."""
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.20, 0.35))
    X = np.random.default_rng(0).normal(0, 30, (41, 9))
    U = np.random.default_rng(1).uniform(0.2, 0.35, (40, 2))
    Psi = np.asarray(d.lift_batch(jnp.asarray(X[:-1]), jnp.asarray(U)), np.float64)   # float32 lift, then float64
    Y = np.asarray(d.normalize_state(jnp.asarray(X[1:])), np.float64)
    W_ref = np.linalg.lstsq(Psi, Y, rcond=None)[0]          # float64 NumPy oracle, full rank (σ_29/σ_1 = 2.5e-3)
    with pytest.warns(RankWarning, match=r"rank 27 of .* solver='svd', rcond=(\S+) keeps") as caught:
        plain = kj.fit_edmd(d, X[:-1], U, X[1:])
    advised = float(re.search(r"rcond=(\S+) keeps", str(caught[0].message)).group(1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RankWarning)
        svd = kj.fit_edmd(d, X[:-1], U, X[1:], solver="svd", rcond=advised)
    assert int(plain.rank) == 27 and int(svd.rank) == 29
    pred = lambda m: Psi @ np.asarray(m.readout, np.float64)
    scale = np.sqrt(np.mean((Psi @ W_ref) ** 2))
    assert np.max(np.abs(pred(svd) - Psi @ W_ref)) < 1e-4 * scale
    assert np.max(np.abs(pred(plain) - Psi @ W_ref)) > 1e-2 * scale     # what the warning is about


def test_edmdc_warns_for_the_c_solve_too(x64, rng):
    d = kj.identity_dictionary(2)
    X = rng.normal(size=(20, 2))
    X[:, 1] = X[:, 0] + 1e-5 * rng.normal(size=20)
    with pytest.warns(RankWarning, match="C solve"):
        kj.fit_edmdc(d, X, rng.normal(size=(20, 1)), X, rcond=1e-8)


# ----------------------------------------------------------------------------- large offline fits, real data


def test_offline_fit_on_50000_pairs_with_ridge_zero_completes_on_the_svd_route(rng):
    """Issue 12 §3: the design builder no longer forces the dual (M × M) route at ridge 0."""
    M = 50_000
    X = rng.uniform(-60, 60, (M, 9))
    U = rng.uniform(0.2, 0.35, (M, 2))
    U_tilde = (U - 0.275) / 0.075   # the dictionary's normalised input (no constant feature)
    Xn = 0.95 * X + 20 * (U_tilde @ rng.normal(size=(2, 9))) + 0.1 * rng.normal(size=(M, 9))
    built = build_design(Design("acd_edmd", "gripper"), 9, 2, state_bounds=(-60, 60), input_bounds=(0.2, 0.35))
    window = make_window(*(jnp.asarray(a, jnp.float32) for a in (X, U, Xn, U)))
    params = jax.jit(built.static.fit)(built.static.init(window), window)
    d = params.model.dictionary
    assert choose_route(M, d.dim) == "svd"
    Psi = np.asarray(d.lift_batch(jnp.asarray(X[:2000], jnp.float32), jnp.asarray(U[:2000], jnp.float32)), np.float64)
    pred = Psi @ np.asarray(params.model.readout, np.float64)
    truth = np.asarray(d.normalize_state(jnp.asarray(Xn[:2000], jnp.float32)), np.float64)
    assert int(params.model.rank) == min(d.dim, M) or float(params.model.discarded_energy) < 1e-5
    assert np.sqrt(np.mean((pred - truth) ** 2)) < 0.05 * np.sqrt(np.mean(truth ** 2))


def _faster():
    if not os.path.exists(FASTER):
        pytest.skip(f"FASTER log not found at {FASTER} (set KOOPJAX_FASTER)")
    a = np.genfromtxt(FASTER, delimiter=",", names=True)
    return np.stack([a["y"], a["d"]], axis=1), a["u"][:-1, None]


def test_float32_agrees_with_float64_on_the_faster_log(x64):
    """Issue 12 §1 regression on real data: 21k rows, normalised from the data.

    At the same tolerance, float32 and float64 give the same rank and predictions within
    ``RTOL_F32``; at their own defaults both beat persistence by far (the former rule
    ``10·max(M, N)·eps`` kept rank 6 of 12 in float32 here, 0.69× persistence).
    """
    X, U = _faster()
    d = kj.polynomial_dictionary(2, 2, input_dim=1).with_statistics(X[:-1], U)
    rc32 = default_rcond(jnp.float32, d.dim)
    args = lambda dt: [jnp.asarray(a, dt) for a in (X[:-1], U, X[1:])]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RankWarning)
        m32 = kj.fit_edmd(jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), d), *args(jnp.float32))
        m64_same = kj.fit_edmd(d, *args(jnp.float64), rcond=rc32)
        m64 = kj.fit_edmd(d, *args(jnp.float64))
        legacy = kj.fit_edmd(jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), d), *args(jnp.float32),
                             rcond=10 * len(U) * float(np.finfo(np.float32).eps))
    assert int(m32.rank) == int(m64_same.rank) >= d.dim - 1
    assert int(m64.rank) == d.dim and int(legacy.rank) < int(m32.rank)
    predict = lambda m, dt: np.asarray(jax.vmap(lambda x, u: kj.predict(m, x, u))(*args(dt)[:2]), np.float64)
    p32, p64s, p64 = predict(m32, jnp.float32), predict(m64_same, jnp.float64), predict(m64, jnp.float64)
    assert np.linalg.norm(p32 - p64s) / np.linalg.norm(p64s) < RTOL_F32
    persistence = np.mean((X[:-1] - X[1:]) ** 2)
    mse32, mse64 = np.mean((p32 - X[1:]) ** 2), np.mean((p64 - X[1:]) ** 2)
    assert mse32 < 0.1 * persistence and mse64 < 0.1 * persistence
    assert abs(mse32 - mse64) < 0.1 * mse64


def test_float32_rank_loss_on_faster_warns(x64):
    X, U = _faster()
    d = kj.polynomial_dictionary(2, 2, input_dim=1).with_statistics(X[:-1], U)
    d32 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), d)
    with pytest.warns(RankWarning):
        model = kj.fit_edmd(d32, *(jnp.asarray(a, jnp.float32) for a in (X[:-1], U, X[1:])))
    assert int(model.rank) < d.dim


def test_a_ridge_below_float32_resolution_does_not_amplify_rounding():
    """A stalled window (rows equal to 1e-4) in float32 with λ = 1e-8: the Gram's small
    eigenvalues are rounding noise, and 1/(μ + λ) on them amplified it (before: predictions up to
    0.26 off the float64 oracle on the dual route, 0.019 on the primal). Below the precision the
    directions are dropped, as at λ = 0; predictions near the window stay within float32's reach.
    The Cholesky route (which cannot see the spectrum) raises the ridge to its own floor."""
    rng = np.random.default_rng(0)
    N, M, lam = 6, 3, 1e-8
    worst = {"dual": 0.0, "primal": 0.0, "cholesky": 0.0}
    for _ in range(200):
        base = rng.normal(size=N)
        Psi = base + 1e-4 * rng.normal(size=(M, N))
        Y = Psi @ rng.normal(size=(N, 1)) + 1e-3 * rng.normal(size=(M, 1))
        x = base + 1e-4 * rng.normal(size=N)
        W64 = np.linalg.solve(Psi.T @ Psi / M + lam * np.eye(N), Psi.T @ Y / M)   # float64 Tikhonov oracle
        for route in worst:
            r = weighted_lstsq(jnp.asarray(Psi, jnp.float32), jnp.asarray(Y, jnp.float32), jnp.ones(M, jnp.float32),
                               ridge=lam, solver=route)
            worst[route] = max(worst[route], abs((x @ np.asarray(r.W, float))[0] - (x @ W64)[0]))
    assert max(worst.values()) < 5e-3, worst


def test_the_cholesky_route_below_float32_resolution_is_finite_on_real_data():
    """FASTER (the repository's slice), float32, ridge 1e-8: the factor of ``S + MλI`` was NaN
    (every prediction at ``N_T = 10`` on the full log); the route raises the shift to its
    precision floor and stays near the dual route's answer, which drops the same directions."""
    A = np.genfromtxt(os.path.join(os.path.dirname(__file__), "..", "data", "faster_slice.csv"), delimiter=",",
                      skip_header=1)
    X, U = A[:, [3, 4]].astype(np.float32), A[:-1, [2]].astype(np.float32)
    pad = lambda lo, hi: (lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))  # noqa: E731
    d = kj.acd_dictionary(("R", "R"), order=2, input_dim=1).with_bounds(pad(X.min(0), X.max(0)),
                                                                         pad(U.min(0), U.max(0)))
    for n_t in (10, 20):
        P = np.asarray(kj.online_predictions(d, X, U, window=n_t, ridge=1e-8, solver="cholesky", method="vmap"))
        ref = np.asarray(kj.online_predictions(d, X, U, window=n_t, ridge=1e-8, solver="dual", method="vmap"))
        assert np.isfinite(P[n_t + 1:]).all()
        mse = lambda Q: np.mean((Q[n_t + 1:] - X[n_t + 1:]) ** 2, 0)  # noqa: E731
        assert np.all(mse(P) < 2 * mse(ref)), (mse(P), mse(ref))


def test_the_rank_warning_does_not_advise_the_rcond_already_in_use():
    """Following the svd advice (rcond = (10 N eps)²) and still losing rank: the next warning says
    the directions are beyond float32, instead of advising the same rcond again."""
    from koopjax.estimators.edmd import warn_rank_loss

    eps = float(np.finfo(np.float32).eps)
    advised = (10.0 * 8 * eps) ** 2
    args = ("fit_edmd", 5, 100, 8, 0.0, np.float32(1e-3), "svd")
    with pytest.warns(RankWarning, match=f"pass rcond={advised:.1e}"):
        warn_rank_loss(*args)
    with pytest.warns(RankWarning, match="already what the svd route resolves .* compute in float64"):
        warn_rank_loss(*args, advised)
