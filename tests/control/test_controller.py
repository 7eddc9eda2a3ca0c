"""The Alg. 1 controller step: closed loop on a linear plant, bad-input handling, traces."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import koopjax as kj
from koopjax.control.controller import (contact_limited_reference, online_mpc_controller, reference_window,
                                         run_closed_loop)
from koopjax.control.mpc import shooting_mpc
from koopjax.errors import ShapeError
from koopjax.estimators.base import Estimator, make_window

N, M, H = 3, 2, 3
U_MIN, U_MAX = 0.20, 0.35
A = np.array([[0.7, 0.1, 0.0], [0.0, 0.6, 0.1], [0.05, 0.0, 0.8]])
B = np.array([[30.0, 0.0], [10.0, 25.0], [0.0, 15.0]])
C = np.array([-5.0, -8.0, -3.0])


def _plant(x, u):
    return jnp.asarray(A, x.dtype) @ x + jnp.asarray(B, x.dtype) @ u + jnp.asarray(C, x.dtype)


def _steady_state(u):
    return np.linalg.solve(np.eye(N) - A, B @ u + C)


def _controller(make_linear_estimator, reference, dtype=jnp.float64, **kw):
    est = make_linear_estimator(ridge=1e-8)
    mpc = shooting_mpc(est.predict, horizon=H, input_dim=M, u_min=U_MIN, u_max=U_MAX, iterations=40,
                       rate_weight=kw.pop("rate_weight", 0.0))
    return est, online_mpc_controller(est, mpc, reference, state_dim=N, dtype=dtype, **kw)


def test_closed_loop_tracks_reachable_reference(x64, make_linear_estimator):
    u_ss = np.array([0.31, 0.24])
    x_target = _steady_state(u_ss)
    x0 = _steady_state(np.array([U_MIN, U_MIN]))
    steps = 40
    reference = np.tile(x_target, (steps + H + 1, 1))
    _, ctrl = _controller(make_linear_estimator, reference, n_t=8)
    X, U, infos = jax.jit(run_closed_loop, static_argnums=(0, 1, 4))(
        ctrl, _plant, jax.random.PRNGKey(0), jnp.asarray(x0), steps)
    X, U = np.asarray(X), np.asarray(U)
    assert np.all(U >= U_MIN) and np.all(U <= U_MAX)
    assert np.all(np.asarray(infos.initial_phase)[:8]) and not np.any(np.asarray(infos.initial_phase)[8:])
    initial_error = np.linalg.norm(x0 - x_target)
    final_error = np.max(np.linalg.norm(X[-10:] - x_target, axis=1))
    assert final_error < 0.01 * initial_error, (final_error, initial_error)
    # The inputs converge to the unique steady-state input of the target.
    np.testing.assert_allclose(U[-5:], np.tile(u_ss, (5, 1)), atol=2e-3)


def test_initial_phase_is_random_valid_and_reproducible(make_linear_estimator):
    reference = np.zeros((20, N))
    _, ctrl = _controller(make_linear_estimator, reference, dtype=jnp.float32, n_t=5)
    step = jax.jit(ctrl.step)

    def first_inputs(seed):
        s = ctrl.init(jax.random.PRNGKey(seed))
        out = []
        for k in range(5):
            s, u, info = step(s, jnp.full((N,), float(k)))
            assert bool(info.initial_phase)
            out.append(np.asarray(u))
        return np.array(out)

    a, b, c = first_inputs(0), first_inputs(0), first_inputs(1)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all(a >= U_MIN) and np.all(a <= U_MAX)
    assert np.std(a) > 0.01  # spread over the box, not a constant


def test_a_fixed_initial_input_replaces_the_random_phase_then_the_mpc_takes_over(x64, make_linear_estimator):
    u_ss = np.array([0.31, 0.24])
    reference = np.tile(_steady_state(u_ss), (30, 1))
    x0 = _steady_state(np.array([U_MIN, U_MIN]))
    _, ctrl = _controller(make_linear_estimator, reference, n_t=5, initial_steps=3, initial_input=(0.30, 0.25))
    _, U, infos = run_closed_loop(ctrl, _plant, jax.random.PRNGKey(3), jnp.asarray(x0), 25)
    U, phase = np.asarray(U), np.asarray(infos.initial_phase)
    np.testing.assert_array_equal(U[:3], np.tile([0.30, 0.25], (3, 1)))   # every seed alike
    assert np.all(phase[:3]) and not np.any(phase[3:])
    assert not np.allclose(U[3], [0.30, 0.25])                               # the MPC's own input
    np.testing.assert_allclose(U[-3:], np.tile(u_ss, (3, 1)), atol=5e-3)     # and it still converges
    est = make_linear_estimator()
    mpc = shooting_mpc(est.predict, horizon=H, input_dim=M, u_min=U_MIN, u_max=U_MAX)
    with pytest.raises(ValueError, match="initial_input must lie in the input box"):
        online_mpc_controller(est, mpc, reference, state_dim=N, initial_input=0.5)


def test_occluded_observation_holds_input_and_skips_refit(x64, make_linear_estimator):
    reference = np.tile(_steady_state(np.array([0.3, 0.3])), (30, 1))
    _, ctrl = _controller(make_linear_estimator, reference, n_t=5)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(1))
    x = jnp.asarray(_steady_state(np.array([U_MIN, U_MIN])))
    for _ in range(8):
        s, u, info = step(s, x)
        x = _plant(x, u)
    params_before, u_before = s.params, u
    x_occluded = x.at[4 % N].set(jnp.nan)
    s, u, info = step(s, x_occluded)
    assert bool(info.held_input) and bool(info.refit_skipped)
    np.testing.assert_array_equal(np.asarray(u), np.asarray(u_before))
    np.testing.assert_array_equal(np.asarray(s.params), np.asarray(params_before))
    # The pairs touching the occluded sample never enter a fit (weight 0, finite data).
    s, u, info = step(s, _plant(x, u))
    assert not bool(info.held_input) and not bool(info.refit_skipped)
    assert int(info.window_count) == 3  # 5 slots minus the two pairs with the NaN sample at an end
    assert np.all(np.isfinite(np.asarray(s.buffer.X)))


def test_nonfinite_model_gives_safe_input_and_flag():
    def init(window):
        return jnp.zeros(())

    est = Estimator(init, lambda p, w: p, lambda p, x, u: x + jnp.inf * u[0])
    mpc = shooting_mpc(est.predict, horizon=H, input_dim=M, iterations=5)
    ctrl = online_mpc_controller(est, mpc, np.zeros((10, N)), state_dim=N, n_t=2)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    for _ in range(2):
        s, u_prev, info = step(s, jnp.ones(N))
    s, u, info = step(s, jnp.ones(N))
    assert bool(info.nonfinite_model) and not bool(info.initial_phase)
    np.testing.assert_array_equal(np.asarray(u), np.asarray(u_prev))


def test_infeasible_reference_gives_safe_input_and_flag(make_linear_estimator):
    reference = np.zeros((10, N))
    reference[4:] = np.nan
    _, ctrl = _controller(make_linear_estimator, reference, dtype=jnp.float32, n_t=2)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    flags = []
    for _ in range(6):
        s, u, info = step(s, jnp.ones(N))
        flags.append(bool(info.infeasible_reference))
        assert np.all(np.asarray(u) >= U_MIN) and np.all(np.asarray(u) <= U_MAX)
    # r_{t+1..t+3} first touches row 4 at t = 1, but t < 2 is the random phase.
    assert flags == [False, False, True, True, True, True]


def test_reference_window_holds_last_row():
    ref = jnp.arange(5.0)[:, None] * jnp.ones((1, 2))
    np.testing.assert_array_equal(reference_window(ref, jnp.asarray(3), 3)[:, 0], [4.0, 4.0, 4.0])
    np.testing.assert_array_equal(reference_window(ref, jnp.asarray(0), 3)[:, 0], [1.0, 2.0, 3.0])


def test_fixed_model_is_never_refit(x64, make_linear_estimator):
    est = make_linear_estimator()
    params = jnp.concatenate([jnp.asarray(A).T, jnp.asarray(B).T, jnp.asarray(C)[None]], axis=0)
    mpc = shooting_mpc(est.predict, horizon=H, input_dim=M, iterations=40)
    ref = np.tile(_steady_state(np.array([0.3, 0.25])), (30, 1))
    ctrl = online_mpc_controller(est, mpc, ref, state_dim=N, n_t=3, refit=False, initial_params=params,
                                 initial_steps=0, dtype=jnp.float64)
    X, U, infos = run_closed_loop(ctrl, _plant, jax.random.PRNGKey(0), jnp.zeros(N), 25)
    assert np.all(np.asarray(infos.refit_skipped))
    # With the exact model from step 0, tracking converges to the target (~17 mm away at t = 0).
    np.testing.assert_allclose(np.asarray(X[-1]), ref[0], atol=0.05)


def test_one_trace_per_shape_in_the_loop(make_linear_estimator):
    traces = []
    _, ctrl = _controller(make_linear_estimator, np.zeros((30, N)), dtype=jnp.float32, n_t=3)

    @jax.jit
    def step(s, x):
        traces.append(1)
        return ctrl.step(s, x)

    s = ctrl.init(jax.random.PRNGKey(0))
    x = jnp.zeros(N, jnp.float32)
    for k in range(12):
        obs = x.at[0].set(jnp.nan) if k == 7 else x
        s, u, _ = step(s, obs)
        x = _plant(x, u).astype(jnp.float32)
    assert len(traces) == 1


def test_rejects_bad_configuration(make_linear_estimator):
    est = make_linear_estimator()
    mpc = shooting_mpc(est.predict, horizon=H, input_dim=M)
    with pytest.raises(ValueError, match="n_t"):
        online_mpc_controller(est, mpc, np.zeros((5, N)), state_dim=N, n_t=6, capacity=4)
    with pytest.raises(ValueError, match="initial_params"):
        online_mpc_controller(est, mpc, np.zeros((5, N)), state_dim=N, refit=False)
    with pytest.raises(ValueError, match="reference"):
        online_mpc_controller(est, mpc, np.zeros((5, N + 1)), state_dim=N)


# --- property: whatever arrives, the input stays finite and inside the box --------------------

_CTRL = None
_STEP = None


def _property_step():
    global _STEP, _CTRL
    if _STEP is None:
        from tests.control.conftest import linear_estimator  # the tests' own linear model

        ref = np.zeros((8, N))
        ref[5] = np.nan
        est = linear_estimator(ridge=0.0)  # no ridge: singular windows produce NaN/inf models
        mpc = shooting_mpc(est.predict, horizon=H, input_dim=M, u_min=U_MIN, u_max=U_MAX, iterations=5)
        _CTRL = online_mpc_controller(est, mpc, ref, state_dim=N, n_t=2, dtype=jnp.float32)
        _STEP = jax.jit(_CTRL.step)
    return _CTRL, _STEP


_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                   st.sampled_from([0.0, 1e30, -1e30, np.nan, np.inf]))


@settings(max_examples=40, deadline=None)
@given(obs=st.lists(st.lists(_value, min_size=N, max_size=N), min_size=1, max_size=8),
       seed=st.integers(0, 2**31 - 1))
def test_input_always_finite_and_in_box(obs, seed):
    ctrl, step = _property_step()
    s = ctrl.init(jax.random.PRNGKey(seed))
    for x in obs:
        s, u, info = step(s, jnp.asarray(x, jnp.float32))
        u = np.asarray(u)
        assert u.shape == (M,)
        assert np.all(np.isfinite(u)) and np.all(u >= np.float32(U_MIN)) and np.all(u <= np.float32(U_MAX))


def test_nonfinite_fit_is_discarded_and_previous_model_kept(x64, make_linear_estimator):
    good = make_linear_estimator()

    def fit(params, window):  # a degenerate fit every other call
        new = good.fit(params, window)
        return jnp.where(window.count() % 2 == 0, new * jnp.nan, new)

    est = Estimator(good.init, fit, good.predict)
    mpc = shooting_mpc(est.predict, horizon=H, input_dim=M, iterations=5)
    ctrl = online_mpc_controller(est, mpc, np.zeros((20, N)), state_dim=N, n_t=6, capacity=6)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    x = jnp.zeros(N)
    for k in range(6):
        before = s.params
        s, u, info = step(s, x)
        x = _plant(x, u)
        assert np.all(np.isfinite(np.asarray(s.params)))
        if int(info.window_count) % 2 == 0 and int(info.window_count) > 0:
            assert bool(info.refit_skipped)
            np.testing.assert_array_equal(np.asarray(s.params), np.asarray(before))


# --- the contact-limited reference ------------------------------------------------------------

def test_contact_limited_reference_matches_a_numpy_loop():
    r = np.array([[1.0, -1.0, 5.0, 7.0], [3.0, -6.0, 9.0, 2.0]])
    contact = np.array([0.5, -2.0, np.nan, 1.0])
    direction = np.array([1.0, -1.0, 1.0, 0.0])
    expected = r.copy()
    for j in range(r.shape[1]):
        if np.isfinite(contact[j]) and direction[j] != 0:
            for i in range(r.shape[0]):
                advance = direction[j] * (r[i, j] - contact[j])
                expected[i, j] = contact[j] + direction[j] * min(advance, 2.0)
    got = contact_limited_reference(jnp.asarray(r), jnp.asarray(contact), jnp.asarray(direction), 2.0)
    np.testing.assert_allclose(np.asarray(got), expected)
    np.testing.assert_allclose(expected[:, 0], [1.0, 2.5])      # a target behind the cap is left as it is


def _ramp_controller(make_linear_estimator, x0, **kw):
    est = make_linear_estimator(ridge=1e-8)
    mpc = shooting_mpc(est.predict, horizon=H, input_dim=M, u_min=U_MIN, u_max=U_MAX, iterations=40,
                       state_weights=np.array([1.0, 0.0, 0.0]))
    reference = np.tile(x0, (41, 1))
    reference[:, 0] += np.linspace(0.0, 100.0, 41)          # runs away from anything the box reaches
    return reference, online_mpc_controller(est, mpc, reference, state_dim=N, n_t=8, dtype=jnp.float64, **kw)


def _run(ctrl, x0, steps=40):
    step = jax.jit(ctrl.step)
    s, x, X, U = ctrl.init(jax.random.PRNGKey(0)), jnp.asarray(x0), [np.asarray(x0)], []
    for _ in range(steps):
        s, u, _ = step(s, x)
        x = _plant(x, u)
        X.append(np.asarray(x))
        U.append(np.asarray(u))
    return s, np.stack(X), np.stack(U)


def test_contact_limited_reference_latches_and_stops_pressing(x64, make_linear_estimator):
    x0 = _steady_state(np.array([U_MIN, U_MIN]))
    reference, free = _ramp_controller(make_linear_estimator, x0)
    s_free, X_free, U_free = _run(free, x0)
    assert np.all(np.isnan(np.asarray(s_free.contact)))                   # off: nothing latched
    np.testing.assert_allclose(U_free[-5:], U_MAX, atol=1e-6)             # chases the ramp to the box top
    lag, depth = 1.0, 2.0
    _, ctrl = _ramp_controller(make_linear_estimator, x0, contact_lag=lag, indentation=depth)
    s, X, U = _run(ctrl, x0)
    contact = np.asarray(s.contact)
    assert np.isnan(contact[1:]).all()                                    # untracked: the reference is flat
    # Oracle: the first observation after the random phase (8 steps) trailing its row by > lag.
    k = next(k for k in range(8, 40) if reference[k, 0] - X[k, 0] > lag)
    assert contact[0] == pytest.approx(X[k, 0])
    assert abs(X[-1, 0] - (contact[0] + depth)) < 0.05                   # holds the cap, no further
    assert np.all(U[-5:] < U_MAX - 0.01)


def test_contact_limit_needs_both_settings(make_linear_estimator):
    est = make_linear_estimator()
    mpc = shooting_mpc(est.predict, horizon=H, input_dim=M)
    with pytest.raises(ValueError, match="go together"):
        online_mpc_controller(est, mpc, np.zeros((5, N)), state_dim=N, contact_lag=1.0)
    with pytest.raises(ValueError, match="contact_lag > 0"):
        online_mpc_controller(est, mpc, np.zeros((5, N)), state_dim=N, contact_lag=0.0, indentation=1.0)


def test_controller_arguments_out_of_shape_or_box_are_refused_by_name():
    d = kj.identity_dictionary(2, 1)
    mpc = kj.shooting_mpc(kj.edmd_estimator(d).predict, horizon=3, input_dim=1, u_min=0.2, u_max=0.35)
    est = kj.edmd_estimator(d, ridge=1e-3)
    ref = np.zeros((10, 2))
    with pytest.raises(ValueError, match=r"safe_input must lie in the input box"):
        online_mpc_controller(est, mpc, ref, state_dim=2, n_t=3, safe_input=0.9)
    ctrl = online_mpc_controller(est, mpc, ref, state_dim=2, n_t=3, safe_input=0.3)
    state = ctrl.init(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"x_obs must be \(2,\)"):
        ctrl.step(state, np.zeros(3))
    with pytest.raises(ShapeError, match=r"u_min must be a scalar or \(1,\)"):
        kj.shooting_mpc(est.predict, horizon=3, input_dim=1, u_min=np.array([0.2, 0.2, 0.2]))
    with pytest.raises(ValueError, match="input_dim must be an int >= 1"):
        kj.shooting_mpc(est.predict, horizon=3, input_dim=0)
    with pytest.raises(ValueError, match="learning_rate must be finite and > 0"):
        kj.shooting_mpc(est.predict, horizon=3, input_dim=1, learning_rate=-1.0)
    bad_q = kj.shooting_mpc(est.predict, horizon=3, input_dim=1, state_weights=np.ones(5))
    params = est.init(make_window(np.zeros((3, 2)), np.zeros((3, 1)), np.zeros((3, 2))))
    with pytest.raises(ShapeError, match=r"state_weights must be a scalar or \(2,\)"):
        bad_q.solve(params, jnp.zeros(2), jnp.zeros((3, 2)), jnp.full(1, 0.3), jnp.full((3, 1), 0.3))
    with pytest.raises(ShapeError, match=r"reference must be \(3, 2\)"):
        mpc.solve(params, jnp.zeros(2), jnp.zeros((2, 2)), jnp.full(1, 0.3), jnp.full((3, 1), 0.3))
