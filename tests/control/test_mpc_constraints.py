"""The MPC's trust region and rate limit: constraints hold, a SciPy optimum, off = old solver."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from koopjax.control.controller import online_mpc_controller, run_closed_loop
from koopjax.control.mpc import shooting_mpc
from tests.control.test_mpc import H, M, U_MAX, U_MIN, WEIGHTS, _cost_np, _predict, _random_problem, _stack

SPAN = U_MAX - U_MIN
CONSTRAINT_ATOL = 1e-12  # float64: the projection is exact up to rounding
CONSTRAINED_COST_RTOL = 0.02  # the projection is a clip sequence, not the Euclidean projection


def _mpc(**kw):
    return shooting_mpc(_predict, horizon=H, input_dim=M, u_min=U_MIN, u_max=U_MAX, iterations=60, **WEIGHTS, **kw)


def _problems(seed, count):
    rng = np.random.default_rng(seed)
    problems = [_random_problem(rng) for _ in range(count)]
    U_init = rng.uniform(U_MIN, U_MAX, size=(count, H, M))
    return rng, problems, U_init


def _v(U):
    return (np.asarray(U) - U_MIN) / SPAN


@pytest.mark.parametrize("radius", [0.05, 0.2])
def test_trust_region_keeps_the_plan_within_its_radius(x64, radius):
    _, problems, U_init = _problems(11, 8)
    sols = jax.jit(jax.vmap(_mpc(trust_radius=radius).solve))(*_stack(problems), jnp.asarray(U_init))
    V, V0 = _v(sols.U), _v(U_init)
    assert np.all(np.abs(V - V0) <= radius + CONSTRAINT_ATOL)
    assert np.all(V >= -CONSTRAINT_ATOL) and np.all(V <= 1 + CONSTRAINT_ATOL)
    # The region binds on these problems (unconstrained plans move further than 0.05).
    free = jax.jit(jax.vmap(_mpc().solve))(*_stack(problems), jnp.asarray(U_init))
    assert np.max(np.abs(_v(free.U) - V0)) > radius + 0.01


@pytest.mark.parametrize("limit", [0.05, 0.3])
def test_rate_limit_holds_from_the_last_input_along_the_plan(x64, limit):
    _, problems, U_init = _problems(12, 8)
    P, X0, R, UP = _stack(problems)
    sols = jax.jit(jax.vmap(_mpc(rate_limit=limit).solve))(P, X0, R, UP, jnp.asarray(U_init))
    V = _v(sols.U)
    V_before = np.concatenate([_v(UP)[:, None], V[:, :-1]], axis=1)
    assert np.all(np.abs(V - V_before) <= limit + CONSTRAINT_ATOL)
    assert np.all(V >= -CONSTRAINT_ATOL) and np.all(V <= 1 + CONSTRAINT_ATOL)
    assert np.all(np.asarray(sols.finite))


def _scipy_constrained_optimum(p, x0, ref, u_prev, U_init, radius, limit, starts=4, seed=0):
    """SLSQP on the documented objective with the box, trust region and rate limit as linear constraints."""
    rng = np.random.default_rng(seed)
    lo = np.maximum(U_MIN, U_init - radius * SPAN).ravel()
    hi = np.minimum(U_MAX, U_init + radius * SPAN).ravel()
    D = np.zeros((H * M, H * M))  # (U_i - U_{i-1}) per input, U_{-1} = u_prev
    for i in range(H):
        for j in range(M):
            D[i * M + j, i * M + j] = 1.0
            if i > 0:
                D[i * M + j, (i - 1) * M + j] = -1.0
    offset = np.concatenate([u_prev, np.zeros((H - 1) * M)])
    d = limit * SPAN
    cons = [{"type": "ineq", "fun": lambda z: d - (D @ z - offset), "jac": lambda z: -D},
            {"type": "ineq", "fun": lambda z: d + (D @ z - offset), "jac": lambda z: D}]
    f = lambda z: _cost_np(p, z.reshape(H, M), x0, ref, u_prev)  # noqa: E731
    best = np.inf
    for k in range(starts):
        z0 = U_init.ravel() if k == 0 else rng.uniform(lo, hi)
        res = scipy.optimize.minimize(f, z0, method="SLSQP", bounds=list(zip(lo, hi)), constraints=cons,
                                      options=dict(maxiter=1000, ftol=1e-12))
        z = res.x
        tol = 2e-6  # duty units: SLSQP ends a few 1e-7 outside its linear constraints
        feasible = np.all(z >= lo - tol) and np.all(z <= hi + tol) and np.all(np.abs(D @ z - offset) <= d + tol)
        if feasible:
            best = min(best, res.fun)
    return best


def test_constrained_solution_near_the_scipy_constrained_optimum(x64):
    radius, limit = 0.3, 0.25
    _, problems, _ = _problems(13, 8)
    # A warm start that itself satisfies the rate limit (as a shifted rate-limited plan does).
    U_init = np.stack([np.full((H, M), u_prev) for (_, _, _, u_prev) in problems])
    P, X0, R, UP = _stack(problems)
    sols = jax.jit(jax.vmap(_mpc(trust_radius=radius, rate_limit=limit).solve))(P, X0, R, UP, jnp.asarray(U_init))
    for k, (p, x0, ref, u_prev) in enumerate(problems):
        J_ref = _scipy_constrained_optimum(p, x0, ref, u_prev, U_init[k], radius, limit, seed=k)
        J = _cost_np(p, np.asarray(sols.U[k]), x0, ref, u_prev)
        assert np.isfinite(J_ref)
        assert J <= J_ref * (1 + CONSTRAINED_COST_RTOL) + 1e-9, (k, J, J_ref)
        V = _v(sols.U[k])
        assert np.all(np.abs(V - _v(U_init[k])) <= radius + CONSTRAINT_ATOL)


def test_vacuous_constraints_reproduce_the_unconstrained_solver_bit_for_bit(x64):
    """Radius and limit 1 (the whole box) change nothing: the default path is the paper's solver."""
    _, problems, U_init = _problems(14, 4)
    args = (*_stack(problems), jnp.asarray(U_init))
    free = jax.jit(jax.vmap(_mpc().solve))(*args)
    loose = jax.jit(jax.vmap(_mpc(trust_radius=1.0, rate_limit=1.0).solve))(*args)
    np.testing.assert_array_equal(np.asarray(free.U), np.asarray(loose.U))
    np.testing.assert_array_equal(np.asarray(free.cost_trace), np.asarray(loose.cost_trace))


