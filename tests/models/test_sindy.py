"""Discrete-time SINDy: agreement with pysindy / scikit-learn's Lasso, masks, jit/vmap, bad input.

Agreement tolerance (float64, converged solvers): coefficients within ``COEF_ATOL`` of the
reference's, and identical support (ADMM's ``Z`` iterate, FISTA's proximal iterate and
coordinate descent all give exact zeros). Both LASSO solvers are held to the same references.
"""

from __future__ import annotations

import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pysindy as ps
import pytest
from sklearn.linear_model import Lasso
from sklearn.preprocessing import StandardScaler

from _baseline_data import gripper_like
from koopjax.errors import ConfigError
from koopjax.estimators.base import make_window
from koopjax.models.library import LibrarySpec, sindy_feature_names, sindy_library
from koopjax.models.sindy import (fit_sindy, lasso_objective, sindy_estimator)

COEF_ATOL = 1e-6
# iterations that converge each solver to COEF_ATOL on the raw (ill-conditioned) library
RAW_ITERS = {"admm": 20_000, "fista": 100_000}
SOLVERS = pytest.mark.parametrize("solver", ["admm", "fista"])


def _nonlinear_data(M=200, n=3, m=2, seed=0):
    rng = np.random.default_rng(seed)
    X, U = rng.normal(size=(M, n)), rng.normal(size=(M, m))
    A = 0.5 * rng.normal(size=(n, n))
    Xn = X @ A + 0.3 * np.sin(X) - 0.2 * U[:, :1] ** 2 + 0.01 * rng.normal(size=(M, n))
    return X, U, Xn


def _pysindy_lasso(X, U, Xn, alpha, spec=LibrarySpec()):
    lib = (ps.PolynomialLibrary(degree=2, include_interaction=False)
           + ps.FourierLibrary(n_frequencies=spec.frequencies))
    lasso = Lasso(alpha=alpha, fit_intercept=False, tol=1e-13, max_iter=500_000)
    model = ps.DiscreteSINDy(optimizer=ps.optimizers.WrappedOptimizer(lasso, unbias=False),
                             feature_library=lib)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(X, t=1.0, x_next=Xn, u=U)
    return model.coefficients().T  # (p, n)


def _fit(X, U, Xn, weights=None, **kw):
    est = sindy_estimator(**kw)
    w = make_window(X, U, Xn, weights=weights)
    return jax.jit(est.fit)(est.init(w), w), est


def _assert_agree(ours, ref):
    np.testing.assert_allclose(ours, ref, atol=COEF_ATOL, rtol=0)
    np.testing.assert_array_equal(ours != 0, ref != 0)


@SOLVERS
@pytest.mark.parametrize("case", ["gaussian", "gripper_finger"])
def test_agrees_with_pysindy_discrete_lasso(x64, case, solver):
    if case == "gaussian":
        X, U, Xn = _nonlinear_data()
        alpha = 1e-2
    else:  # one finger of the gripper-like data, in dm so that x² stays O(1)
        Xa, Ua = gripper_like(300, seed=3)
        X, U, Xn = Xa[:-1, :3] / 100, Ua[:, :1], Xa[1:, :3] / 100
        alpha = 1e-3
    ref = _pysindy_lasso(X, U, Xn, alpha)
    # raw (unstandardised) features are ill-conditioned: both solvers need many iterations
    params, _ = _fit(X, U, Xn, alpha=alpha, standardize="none", solver=solver,
                     num_iters=RAW_ITERS[solver])
    assert 0 < np.count_nonzero(ref) < ref.size  # a sparse, non-trivial support
    _assert_agree(np.asarray(params.coefficients), ref)


@SOLVERS
@pytest.mark.parametrize("mode", ["center", "scale"])
def test_centred_modes_agree_with_sklearn_intercept(x64, mode, solver):
    X, U, Xn = _nonlinear_data(seed=1)
    Theta = np.asarray(sindy_library(X, U))[:, 1:]
    if mode == "scale":
        scaler = StandardScaler().fit(Theta)
        F, scale = scaler.transform(Theta), scaler.scale_
    else:
        F, scale = Theta, np.ones(Theta.shape[1])
    lasso = Lasso(alpha=2e-2, tol=1e-13, max_iter=500_000).fit(F, Xn)
    coef = lasso.coef_.T / scale[:, None]
    # sklearn's intercept is in F's coordinates: standardised F has mean 0
    shift = Theta.mean(0) @ coef if mode == "scale" else 0.0
    ref = np.vstack([lasso.intercept_ - shift, coef])
    params, _ = _fit(X, U, Xn, alpha=2e-2, standardize=mode, solver=solver, num_iters=3000)
    ours = np.asarray(params.coefficients)
    np.testing.assert_allclose(ours, ref, atol=COEF_ATOL, rtol=0)
    np.testing.assert_array_equal(ours[1:] != 0, ref[1:] != 0)


