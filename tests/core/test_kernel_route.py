"""The sliding-window kernel route and the element-wise Jacobi solver against float64 NumPy.

Oracles: ``numpy.linalg.eigh`` for the eigen-solver; ``numpy.linalg.pinv(G, rcond) @ A`` on
the explicit slice of every window (pairs with a NaN dropped) for the exact route; the
LAPACK routes of ``weighted_lstsq`` for the ridge route.
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.errors import ConfigError, RankWarning, ShapeError
from koopjax.estimators.linalg import default_rcond
from koopjax.estimators.numpy_reference import gripper_lift
from koopjax.estimators.small_eigh import (FACTORED_MAX, default_sweeps, factored_tolerance, jacobi_eigh,
                                           jacobi_eigh_minor, max_factored_sweeps, one_sided_jacobi_minor,
                                           pinv_psd, pinv_psd_solve_minor, pivoted_cholesky_minor)
from koopjax.online import kernel as kernel_module
from koopjax.online.kernel import kernel_online_fit, kernel_online_predictions
from koopjax.online import loop as loop_module
from koopjax.online.loop import _kernel_call, _online_jit
from koopjax.online.windows import pair_arrays, sliding_window
from koopjax.plants.synthetic import synthetic_gripper_trajectory

BOUNDS = ((-100.0, 100.0), (0.2, 0.35))
FEATURES = 29
RTOL_F64 = 1e-7        # exact route vs NumPy pinv, float64, relative to the prediction scale
F32_VS_F64 = (0.03, 0.002)   # float32 vs float64 exact route, max and RMS in mm (tips span ~100 mm),
                             # both at the float32 default rcond (measured: 0.010 and 0.0007)


def _dictionary():
    return kj.gripper_dictionary().with_bounds(*BOUNDS)


def _spread_grams(rng, batch, size):
    """PSD ``(batch, size, size)`` Grams of 29 features with a 6-decade spectrum; half rank-deficient."""
    P = rng.standard_normal((batch, size, FEATURES)) * np.logspace(0, -3, FEATURES)
    P[: batch // 2, -1] = P[: batch // 2, 0]       # a repeated sample
    return np.einsum("bin,bjn->bij", P, P)


def _numpy_windows(X, U, n_t, rcond):
    """Per-window ``pinv(G, rcond) @ A`` on the explicit slice: predictions, ranks and conditions of ``G``."""
    d = _dictionary()
    shift, scale = np.asarray(d.params["shift"], np.float64), np.asarray(d.params["scale"], np.float64)
    n = X.shape[1]
    lift = lambda x, u: gripper_lift((x - shift[:n]) / scale[:n], (u - shift[n:]) / scale[n:])
    T = U.shape[0]
    pred, rank, kappa = np.full((T + 1, n), np.nan), np.zeros(T + 1, int), np.ones(T + 1)
    ok = lambda j: np.isfinite(X[j]).all() and np.isfinite(U[j]).all() and np.isfinite(X[j + 1]).all()
    for t in range(n_t, T):
        rows = [j for j in range(t - n_t, t) if ok(j)]
        if not rows or not (np.isfinite(X[t]).all() and np.isfinite(U[t]).all()):
            continue
        Psi = np.stack([lift(X[j], U[j]) for j in rows])
        Y = (X[np.array(rows) + 1] - shift[:n]) / scale[:n]
        G, A = Psi.T @ Psi / len(rows), Psi.T @ Y / len(rows)
        lam = np.linalg.eigvalsh(G)
        rank[t + 1] = np.sum(lam > rcond * lam.max())
        kappa[t + 1] = lam.max() / lam[lam > rcond * lam.max()].min()
        pred[t + 1] = lift(X[t], U[t]) @ (np.linalg.pinv(G, rcond=rcond, hermitian=True) @ A) * scale[:n] + shift[:n]
    return pred, rank, kappa


def _assert_close(P, ref, kappa):
    """Equal to float64 accuracy: ``RTOL_F64``, widened to ``100 eps κ`` where ``G`` kept ``κ > 1e6``."""
    scale = np.nanmax(np.abs(ref))
    atol = scale * np.maximum(RTOL_F64, 100 * np.finfo(np.float64).eps * kappa)[:, None]
    assert np.array_equal(np.isnan(P), np.isnan(ref))
    bad = np.abs(np.asarray(P) - ref) > atol
    assert not np.any(bad), (np.argwhere(bad)[:5], np.nanmax(np.abs(np.asarray(P) - ref) / atol))


def _rank_deficient_trajectory(rng, T=80):
    """Held inputs, a stretch of repeated samples, an occluded state and a missing input."""
    X, U = synthetic_gripper_trajectory(rng, T, noise_mm=0.05, hold=6)
    X[20:31] = X[20]            # pairs 20..29 are one repeated sample (x, u) -> x
    U[20:30] = U[20]
    X[45] = np.nan
    U[60] = np.nan
    return X, U


# --- the eigen-solver -------------------------------------------------------------------------

@pytest.mark.parametrize("size", [1, 2, 3, 5, 6, 10, 17])
def test_jacobi_eigh_matches_numpy_eigh(x64, rng, size):
    S = _spread_grams(rng, 40, size)
    lam, V, off = jacobi_eigh(S)
    lam, V = np.asarray(lam), np.asarray(V)
    ref = np.linalg.eigvalsh(S)
    scale = np.abs(ref).max(-1, keepdims=True)
    np.testing.assert_allclose(np.sort(lam, -1) / scale, ref / scale, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("bik,bk,bjk->bij", V, lam, V) / scale[..., None], S / scale[..., None],
                               rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.swapaxes(V, 1, 2) @ V, np.broadcast_to(np.eye(size), S.shape), rtol=0, atol=1e-14)
    assert np.all(np.asarray(off) < 1e-15 * size)


@pytest.mark.parametrize("dtype, tol", [(np.float64, 4 * 2.3e-16), (np.float32, 20 * 1.2e-7)])
@pytest.mark.parametrize("size", [4, 10, 16, 32])
def test_default_sweeps_reach_working_precision(x64, rng, dtype, tol, size):
    S = _spread_grams(rng, 20, size).astype(dtype)
    r = jacobi_eigh(S)
    assert r.eigenvalues.dtype == dtype
    assert float(np.max(r.off)) < tol * np.sqrt(size), (default_sweeps(size, dtype), float(np.max(r.off)))
    fewer = jacobi_eigh(S, sweeps=2)
    assert float(np.max(fewer.off)) > 1e3 * tol      # the residual measures convergence, it can fail


def test_decoupled_rows_stay_exact(x64, rng):
    """Zero rows/columns (padding slots) keep eigenvalue 0 and a unit eigenvector; never mixed."""
    S = _spread_grams(rng, 8, 5)
    S[:, 2, :] = 0.0
    S[:, :, 2] = 0.0
    lam, V, _ = jacobi_eigh(S)
    lam, V = np.asarray(lam), np.asarray(V)
    assert np.all(np.sum(lam == 0.0, -1) == 1)
    col = np.argmax(lam == 0.0, -1)
    np.testing.assert_array_equal(np.abs(V[np.arange(8), :, col]), np.broadcast_to(np.eye(5)[2], (8, 5)))
    np.testing.assert_array_equal(V[:, 2, :] != 0, lam == 0.0)


@pytest.mark.parametrize("rcond", [1e-12, 1e-4])
def test_pinv_psd_matches_numpy_pinv_and_vmaps(x64, rng, rcond):
    S = _spread_grams(rng, 30, 6)
    R = rng.standard_normal((30, 6, 3))
    ref = np.linalg.pinv(S, rcond=rcond, hermitian=True)
    ref_rank = np.sum(np.linalg.eigvalsh(S) > rcond * np.linalg.eigvalsh(S).max(-1, keepdims=True), -1)
    inv, rank = jax.vmap(lambda s: pinv_psd(s, rcond))(S)         # one matrix per call, vmapped
    np.testing.assert_allclose(np.asarray(inv) @ R, ref @ R, rtol=1e-8, atol=1e-8 * np.abs(ref @ R).max())
    np.testing.assert_array_equal(rank, ref_rank)
    X, rank_minor, _ = pinv_psd_solve_minor(jnp.moveaxis(S, 0, -1), jnp.moveaxis(R, 0, -1), rcond)
    np.testing.assert_allclose(np.moveaxis(np.asarray(X), -1, 0), ref @ R, rtol=1e-8,
                               atol=1e-8 * np.abs(ref @ R).max())
    np.testing.assert_array_equal(rank_minor, ref_rank)


def _clustered_grams(rng, batch, size, ridge):
    """Low-rank Grams plus ``ridge`` times the identity: a cluster of equal eigenvalues (the slow case)."""
    rank = rng.integers(1, size + 1, batch)
    F = [rng.standard_normal((FEATURES, r)) @ rng.standard_normal((r, size)) for r in rank]
    return np.stack([f.T @ f + ridge * np.trace(f.T @ f) / size * np.eye(size) for f in F])


@pytest.mark.parametrize("size", [3, 5, 10, 16])
def test_pivoted_cholesky_factors_and_keeps_zero_rows(x64, rng, size):
    S = _spread_grams(rng, 20, size)
    S[:, 1, :] = S[:, :, 1] = 0.0                     # a padding slot
    L = np.moveaxis(np.asarray(pivoted_cholesky_minor(jnp.moveaxis(jnp.asarray(S), 0, -1))), -1, 0)
    scale = np.abs(S).max((1, 2), keepdims=True)
    np.testing.assert_allclose(L @ np.swapaxes(L, 1, 2) / scale, S / scale, rtol=0, atol=size * 1e-15)
    np.testing.assert_array_equal(L[:, 1], 0.0)
    # The first column is the largest diagonal entry's row of S over its square root.
    p = np.argmax(np.diagonal(S, axis1=1, axis2=2), -1)
    np.testing.assert_allclose(L[:, :, 0], S[np.arange(20), :, p] / np.sqrt(S[np.arange(20), p, p])[:, None],
                               rtol=1e-14)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("size", [3, 8, FACTORED_MAX])
def test_one_sided_stopping_rule_orthogonalises_clustered_spectra(x64, rng, dtype, size):
    """The rule stops at the tolerance on ridge-shifted low-rank Grams; a fixed short run does not."""
    S = np.concatenate([_clustered_grams(rng, 40, size, 1e-2), _spread_grams(rng, 40, size)])
    L = pivoted_cholesky_minor(jnp.moveaxis(jnp.asarray(S, dtype), 0, -1))
    G, sweeps, cos = one_sided_jacobi_minor(L)
    assert int(sweeps) < max_factored_sweeps(size) and float(cos) <= factored_tolerance(size, dtype)
    G = np.moveaxis(np.asarray(G, np.float64), -1, 0)
    norms = np.linalg.norm(G, axis=1)
    gram = np.swapaxes(G, 1, 2) @ G / np.maximum(norms[:, :, None] * norms[:, None, :], 1e-300)
    off = np.abs(gram - np.eye(gram.shape[-1]) * (norms[:, :, None] > 0))
    assert off.max() < 2 * factored_tolerance(size, dtype), off.max()    # measured independently
    scale = np.abs(S).max((1, 2), keepdims=True)
    np.testing.assert_allclose(G @ np.swapaxes(G, 1, 2) / scale, S / scale, rtol=0,
                               atol=50 * size * np.finfo(dtype).eps)
    _, _, cos_short = one_sided_jacobi_minor(L, sweeps=1)
    assert float(cos_short) > 100 * factored_tolerance(size, dtype)    # the measure can fail


@pytest.mark.parametrize("size", [5, 10])
def test_factored_solve_matches_numpy_pinv_on_hard_spectra(x64, rng, size):
    """Clustered, rank-deficient and padded Grams: ``S† R`` and the rank as ``numpy.linalg.pinv``."""
    S = np.concatenate([_clustered_grams(rng, 30, size, 1e-4), _clustered_grams(rng, 30, size, 0.0),
                        _spread_grams(rng, 30, size)])
    S[::3, 0, :] = S[::3, :, 0] = 0.0                  # padding slots
    R = rng.standard_normal(S.shape[:2] + (2,))
    rcond = 1e-10
    ref = np.linalg.pinv(S, rcond=rcond, hermitian=True) @ R
    eig = np.linalg.eigvalsh(S)
    ref_rank = np.sum(eig > rcond * eig.max(-1, keepdims=True), -1)
    X, rank, _ = pinv_psd_solve_minor(jnp.moveaxis(jnp.asarray(S), 0, -1), jnp.moveaxis(jnp.asarray(R), 0, -1),
                                      rcond)
    X = np.moveaxis(np.asarray(X), -1, 0)
    np.testing.assert_array_equal(rank, ref_rank)
    np.testing.assert_array_equal(X[::3, 0], 0.0)
    kappa = np.array([e.max() / e[e > rcond * e.max()].min() for e in eig])
    err = np.abs(X - ref).max((1, 2)) / np.abs(ref).max((1, 2))
    assert np.all(err < np.maximum(1e-9, 1e3 * np.finfo(np.float64).eps * kappa)), err.max()


@pytest.mark.parametrize("size", [5, 10, 20])     # factored route, and the two-sided one above FACTORED_MAX
def test_shifted_solve_is_tikhonov_on_the_data_spectrum(x64, rng, size):
    """``S_0 + sI`` with ``s`` below ``rcond · λ_max``: the ridge resolves every direction, so the
    solve is ``(S_0 + sI)⁻¹ R`` (the cut-off on ``S`` itself dropped the small ones), and the
    rank is the data's by ``rcond``, as :func:`weighted_lstsq` reports them."""
    S0 = _spread_grams(rng, 30, size)
    S0[::3, 0, :] = S0[::3, :, 0] = 0.0                # padding slots: no ridge there
    top = np.linalg.eigvalsh(S0).max(-1)
    s = 1e-12 * top                                    # above one ulp, below rcond · λ_max
    valid = np.ones((30, size))
    valid[::3, 0] = 0.0
    S = S0 + s[:, None, None] * np.einsum("bi,ij->bij", valid, np.eye(size))
    R = rng.standard_normal((30, size, 2)) * valid[..., None]
    rcond = 1e-9
    ref = np.linalg.pinv(S, rcond=1e-15, hermitian=True) @ R     # padding's exact 0 is the only cut
    eig0 = np.linalg.eigvalsh(S0)
    ref_rank = np.sum(eig0 > rcond * eig0.max(-1, keepdims=True), -1)
    X, rank, resolved = pinv_psd_solve_minor(jnp.moveaxis(jnp.asarray(S), 0, -1),
                                             jnp.moveaxis(jnp.asarray(R), 0, -1), rcond, shift=jnp.asarray(s))
    X = np.moveaxis(np.asarray(X), -1, 0)
    kappa = np.array([e.max() / e[e > 0].min() for e in np.linalg.eigvalsh(S)])
    err = np.abs(X - ref).max((1, 2)) / np.abs(ref).max((1, 2))
    assert np.all(err < np.maximum(1e-9, 1e3 * np.finfo(np.float64).eps * kappa)), err.max()
    np.testing.assert_array_equal(rank, ref_rank)
    assert np.any(ref_rank < valid.sum(1))             # the data do have directions under rcond
    cut, _, _ = pinv_psd_solve_minor(jnp.moveaxis(jnp.asarray(S), 0, -1), jnp.moveaxis(jnp.asarray(R), 0, -1), rcond)
    assert np.abs(np.moveaxis(np.asarray(cut), -1, 0) - ref).max() > 1e-3 * np.abs(ref).max()  # the old rule
    np.testing.assert_array_equal(resolved, np.sum(np.linalg.eigvalsh(S) > size * np.finfo(np.float64).eps
                                                   * np.linalg.eigvalsh(S).max(-1, keepdims=True), -1))


