"""The MPC's cost on model uncertainty: the window fit's leverage, against float64 NumPy oracles."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from koopjax.control.mpc import shooting_mpc
from koopjax.control.uncertainty import leverage, leverage_uncertainty, window_leverage
from koopjax.errors import ConfigError
from koopjax.estimators.base import make_window

N, M, H = 3, 2, 3
U_MIN, U_MAX = 0.20, 0.35


def _gripper_dictionary():
    from koopjax.config import load_config
    from koopjax.control.factory import gripper_model_dictionary

    return gripper_model_dictionary(load_config("grasp"))


def _tips(rng, k):
    return np.tile([0.0, 60.0, -100.0], 3) + rng.normal(scale=3.0, size=(k, 9))


def test_window_leverage_matches_a_float64_numpy_solve_and_ignores_masked_pairs(x64):
    d = _gripper_dictionary()
    rng = np.random.default_rng(0)
    X, Xn = _tips(rng, 6), _tips(rng, 6)
    U = rng.uniform(U_MIN, U_MAX, size=(6, 2))
    w = np.array([1.0, 1.0, 0.0, 1.0, 0.5, 1.0])
    X[2] = np.nan  # a masked pair (an occluded marker): the buffer stores it with weight 0
    window = make_window(X, U, Xn, weights=w)
    aux = window_leverage(d, window, ridge=0.7, n_t=6)
    keep = w > 0
    Psi = np.asarray(jax.vmap(d.lift)(jnp.asarray(X[keep]), jnp.asarray(U[keep])))
    A = (Psi * w[keep, None]).T @ Psi + 0.7 * 6 * np.eye(d.dim)
    x, u = _tips(rng, 1)[0], np.array([0.31, 0.24])
    psi = np.asarray(d.lift(jnp.asarray(x), jnp.asarray(u)))
    np.testing.assert_allclose(float(leverage(aux, jnp.asarray(x), jnp.asarray(u))),
                               psi @ np.linalg.solve(A, psi), rtol=1e-9)
    # Along a pair of the window the leverage is below the prior's |psi|^2 / (lam N_T).
    psi0 = np.asarray(d.lift(jnp.asarray(X[0]), jnp.asarray(U[0])))
    assert float(leverage(aux, jnp.asarray(X[0]), jnp.asarray(U[0]))) < 0.5 * (psi0 @ psi0) / (0.7 * 6)


def _predict(p, x, u):
    A, B = p
    return A @ x + B @ u


def _features(x, u):
    return jnp.concatenate([x, u, jnp.ones((1,), x.dtype)])


def _h(S, x, u):
    """A quadratic-form uncertainty ``[x; u; 1]ᵀ S [x; u; 1]`` (aux = S)."""
    f = _features(x, u)
    return f @ S @ f


def test_mpc_cost_adds_the_weighted_uncertainty_along_the_nominal_rollout(x64):
    rng = np.random.default_rng(1)
    A, B = 0.7 * np.eye(N), 30.0 * rng.normal(size=(N, M))
    R = rng.normal(size=(N + M + 1, N + M + 1))
    S = R @ R.T
    x0, ref, u_prev = rng.normal(size=N), rng.normal(size=(H, N)), np.array([0.25, 0.3])
    U = rng.uniform(U_MIN, U_MAX, size=(H, M))
    kw = dict(horizon=H, input_dim=M, u_min=U_MIN, u_max=U_MAX, rate_weight=0.2)
    plain = shooting_mpc(_predict, **kw)
    mpc = shooting_mpc(_predict, uncertainty=_h, uncertainty_weight=0.3, **kw)
    p = (jnp.asarray(A), jnp.asarray(B))
    args = (jnp.asarray(U), jnp.asarray(x0), jnp.asarray(ref), jnp.asarray(u_prev))
    x, extra = x0, 0.0
    for i in range(H):  # float64 NumPy transcription of the added term
        f = np.concatenate([x, U[i], [1.0]])
        extra += f @ S @ f
        x = A @ x + B @ U[i]
    np.testing.assert_allclose(float(mpc.cost(p, *args, aux=jnp.asarray(S))),
                               float(plain.cost(p, *args)) + 0.3 * extra, rtol=1e-12)
    assert mpc.uncertain and not plain.uncertain
    with pytest.raises(ValueError, match="aux"):
        mpc.solve(p, args[1], args[2], args[3], args[0])
    # At weight 0 the term is there but adds nothing: the plan is the plain MPC's.
    zero = shooting_mpc(_predict, uncertainty=_h, uncertainty_weight=0.0, **kw)
    np.testing.assert_array_equal(np.asarray(zero.solve(p, args[1], args[2], args[3], args[0], jnp.asarray(S)).U),
                                  np.asarray(plain.solve(p, args[1], args[2], args[3], args[0]).U))


def test_a_heavier_uncertainty_weight_keeps_the_plan_where_the_window_has_evidence(x64):
    """A window that only saw duty 0.22: the more uncertainty costs, the closer the plan stays to it."""
    rng = np.random.default_rng(2)
    A, B = np.zeros((N, N)), 40.0 * np.ones((N, M))  # no memory: the top of the box is best
    p = (jnp.asarray(A), jnp.asarray(B))
    Phi = np.stack([np.asarray(_features(jnp.asarray(rng.normal(scale=0.1, size=N)), jnp.full((M,), 0.22)))
                    for _ in range(5)])
    S = jnp.asarray(np.linalg.inv(Phi.T @ Phi + 0.05 * np.eye(N + M + 1)))
    x0, ref = jnp.zeros(N), jnp.full((H, N), 30.0)  # the reference wants the top of the box
    plans, levers = [], []
    for w in (0.0, 0.01, 1.0):
        mpc = shooting_mpc(_predict, horizon=H, input_dim=M, u_min=U_MIN, u_max=U_MAX, iterations=200,
                           state_weights=1e-3, uncertainty=_h, uncertainty_weight=w)
        sol = mpc.solve(p, x0, ref, jnp.full((M,), 0.22), jnp.full((H, M), 0.275), S)
        plans.append(float(jnp.mean(sol.U)))
        levers.append(float(sum(_h(S, sol.X[i], sol.U[i]) for i in range(H))))
    assert plans[0] > 0.34 and plans[0] > plans[1] > plans[2], plans
    assert levers[0] > levers[1] > levers[2], levers


def test_the_adaptive_controller_takes_the_uncertainty_weight_and_compiles_once(make_offline_params):
    from koopjax.config import load_config
    from koopjax.control.factory import controller_from_config

    c = load_config("grasp")
    c.adaptive.mpc.uncertainty_weight = 1.0
    c.adaptive.mpc.iterations = 5
    ctrl = controller_from_config(c, "adaptive_acd_edmd", np.full((30, 9), -90.0), initial_params=make_offline_params())
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(3)
    for _ in range(8):
        s, u, info = step(s, jnp.asarray(_tips(rng, 1)[0], jnp.float32))
        assert np.all(np.isfinite(np.asarray(u))) and np.all((np.asarray(u) >= U_MIN) & (np.asarray(u) <= U_MAX))
    assert not bool(info.initial_phase) and np.isfinite(float(info.cost))
    assert step._cache_size() == 1


@pytest.mark.parametrize("method, changes", [
    ("online_sindy", {}),
    ("online_acd_edmd", {"edmd.ridge": 0.0}),
    ("adaptive_acd_edmd", {"adaptive.estimator": "gated"}),
])
def test_the_uncertainty_weight_on_a_model_that_is_not_a_ridge_window_fit_is_a_config_error(method, changes):
    from koopjax.config import load_config
    from koopjax.control.factory import _model_uncertainty, mpc_block

    c = load_config("grasp")
    for key, value in changes.items():
        block, name = key.split(".")
        c[block][name] = value
    where = "adaptive.mpc" if method == "adaptive_acd_edmd" else "mpc"
    c.mpc.uncertainty_weight = 1.0
    c.adaptive.mpc.uncertainty_weight = 1.0
    with pytest.raises(ConfigError, match=f"{where}.uncertainty_weight"):
        _model_uncertainty(c, method, mpc_block(c, method), where)
    c.mpc.uncertainty_weight = -1.0
    with pytest.raises(ConfigError, match=">= 0"):
        _model_uncertainty(c, "online_acd_edmd", c.mpc, "mpc")


def test_leverage_uncertainty_refuses_a_non_positive_ridge():
    with pytest.raises(ValueError, match="ridge"):
        leverage_uncertainty(0.0, 5)
    with pytest.raises(ValueError, match="n_t"):
        leverage_uncertainty(1.0, 0)