@SOLVERS
def test_weights_equal_sklearn_sample_weight_and_masking_equals_slice(x64, solver):
    X, U, Xn = _nonlinear_data(M=120, seed=2)
    rng = np.random.default_rng(0)
    w = rng.uniform(0.2, 2.0, size=120)
    w[::7] = 0.0
    params, _ = _fit(X, U, Xn, weights=w, alpha=1e-2, standardize="none", solver=solver,
                     num_iters=5000)
    Theta = np.asarray(sindy_library(X, U))
    ref = Lasso(alpha=1e-2, fit_intercept=False, tol=1e-13, max_iter=500_000).fit(
        Theta, Xn, sample_weight=w).coef_.T
    _assert_agree(np.asarray(params.coefficients), ref)
    # weight 0 with garbage (NaN) data == the explicit slice without those rows
    Xbad = X.copy()
    Xbad[::7] = np.nan
    masked, _ = _fit(Xbad, U, Xn, weights=w, alpha=1e-2, standardize="scale", solver=solver,
                     num_iters=500)
    keep = w > 0
    sliced, _ = _fit(X[keep], U[keep], Xn[keep], weights=w[keep], alpha=1e-2,
                     standardize="scale", solver=solver, num_iters=500)
    np.testing.assert_allclose(masked.coefficients, sliced.coefficients, atol=1e-10)


@SOLVERS
def test_small_window_objective_close_to_converged_lasso(x64, solver):
    """With N_T = 10 < p = 45 each solver's default iteration count nearly reaches the optimum."""
    Xa, Ua = gripper_like(40, seed=5)
    X, U, Xn = Xa[20:30], Ua[20:30], Xa[21:31]
    Theta = np.asarray(sindy_library(X, U))
    Xi = np.asarray(fit_sindy(jnp.asarray(Theta), jnp.asarray(Xn), jnp.ones(10), alpha=0.1,
                              standardize="scale", solver=solver))
    sc = StandardScaler().fit(Theta[:, 1:])
    keep = sc.scale_ > 1e-9
    F = sc.transform(Theta[:, 1:])[:, keep]
    ref = Lasso(alpha=0.1, tol=1e-12, max_iter=50_000).fit(F, Xn).coef_.T
    wn = np.full(10, 0.1)
    Yc = Xn - Xn.mean(0)
    ours_s = (Xi[1:] * sc.scale_[:, None])[keep]
    f_ours = float(lasso_objective(F, Yc, wn, ours_s, 0.1))
    f_ref = float(lasso_objective(F, Yc, wn, ref, 0.1))
    # coordinate descent is itself slow here (ill-conditioned): allow it a little slack too
    assert f_ref * (1 - 1e-3) <= f_ours <= f_ref * (1 + 2e-2)


def test_threshold_zeroes_small_coefficients(x64):
    X, U, Xn = _nonlinear_data(seed=4)
    loose, _ = _fit(X, U, Xn, alpha=1e-3, num_iters=2000)
    tight, _ = _fit(X, U, Xn, alpha=1e-3, num_iters=2000, threshold=0.05)
    assert np.count_nonzero(tight.coefficients[1:]) < np.count_nonzero(loose.coefficients[1:])
    huge, est = _fit(X, U, Xn, alpha=1e-3, num_iters=200, threshold=1e9)
    np.testing.assert_array_equal(np.asarray(huge.coefficients[1:]), 0.0)
    # only the intercept is left: every prediction is the mean next state
    np.testing.assert_allclose(est.predict(huge, X[0], U[0]), Xn.mean(0), atol=1e-12)


def test_increment_target_and_prediction(x64):
    X, U, Xn = _nonlinear_data(seed=5)
    state, est_s = _fit(X, U, Xn, alpha=1e-3, target="state", num_iters=500)
    inc, est_i = _fit(X, U, Xn, alpha=1e-3, target="increment", num_iters=500)
    Theta = np.asarray(sindy_library(X, U))
    np.testing.assert_allclose(jax.vmap(est_s.predict, (None, 0, 0))(state, X, U),
                               Theta @ np.asarray(state.coefficients), atol=1e-12)
    np.testing.assert_allclose(jax.vmap(est_i.predict, (None, 0, 0))(inc, X, U),
                               X + Theta @ np.asarray(inc.coefficients), atol=1e-12)