def test_jacobi_rejects_non_square():
    with pytest.raises(ShapeError, match=r"\(\.\.\., C, C\)"):
        jacobi_eigh(np.zeros((3, 4)))
    with pytest.raises(ShapeError, match=r"\(C, C, \.\.\.\)"):
        jacobi_eigh_minor(jnp.zeros((3, 4, 2)))


# --- the exact (ridge = 0) sliding-window route -------------------------------------------------

@pytest.mark.parametrize("n_t", [3, 5, 10, pytest.param(35, marks=pytest.mark.slow)])   # 35 > rank 29
def test_exact_route_matches_numpy_pinv_per_window(x64, rng, n_t):
    X, U = _rank_deficient_trajectory(rng)
    rcond = default_rcond(np.float64, FEATURES)
    ref, ref_rank, kappa = _numpy_windows(X, U, n_t, rcond)
    res = kernel_online_fit(_dictionary(), jnp.asarray(X), jnp.asarray(U), n_t, capacity=n_t, ridge=0.0)
    _assert_close(res.predictions, ref, kappa)
    has = np.isfinite(ref[:, 0])
    np.testing.assert_array_equal(np.asarray(res.rank)[has], ref_rank[has])
    assert ref_rank[has].min() < min(n_t, FEATURES)          # the data do have rank-deficient windows
    if n_t > FEATURES:
        assert ref_rank[has].max() <= FEATURES