def test_defaults_are_off():
    mpc = shooting_mpc(_predict, horizon=H, input_dim=M)
    assert mpc.trust_radius is None and mpc.rate_limit is None


@pytest.mark.parametrize("key", ["trust_radius", "rate_limit"])
@pytest.mark.parametrize("value", [0.0, -0.1, 1.5])
def test_rejects_bad_constraints(key, value):
    with pytest.raises(ValueError, match=key):
        shooting_mpc(_predict, horizon=H, input_dim=M, **{key: value})


# --- in the Alg. 1 loop --------------------------------------------------------------------------

A_PLANT = np.array([[0.7, 0.1, 0.0], [0.0, 0.6, 0.1], [0.05, 0.0, 0.8]])
B_PLANT = np.array([[30.0, 0.0], [10.0, 25.0], [0.0, 15.0]])


def _plant(x, u):
    return jnp.asarray(A_PLANT, x.dtype) @ x + jnp.asarray(B_PLANT, x.dtype) @ u


def _loop_controller(make_linear_estimator, reference, **mpc_kw):
    est = make_linear_estimator(ridge=1e-8)
    mpc = shooting_mpc(est.predict, horizon=H, input_dim=M, u_min=U_MIN, u_max=U_MAX, iterations=40, **mpc_kw)
    return online_mpc_controller(est, mpc, reference, state_dim=3, n_t=6, dtype=jnp.float64)


def test_applied_inputs_respect_the_rate_limit_in_closed_loop(x64, make_linear_estimator):
    limit = 0.1
    x_far = np.linalg.solve(np.eye(3) - A_PLANT, B_PLANT @ np.array([U_MAX, U_MIN]))
    reference = np.tile(x_far, (60, 1))
    ctrl = _loop_controller(make_linear_estimator, reference, rate_limit=limit)
    X, U, infos = jax.jit(run_closed_loop, static_argnums=(0, 1, 4))(
        ctrl, _plant, jax.random.PRNGKey(3), jnp.zeros(3), 30)
    U, initial = np.asarray(U), np.asarray(infos.initial_phase)
    steps = np.abs(np.diff(U, axis=0)) / SPAN
    mpc_steps = ~initial[1:]  # a change into an MPC step, including the first one after the random phase
    assert np.all(steps[mpc_steps] <= limit + 1e-9)
    # It still moves the plant to the target (the limit slows the move, it does not stop it).
    X = np.asarray(X)
    assert np.linalg.norm(X[-1] - x_far) < 0.1 * np.linalg.norm(X[0] - x_far)


def test_trust_region_is_centred_on_the_applied_input_after_the_random_phase(x64, make_linear_estimator):
    radius = 0.05
    reference = np.zeros((40, 3))
    ctrl = _loop_controller(make_linear_estimator, reference, trust_radius=radius)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(5))
    x = jnp.zeros(3)
    for _ in range(8):
        u_before = s.u_last
        s, u, info = step(s, x)
        x = _plant(x, u)
        if not bool(info.initial_phase):
            # The first MPC input moved at most the radius from the last random input it followed.
            assert np.all(np.abs(np.asarray(u - u_before)) <= radius * SPAN + 1e-9)
    assert step._cache_size() == 1