@SOLVERS
def test_jit_equals_nojit_and_vmap_equals_loop(solver):
    Xa, Ua = gripper_like(30, seed=6)
    Xa, Ua = Xa.astype(np.float32), Ua.astype(np.float32)
    est = sindy_estimator(alpha=1e-2, solver=solver, num_iters=60)
    starts = np.arange(0, 20, 4)
    windows = [make_window(Xa[s:s + 10], Ua[s:s + 10], Xa[s + 1:s + 11]) for s in starts]
    p0 = est.init(windows[0])
    fit = jax.jit(est.fit)
    jitted = [fit(p0, w) for w in windows]
    # float32 rounding: batched and single LAPACK solves (ADMM's ridge step) round differently,
    # and on these collinear windows the raw-feature coefficients (up to ~1e2, the intercept
    # a difference of large terms) move by ~1e-4 of their size while the predictions, checked
    # below to 1e-3 mm, do not: the coefficient tolerance is relative to the largest one
    def close(a, b):
        tol = 1e-3 * float(np.abs(np.asarray(b)).max())
        np.testing.assert_allclose(a, b, rtol=0, atol=tol)

    eager = est.fit(p0, windows[1])  # op-by-op dispatch; one window keeps the test fast
    close(eager.coefficients, jitted[1].coefficients)
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *windows)
    batched = jax.jit(jax.vmap(est.fit, (None, 0)))(p0, stacked)
    for k, b in enumerate(jitted):
        close(batched.coefficients[k], b.coefficients)
        x_next = est.predict(b, Xa[starts[k] + 10], Ua[starts[k] + 10])
        assert x_next.dtype == jnp.float32 and x_next.shape == (9,)
        x_batched = est.predict(jax.tree.map(lambda a, k=k: a[k], batched), Xa[starts[k] + 10],
                                Ua[starts[k] + 10])
        np.testing.assert_allclose(x_batched, x_next, atol=1e-3)  # mm


def test_one_trace_per_shape():
    traces = []
    est = sindy_estimator(num_iters=20)

    @jax.jit
    def step(params, window, x, u):
        traces.append(1)
        params = est.fit(params, window)
        return params, est.predict(params, x, u)

    Xa, Ua = gripper_like(30, seed=7)
    Xa, Ua = Xa.astype(np.float32), Ua.astype(np.float32)
    w = make_window(Xa[:5], Ua[:5], Xa[1:6])
    params = est.init(w)
    for s in range(6):
        w = make_window(Xa[s:s + 5], Ua[s:s + 5], Xa[s + 1:s + 6])
        params, x_next = step(params, w, Xa[s + 5], Ua[s + 5])
    assert len(traces) == 1
    assert params.coefficients.dtype == jnp.float32


@pytest.mark.parametrize("standardize", ["none", "center", "scale"])
def test_degenerate_windows_are_finite(standardize):
    Xa, Ua = gripper_like(12, seed=8)
    Xa, Ua = Xa.astype(np.float32), Ua.astype(np.float32)
    est = sindy_estimator(standardize=standardize)
    fit, predict = jax.jit(est.fit), jax.jit(est.predict)
    const_u = np.full((10, 2), 0.27, np.float32)
    cases = {
        "constant inputs": make_window(Xa[:10], const_u, Xa[1:11]),
        "one pair": make_window(Xa[:3], Ua[:3], Xa[1:4], weights=np.array([0, 0, 1.])),
        "constant everything": make_window(np.tile(Xa[:1], (5, 1)), const_u[:5],
                                           np.tile(Xa[:1], (5, 1))),
    }
    for name, w in cases.items():
        params = fit(est.init(w), w)
        x_next = predict(params, Xa[10], const_u[0])
        assert np.all(np.isfinite(params.coefficients)), name
        assert np.all(np.isfinite(x_next)), name
    if standardize != "none":  # a constant input carries no information: zero coefficients
        params = fit(est.init(cases["constant inputs"]), cases["constant inputs"])
        from koopjax.models.library import sindy_feature_names
        names = sindy_feature_names([f"x{i}" for i in range(9)], ["u1", "u2"])
        rows = [i for i, nm in enumerate(names) if "u" in nm]
        np.testing.assert_array_equal(np.asarray(params.coefficients)[rows], 0.0)
    empty = make_window(Xa[:4], Ua[:4], Xa[1:5], weights=np.zeros(4))
    params = fit(est.init(empty), empty)
    np.testing.assert_array_equal(predict(params, Xa[4], Ua[4]), Xa[4])  # persistence