def test_online_predictions_exact_kernel_route(x64, rng):
    X, U = _rank_deficient_trajectory(rng)
    P = kj.online_predictions(_dictionary(), X, U, [3, 5, 10], method="kernel", ridge=0.0)
    rcond = default_rcond(np.float64, FEATURES)
    for k, n_t in enumerate((3, 5, 10)):
        ref, _, kappa = _numpy_windows(X, U, n_t, rcond)
        _assert_close(P[k], ref, kappa)
    tight = kj.online_predictions(_dictionary(), X, U, 5, method="kernel", rcond=1e-3)
    ref, _, kappa = _numpy_windows(X, U, 5, 1e-3)
    assert kappa.max() <= 1e3
    _assert_close(tight, ref, kappa)
    assert np.nanmax(np.abs(tight - P[1])) > 1e-6            # rcond reaches the route


@pytest.mark.parametrize("ridge", [0.0, 1e-4])
def test_answer_does_not_depend_on_capacity(x64, rng, ridge):
    X, U = _rank_deficient_trajectory(rng)
    fits = [kernel_online_fit(_dictionary(), jnp.asarray(X), jnp.asarray(U), 3, capacity=c, ridge=ridge)
            for c in (3, 6, 20)]              # N_T, 2 N_T, and above FACTORED_MAX (two-sided Jacobi)
    kappa = _numpy_windows(X, U, 3, default_rcond(np.float64, FEATURES))[2] if ridge == 0 else np.ones(len(X))
    for other in fits[1:]:
        _assert_close(other.predictions, np.asarray(fits[0].predictions), kappa)
        np.testing.assert_array_equal(other.rank, fits[0].rank)


