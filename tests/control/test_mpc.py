"""Shooting MPC against independent oracles: SciPy optimum, NumPy cost, finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from koopjax.control.mpc import shift_plan, shooting_mpc

N, M, H = 3, 2, 3
U_MIN, U_MAX = 0.20, 0.35
WEIGHTS = dict(state_weights=np.array([1.0, 0.5, 2.0]), terminal_weight=2.0, effort_weight=0.1,
               effort_reference=0.2, rate_weight=0.5)
COST_RTOL = 0.01  # the acceptance: within 1 % of a reference optimum


def _predict(p, x, u):
    """A mildly nonlinear plant with mm-scale states and duty-scale inputs."""
    A, B, c = p
    return A @ x + B @ u + 0.5 * jnp.tanh(x / 5.0) + c


def _predict_np(p, x, u):
    A, B, c = p
    return A @ x + B @ u + 0.5 * np.tanh(x / 5.0) + c


def _cost_np(p, U, x0, ref, u_prev):
    """Float64 NumPy transcription of the documented objective (independent of the JAX code)."""
    q = WEIGHTS["state_weights"]
    span = U_MAX - U_MIN
    V = (U - U_MIN) / span
    v_prev = (u_prev - U_MIN) / span
    x, J = x0, 0.0
    for i in range(H):
        x = _predict_np(p, x, U[i])
        w = WEIGHTS["terminal_weight"] if i == H - 1 else 1.0
        J += w * np.sum(q * (x - ref[i]) ** 2)
        J += WEIGHTS["effort_weight"] * np.sum((V[i] - WEIGHTS["effort_reference"]) ** 2)
        J += WEIGHTS["rate_weight"] * np.sum((V[i] - (v_prev if i == 0 else V[i - 1])) ** 2)
    return J


def _random_problem(rng):
    A = 0.6 * np.eye(N) + 0.2 * rng.normal(size=(N, N))
    B = 40.0 * rng.normal(size=(N, M))  # mm per unit duty: 0.15 of duty moves a tip ~6 mm
    c = rng.normal(size=N)
    x0 = 3.0 * rng.normal(size=N)
    ref = 4.0 * rng.normal(size=(H, N))  # generally not reachable: the optimum has J* > 0
    u_prev = rng.uniform(U_MIN, U_MAX, size=M)
    return (A, B, c), x0, ref, u_prev


def _scipy_optimum(p, x0, ref, u_prev, rng, starts=6):
    best = np.inf
    f = lambda z: _cost_np(p, z.reshape(H, M), x0, ref, u_prev)
    for _ in range(starts):
        z0 = rng.uniform(U_MIN, U_MAX, size=H * M)
        res = scipy.optimize.minimize(f, z0, method="L-BFGS-B", bounds=[(U_MIN, U_MAX)] * (H * M),
                                      options=dict(maxiter=2000, ftol=1e-14, gtol=1e-10, eps=1e-9))
        best = min(best, res.fun)
    return best


def _stack(problems):
    ps, x0s, refs, ups = zip(*problems)
    P = tuple(jnp.asarray(np.stack(a)) for a in zip(*ps))
    return P, jnp.asarray(np.stack(x0s)), jnp.asarray(np.stack(refs)), jnp.asarray(np.stack(ups))


def _mpc(iterations=40):
    return shooting_mpc(_predict, horizon=H, input_dim=M, u_min=U_MIN, u_max=U_MAX,
                        iterations=iterations, **WEIGHTS)


def test_cost_matches_numpy_transcription(x64):
    rng = np.random.default_rng(1)
    mpc = _mpc()
    for _ in range(3):
        p, x0, ref, u_prev = _random_problem(rng)
        U = rng.uniform(U_MIN, U_MAX, size=(H, M))
        got = float(mpc.cost(tuple(map(jnp.asarray, p)), jnp.asarray(U), jnp.asarray(x0), jnp.asarray(ref),
                             jnp.asarray(u_prev)))
        np.testing.assert_allclose(got, _cost_np(p, U, x0, ref, u_prev), rtol=1e-12)


def test_solution_within_one_percent_of_scipy_optimum(x64):
    rng = np.random.default_rng(2)
    problems = [_random_problem(rng) for _ in range(12)]
    P, X0, R, UP = _stack(problems)
    mpc = _mpc()
    U_init = jnp.full((len(problems), H, M), 0.5 * (U_MIN + U_MAX))
    sols = jax.jit(jax.vmap(mpc.solve))(P, X0, R, UP, U_init)
    for k, (p, x0, ref, u_prev) in enumerate(problems):
        J_ref = _scipy_optimum(p, x0, ref, u_prev, rng)
        U = np.asarray(sols.U[k])
        J = _cost_np(p, U, x0, ref, u_prev)
        assert np.all(U >= U_MIN - 1e-12) and np.all(U <= U_MAX + 1e-12)
        assert J <= J_ref * (1 + COST_RTOL), (k, J, J_ref)
        np.testing.assert_allclose(float(sols.cost[k]), J, rtol=1e-10)


def test_vmap_matches_loop_and_jit_matches_eager(x64):
    rng = np.random.default_rng(3)
    problems = [_random_problem(rng) for _ in range(2)]
    P, X0, R, UP = _stack(problems)
    mpc = _mpc(iterations=8)
    U_init = jnp.asarray(rng.uniform(U_MIN, U_MAX, size=(2, H, M)))
    batched = jax.jit(jax.vmap(mpc.solve))(P, X0, R, UP, U_init)
    for k in range(2):
        pk = tuple(a[k] for a in P)
        eager = mpc.solve(pk, X0[k], R[k], UP[k], U_init[k])  # no jit, no vmap
        np.testing.assert_allclose(batched.U[k], eager.U, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(batched.cost_trace[k], eager.cost_trace, rtol=1e-9)


def test_cost_trace_is_monotone_and_starts_at_initial_cost(x64):
    rng = np.random.default_rng(4)
    p, x0, ref, u_prev = _random_problem(rng)
    p = tuple(map(jnp.asarray, p))
    mpc = _mpc()
    U0 = jnp.asarray(rng.uniform(U_MIN, U_MAX, size=(H, M)))
    sol = mpc.solve(p, jnp.asarray(x0), jnp.asarray(ref), jnp.asarray(u_prev), U0)
    trace = np.asarray(sol.cost_trace)
    assert trace.shape == (41,)
    np.testing.assert_allclose(trace[0], _cost_np(p, np.asarray(U0), x0, ref, u_prev), rtol=1e-12)
    assert np.all(np.diff(trace) <= 0)
    assert trace[-1] < trace[0]


def _iterations_to(trace, target):
    hits = np.nonzero(np.asarray(trace) <= target)[0]
    return int(hits[0]) if hits.size else len(trace)


def test_warm_start_needs_fewer_iterations(x64):
    """Receding horizon: the shifted previous plan reaches 1 % of the optimum sooner than mid-box."""
    rng = np.random.default_rng(5)
    mpc = _mpc()
    solve = jax.jit(mpc.solve)
    warm_its, cold_its = [], []
    for _ in range(6):
        p, x0, ref, u_prev = _random_problem(rng)
        # A slowly varying reference, as in a grasp: the next problem's targets overlap this one's.
        ref_long = np.cumsum(0.5 * rng.normal(size=(H + 1, N)), axis=0) + ref[0]
        pj = tuple(map(jnp.asarray, p))
        first = solve(pj, jnp.asarray(x0), jnp.asarray(ref_long[:H]), jnp.asarray(u_prev),
                      jnp.full((H, M), 0.275))
        x1 = _predict_np(p, x0, np.asarray(first.U[0]))
        args = (pj, jnp.asarray(x1), jnp.asarray(ref_long[1:]), first.U[0])
        J_star = _scipy_optimum(p, x1, ref_long[1:], np.asarray(first.U[0]), rng, starts=3)
        target = J_star * (1 + COST_RTOL)
        warm = solve(*args, shift_plan(first.U))
        cold = solve(*args, jnp.full((H, M), 0.5 * (U_MIN + U_MAX)))
        warm_its.append(_iterations_to(warm.cost_trace, target))
        cold_its.append(_iterations_to(cold.cost_trace, target))
    print('iterations warm/cold', warm_its, cold_its)
    assert all(w <= c for w, c in zip(warm_its, cold_its)), (warm_its, cold_its)
    assert np.mean(warm_its) < np.mean(cold_its), (warm_its, cold_its)


def test_differentiable_end_to_end(x64):
    """d J(U*(r), r) / d r through the fixed-iteration solver equals central differences."""
    rng = np.random.default_rng(6)
    p, x0, _, u_prev = _random_problem(rng)
    p = tuple(map(jnp.asarray, p))
    mpc = _mpc(iterations=20)
    # A reachable-ish reference keeps the optimum inside the box (no active clip: smooth).
    U_mid = jnp.full((H, M), 0.27)
    ref = np.asarray(mpc.rollout(p, jnp.asarray(x0), U_mid)[1:]) + 0.1

    def f(r):
        return mpc.solve(p, jnp.asarray(x0), r, jnp.asarray(u_prev), U_mid).cost

    f = jax.jit(f)
    g = np.asarray(jax.jit(jax.grad(f))(jnp.asarray(ref)))
    eps = 1e-6
    fd = np.zeros_like(ref)
    for idx in np.ndindex(ref.shape):
        e = np.zeros_like(ref)
        e[idx] = eps
        fd[idx] = (float(f(jnp.asarray(ref + e))) - float(f(jnp.asarray(ref - e)))) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6)


def test_nonfinite_model_keeps_plan_in_box_and_flags():
    def bad_predict(p, x, u):
        return x * jnp.nan

    mpc = shooting_mpc(bad_predict, horizon=H, input_dim=M, iterations=5)
    sol = jax.jit(mpc.solve)(None, jnp.ones(N), jnp.zeros((H, N)), jnp.full((M,), 0.3), jnp.full((H, M), jnp.nan))
    assert not bool(sol.finite)
    U = np.asarray(sol.U)
    assert np.all(np.isfinite(U)) and np.all(U >= U_MIN) and np.all(U <= U_MAX)


def test_configurable_box_is_respected(x64):
    rng = np.random.default_rng(7)
    p, x0, ref, u_prev = _random_problem(rng)
    lo, hi = np.array([0.1, 0.25]), np.array([0.5, 0.30])
    mpc = shooting_mpc(_predict, horizon=H, input_dim=M, u_min=lo, u_max=hi, iterations=30)
    sol = mpc.solve(tuple(map(jnp.asarray, p)), jnp.asarray(x0), jnp.asarray(100.0 * ref),
                    jnp.asarray(u_prev), jnp.full((H, M), 0.9))
    U = np.asarray(sol.U)
    assert np.all(U >= lo - 1e-12) and np.all(U <= hi + 1e-12)
    # A far reference drives some input to a bound: the projection is active.
    assert np.any(np.isclose(U, lo) | np.isclose(U, hi))


def test_one_trace_per_shape():
    traces = []
    mpc = shooting_mpc(_predict, horizon=H, input_dim=M, iterations=5)

    @jax.jit
    def solve(p, x0, ref, u_prev, U0):
        traces.append(x0.shape)
        return mpc.solve(p, x0, ref, u_prev, U0)

    rng = np.random.default_rng(8)
    for _ in range(3):
        p, x0, ref, u_prev = _random_problem(rng)
        p = tuple(jnp.asarray(a, jnp.float32) for a in p)
        solve(p, jnp.asarray(x0, jnp.float32), jnp.asarray(ref, jnp.float32),
              jnp.asarray(u_prev, jnp.float32), jnp.full((H, M), 0.3, jnp.float32)).U.block_until_ready()
    assert len(traces) == 1


def test_rejects_bad_hyperparameters():
    with pytest.raises(ValueError, match="horizon"):
        shooting_mpc(_predict, horizon=0, input_dim=M)
    with pytest.raises(ValueError, match="u_max > u_min"):
        shooting_mpc(_predict, horizon=H, input_dim=M, u_min=0.3, u_max=0.2)