def test_bad_options_raise():
    with pytest.raises(ConfigError, match="standardize"):
        sindy_estimator(standardize="zscore")
    with pytest.raises(ConfigError, match="target"):
        sindy_estimator(target="derivative")
    with pytest.raises(ConfigError, match="solver"):
        sindy_estimator(solver="lars")
    with pytest.raises(ConfigError, match="num_iters"):
        sindy_estimator(num_iters=0)


def test_regularisation_is_traceable_for_sweeps(x64):
    """alpha and threshold are plain array arguments of fit_sindy: a vmapped sweep == a loop."""
    X, U, Xn = _nonlinear_data(M=60, seed=9)
    Theta, Y, w = jnp.asarray(sindy_library(X, U)), jnp.asarray(Xn), jnp.ones(60)
    alphas = jnp.array([1e-3, 1e-2, 1e-1])
    sweep = jax.jit(jax.vmap(lambda a: fit_sindy(Theta, Y, w, alpha=a, threshold=a,
                                                 num_iters=200)))(alphas)
    for k, a in enumerate(np.asarray(alphas)):
        one = fit_sindy(Theta, Y, w, alpha=float(a), threshold=float(a), num_iters=200)
        np.testing.assert_allclose(sweep[k], one, atol=1e-10)
    nnz = [int(np.count_nonzero(s)) for s in np.asarray(sweep)]
    assert nnz[0] > nnz[1] > nnz[2]  # more regularisation, sparser model


@SOLVERS
def test_warm_start_from_the_optimum_stays_there(x64, solver):
    """Started at the converged solution, the solver stays put (the init map is consistent;
    for ADMM the dual starts at -∇f(init)/ρ, which makes the optimum a fixed point)."""
    X, U, Xn = _nonlinear_data(M=80, seed=10)
    converged, _ = _fit(X, U, Xn, alpha=1e-2, solver=solver, num_iters=3000)
    est = sindy_estimator(alpha=1e-2, solver=solver, num_iters=5, warm_start=True)
    w = make_window(X, U, Xn)
    again = jax.jit(est.fit)(converged, w)
    np.testing.assert_allclose(again.coefficients, converged.coefficients, atol=1e-9)
    cold = jax.jit(sindy_estimator(alpha=1e-2, solver=solver, num_iters=5).fit)(converged, w)
    assert np.abs(np.asarray(cold.coefficients - converged.coefficients)).max() > 1e-3


def test_admm_and_fista_reach_the_same_minimiser(x64):
    """Two independent solvers, each run long, agree on a small under-determined window."""
    from koopjax.models.sindy import lasso_admm, lasso_fista
    Xa, Ua = gripper_like(40, seed=11)
    Theta = np.asarray(sindy_library(Xa[10:18], Ua[10:18]))[:, 1:]
    Theta = Theta[:, Theta.std(0) > 1e-9]
    F = jnp.asarray((Theta - Theta.mean(0)) / Theta.std(0))
    Y = jnp.asarray(Xa[11:19] - Xa[11:19].mean(0))
    wn = jnp.full(8, 1 / 8)
    za = lasso_admm(F, Y, wn, 0.05, num_iters=20_000)
    zf = lasso_fista(F, Y, wn, 0.05, num_iters=200_000)
    fa, ff = (float(lasso_objective(F, Y, wn, z, 0.05)) for z in (za, zf))
    assert abs(fa - ff) <= 1e-6 * ff
    # the default 60 ADMM iterations are within a few per cent of that optimum
    f60 = float(lasso_objective(F, Y, wn, lasso_admm(F, Y, wn, 0.05), 0.05))
    assert ff <= f60 <= ff * 1.05


# ----------------------------------------------------------------------------- well-posedness (issue 12 §5)

F32_MSE_RTOL = 2e-2    # float32 vs float64 online MSE on the FASTER log (measured 1e-3)
FASTER = os.environ.get("KOOPJAX_FASTER", os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared",
                                                       "data", "faster", "faster.csv"))