def test_float32_agrees_with_float64_on_normalised_gripper_data(x64, rng):
    X, U = synthetic_gripper_trajectory(rng, 120, noise_mm=0.05, hold=2)
    rcond = default_rcond(np.float32, FEATURES)
    P64 = np.asarray(kj.online_predictions(_dictionary(), X, U, [3, 5, 10], method="kernel", rcond=rcond))
    P32 = np.asarray(kj.online_predictions(_dictionary(), X.astype(np.float32), U.astype(np.float32), [3, 5, 10],
                                           method="kernel"))
    assert P32.dtype == np.float32
    assert np.array_equal(np.isnan(P32), np.isnan(P64))
    err = np.abs(P32 - P64)
    assert np.nanmax(err) < F32_VS_F64[0] and np.sqrt(np.nanmean(err ** 2)) < F32_VS_F64[1]


def _custom_calls(hlo_text):
    """Targets of every custom call in compiled HLO text (LAPACK kernels appear as these)."""
    return [t.lower() for t in re.findall(r'custom_call_target="([^"]*)"', hlo_text)]


def test_exact_route_has_no_lapack_call(x64, rng):
    X, U = (jnp.asarray(a) for a in _rank_deficient_trajectory(rng))
    d = _dictionary()
    n_ts = jnp.array([3, 5], jnp.int32)
    hlo = _kernel_call.lower(d, None, X[None], U[None], n_ts, None, capacity=5, ridge=0.0,
                             solver="jacobi").compile().as_text()      # what online_predictions runs
    assert _custom_calls(hlo) == []
    est = kj.edmd_estimator(d, solver="dual")
    p0 = est.init(sliding_window(pair_arrays(X, U, 5), 0, 5, 5))
    dual = _online_jit.lower(est.fit, est.predict, X, U, n_ts, p0, 5, "vmap").compile().as_text()
    assert any("lapack" in target for target in _custom_calls(dual))   # the check sees LAPACK where it is


def test_auto_route_takes_the_kernel_route_only_up_to_its_capacity_limit(x64, rng, monkeypatch):
    """Above AUTO_KERNEL_MAX the per-window LAPACK route is faster (capacity-200 windows: 128 s vs 19 ms)."""
    kernel_capacities = []
    real = loop_module._kernel_call

    def spy(*args, **kwargs):
        kernel_capacities.append(kwargs["capacity"])
        return real(*args, **kwargs)

    monkeypatch.setattr(loop_module, "_kernel_call", spy)
    X, U = _rank_deficient_trajectory(rng)
    for ridge, solver in ((0.0, "jacobi"), (1e-4, "cholesky")):
        top = loop_module.AUTO_KERNEL_MAX[solver]
        for capacity in (top + 1, top):
            P = kj.online_predictions(_dictionary(), X, U, 3, capacity=capacity, ridge=ridge)
            ref = kj.online_predictions(_dictionary(), X, U, 3, capacity=3, ridge=ridge, method="vmap")
            np.testing.assert_allclose(P, ref, rtol=1e-6, atol=1e-6 * np.nanmax(np.abs(ref)), equal_nan=True)
    assert kernel_capacities == [loop_module.AUTO_KERNEL_MAX["jacobi"], loop_module.AUTO_KERNEL_MAX["cholesky"]]