def test_near_constant_columns_are_dropped_in_every_precision(x64):
    """The feature rule is the same in float32 and float64: a variable sitting near 0 makes
    ``z²`` and ``cos z`` vary by ~1e-8 of their size, below ``FEATURE_TOL``, so they get zero
    coefficients in both precisions even where the target depends on them (the former
    rounding-only rule kept them in float64 only, so the two precisions fitted different
    models and float64 extrapolated the amplified column)."""
    rng = np.random.default_rng(3)
    X = np.stack([1e-4 * rng.normal(size=10), rng.normal(size=10)], axis=1)
    U = rng.normal(size=(10, 1))
    Xn = 0.9 * X + 0.1 * U
    Xn[:, 0] += 1e4 * X[:, 0] ** 2
    names = sindy_feature_names(["a", "b"], ["u"])
    dead = [names.index(k) for k in ("a^2", "cos(1 a)")]
    preds = []
    for dtype in (jnp.float32, jnp.float64):
        est = sindy_estimator(alpha=1e-5, num_iters=500)
        w = make_window(*(jnp.asarray(v, dtype) for v in (X, U, Xn)))
        params = jax.jit(est.fit)(est.init(w), w)
        np.testing.assert_array_equal(np.asarray(params.coefficients)[dead], 0.0)
        preds.append(np.asarray(est.predict(params, jnp.asarray([3e-3, 0.5], dtype), jnp.zeros(1, dtype))))
    np.testing.assert_allclose(preds[0], preds[1], rtol=1e-3, atol=1e-4)


def test_condition_number_matches_numpy_on_the_standardised_library(x64):
    X, U, Xn = _nonlinear_data(M=30, seed=11)
    est = sindy_estimator(alpha=1e-3)
    w = make_window(X, U, Xn)
    params = jax.jit(est.fit)(est.init(w), w)
    Theta = np.asarray(sindy_library(X, U))[:, 1:]          # the constant becomes the intercept
    Ts = (Theta - Theta.mean(0)) / Theta.std(0)
    mu = np.linalg.eigvalsh(Ts @ Ts.T / len(Ts))
    keep = mu > 10 * (Theta.shape[1] + 1) * np.finfo(np.float64).eps * mu.max()
    np.testing.assert_allclose(float(params.condition), mu.max() / mu[keep].min(), rtol=1e-6)


def test_window_normalisation_equals_the_raw_library_on_normalised_data(x64):
    X, U, Xn = _nonlinear_data(M=40, seed=12)
    X, U, Xn = 40 + 3 * X, 0.27 + 0.02 * U, 40 + 3 * Xn     # millimetres and PWM duties
    w = make_window(X, U, Xn)
    est = sindy_estimator(alpha=1e-3, normalize="window", num_iters=300)
    params = jax.jit(est.fit)(est.init(w), w)
    Z = np.hstack([X, U])
    shift, scale = Z.mean(0), Z.std(0)
    np.testing.assert_allclose(params.shift, shift, rtol=1e-12)
    np.testing.assert_allclose(params.scale, scale, rtol=1e-10)
    raw = sindy_estimator(alpha=1e-3, num_iters=300)
    wn = make_window((X - shift[:3]) / scale[:3], (U - shift[3:]) / scale[3:], Xn)
    ref = jax.jit(raw.fit)(raw.init(wn), wn)
    np.testing.assert_allclose(params.coefficients, ref.coefficients, atol=1e-9)
    x, u = X[5] + 0.1, U[5]
    np.testing.assert_allclose(est.predict(params, x, u),
                               raw.predict(ref, (x - shift[:3]) / scale[:3], (u - shift[3:]) / scale[3:]), atol=1e-9)
    with pytest.raises(ConfigError, match="normalize"):
        sindy_estimator(normalize="zscore")


@pytest.mark.parametrize("normalize", ["none", "window"])
def test_float32_agrees_with_float64_on_the_faster_log(x64, normalize):
    """Issue 12 §5 regression: online SINDy at N_T = 10 on real data (FASTER, 200 samples)."""
    import koopjax as kj
    if not os.path.exists(FASTER):
        pytest.skip(f"FASTER log not found at {FASTER} (set KOOPJAX_FASTER)")
    a = np.genfromtxt(FASTER, delimiter=",", names=True)
    X = np.stack([a["y"], a["d"]], axis=1)[:801:4]
    U = a["u"][:800:4, None]
    persistence = np.mean((X[1:-1] - X[2:]) ** 2)
    mse = {}
    for dtype in (jnp.float32, jnp.float64):
        P = np.asarray(kj.online_predictions(sindy_estimator(alpha=1e-3, normalize=normalize),
                                             jnp.asarray(X, dtype), jnp.asarray(U, dtype), 10), np.float64)
        ok = np.isfinite(P).all(1)
        mse[dtype] = np.mean((P[ok] - X[ok]) ** 2)
    assert abs(mse[jnp.float32] - mse[jnp.float64]) < F32_MSE_RTOL * mse[jnp.float64]
    assert mse[jnp.float64] < 0.2 * persistence