# --- the ridge (Cholesky) route and bounded compile ------------------------------------------

def test_ridge_routes_agree_with_weighted_lstsq_cholesky(x64, rng, monkeypatch):
    X, U = _rank_deficient_trajectory(rng)
    C = kernel_module.UNROLL_MAX                              # the largest unrolled capacity
    ref = kj.online_predictions(_dictionary(), X, U, [3, C], ridge=1e-4, solver="cholesky", method="vmap")
    x, u = jnp.asarray(X), jnp.asarray(U)
    unrolled = [kernel_online_predictions(_dictionary(), x, u, n, capacity=C, ridge=1e-4) for n in (3, C)]
    jacobi = [kernel_online_predictions(_dictionary(), x, u, n, capacity=C, ridge=1e-4, solver="jacobi")
              for n in (3, C)]
    monkeypatch.setattr(kernel_module, "UNROLL_MAX", 0)
    looped = [kernel_online_predictions(_dictionary(), x, u, n, capacity=C, ridge=1e-4) for n in (3, C)]
    for k in range(2):
        for P in (unrolled[k], looped[k], jacobi[k]):
            np.testing.assert_allclose(P, ref[k], rtol=1e-8, atol=1e-8, equal_nan=True)


def _hlo_size(capacity, solver):
    X, U = synthetic_gripper_trajectory(np.random.default_rng(0), 2 * capacity, noise_mm=0.05)
    d = _dictionary()
    f = jax.jit(lambda x, u: kernel_online_predictions(d, x, u, capacity, capacity=capacity,
                                                       ridge=1e-4, solver=solver))
    return len(f.lower(jnp.asarray(X, jnp.float32), jnp.asarray(U, jnp.float32)).as_text()), f, X, U


@pytest.mark.parametrize("solver", ["cholesky", "jacobi"])
def test_compiled_size_does_not_grow_with_capacity(solver):
    small, _, _, _ = _hlo_size(20, solver)
    large, f, X, U = _hlo_size(100, solver)
    assert large < 1.2 * small, (small, large)
    if solver == "cholesky":     # a compile at N_T = 100 happens, and it runs
        P = np.asarray(f(jnp.asarray(X, jnp.float32), jnp.asarray(U, jnp.float32)))
        assert np.all(np.isfinite(P[101:])) and np.all(np.isnan(P[:101]))


def test_kernel_route_rejects_what_it_cannot_do(trajectory):
    X, U = trajectory
    d = _dictionary()
    with pytest.raises(ValueError, match="ridge >= 0"):
        kj.online_predictions(d, X, U, 3, method="kernel", ridge=-1.0)
    with pytest.raises(ConfigError, match="solver"):
        kj.online_predictions(d, X, U, 3, method="kernel", solver="cholesky")
    with pytest.raises(ConfigError, match="solver"):
        kj.online_predictions(d, X, U, 3, method="kernel", solver="primal")
    with pytest.raises(ConfigError, match="needs ridge > 0"):
        kernel_online_predictions(d, X, U, 3, capacity=3, ridge=0.0, solver="cholesky")
    with pytest.raises(ValueError, match="method must be one of"):
        kj.online_predictions(d, X, U, 3, method="magic")


FASTER_SLICE = __import__("pathlib").Path(__file__).resolve().parents[1] / "data" / "faster_slice.csv"


def _faster_float32():
    """The real FASTER log's slice (128 Hz: consecutive samples nearly collinear), float32."""
    A = np.genfromtxt(FASTER_SLICE, delimiter=",", skip_header=1)
    X, U = A[:, [3, 4]].astype(np.float32), A[:-1, [2]].astype(np.float32)
    pad = lambda lo, hi: (lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))  # noqa: E731
    d = kj.acd_dictionary(("R", "R"), order=2, input_dim=1).with_bounds(pad(X.min(0), X.max(0)),
                                                                         pad(U.min(0), U.max(0)))
    return d, X, U


def test_a_ridge_below_float32_resolution_never_gives_nan_and_warns_on_real_data():
    """FASTER at N_T = 20, ridge 1e-8 in float32: the window Gram plus M λ I is singular at this
    precision. The Cholesky once returned NaN for most windows; now it drops the unresolved
    samples (finite), says so, and ``method="auto"`` recomputes on the LAPACK route."""
    d, X, U = _faster_float32()
    with pytest.warns(RankWarning, match=r"ridge=1e-08 is below what float32 resolves in \d+ of"):
        P_kernel = np.asarray(kj.online_predictions(d, X, U, window=20, ridge=1e-8, method="kernel"))
    assert np.isfinite(P_kernel[21:]).all()
    with pytest.warns(RankWarning, match="recomputed on the per-window LAPACK route"):
        P_auto = np.asarray(kj.online_predictions(d, X, U, window=20, ridge=1e-8))
    P_vmap = np.asarray(kj.online_predictions(d, X, U, window=20, ridge=1e-8, method="vmap"))
    np.testing.assert_array_equal(P_auto, P_vmap)
    # a ridge the precision resolves: no warning, and the kernel route is taken (same fits)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error", RankWarning)
        P = np.asarray(kj.online_predictions(d, X, U, window=10, ridge=1e-5))
    ref = np.asarray(kj.online_predictions(d, X, U, window=10, ridge=1e-5, method="vmap"))
    np.testing.assert_allclose(P[11:], ref[11:], rtol=0, atol=1e-3 * np.abs(ref[11:]).max())


def test_dual_solver_with_a_ridge_takes_the_per_window_route_on_real_data():
    """FASTER, float32, ``N_T = 10``, ridge 1e-6, ``solver="dual"``: the kernel route's
    ``k·(S + MλI)⁻¹R`` carries the rounding of ``k`` and ``S`` at the regularised Gram's
    condition (it gave 2.16e-4 mm² on d on rows 1000-3000 against the per-window route's
    1.01e-4; float64 9.97e-5), so ``method="auto"`` takes the per-window route, and the kernel
    route, asked for, says its Gram does not resolve the windows."""
    d, X, U = _faster_float32()
    P_auto = np.asarray(kj.online_predictions(d, X, U, window=10, ridge=1e-6, solver="dual"))
    P_vmap = np.asarray(kj.online_predictions(d, X, U, window=10, ridge=1e-6, solver="dual", method="vmap"))
    np.testing.assert_array_equal(P_auto, P_vmap)
    with pytest.warns(RankWarning, match="regularised window Gram does not resolve"):
        kj.online_predictions(d, X, U, window=10, ridge=1e-6, solver="dual", method="kernel")
