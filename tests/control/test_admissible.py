"""The refit admissibility check (known input-gain signs) and what the controller does with it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from koopjax.control.admissible import finger_gain_signs, input_gain_check
from koopjax.control.controller import online_mpc_controller
from koopjax.control.mpc import shooting_mpc
from koopjax.errors import ConfigError
from koopjax.estimators.base import Estimator


def _linear_params(a, b):
    """Params of tests/control/conftest.py's linear model for ``x+ = a x + b u`` (one state, one input)."""
    return jnp.array([[a], [b], [0.0]])


def _linear_predict(params, x, u):
    return jnp.concatenate([x, u, jnp.ones((1,), x.dtype)]) @ params


@pytest.mark.parametrize("a, b", [(0.5, 1.0), (-2.0, 1.0), (0.5, -1.0), (-0.5, 0.4)])
def test_gains_over_the_horizon_against_numpy(x64, a, b):
    """k-step gain of x+ = a x + b u with u held: b (1 + a + ... + a^{k-1})."""
    params, x, u = _linear_params(a, b), jnp.array([0.3]), jnp.array([0.2])
    for steps in (1, 2, 3):
        gains = [b * sum(a ** i for i in range(k)) for k in range(1, steps + 1)]
        check = input_gain_check(_linear_predict, [(0, 0, 1)], 1, steps=steps)
        assert bool(check(params, x, u)) == all(g >= 0 for g in gains), (a, b, steps, gains)
        flipped = input_gain_check(_linear_predict, [(0, 0, -1)], 1, steps=steps)
        assert bool(flipped(params, x, u)) == all(g <= 0 for g in gains)


def test_finger_signs_and_bad_triples():
    assert finger_gain_signs(((1, 3), (2,))) == [(2, 0, 1), (8, 0, 1), (5, 1, 1)]
    with pytest.raises(ConfigError, match="at least one"):
        input_gain_check(_linear_predict, [], 1)
    with pytest.raises(ConfigError, match=r"sign must be ±1 and the input in 0..0"):
        input_gain_check(_linear_predict, [(0, 1, 1)], 1)
    with pytest.raises(ConfigError, match="steps must be >= 1"):
        input_gain_check(_linear_predict, [(0, 0, 1)], 1, steps=0)


def _controller(estimator, *, initial_params=None, n_t=4):
    mpc = shooting_mpc(estimator.predict, horizon=2, input_dim=1, u_min=0.0, u_max=1.0, iterations=20)
    check = input_gain_check(estimator.predict, [(0, 0, 1)], 1, steps=2)
    return online_mpc_controller(estimator, mpc, np.full((60, 1), 5.0), state_dim=1, n_t=n_t, initial_steps=n_t,
                                 initial_params=initial_params, admissible=check, dtype=jnp.float64)


def test_refit_with_the_wrong_gain_sign_is_rejected(x64, make_linear_estimator):
    """The plant's gain turns negative at t = 12: the refits that learn it are discarded."""
    est = make_linear_estimator(ridge=1e-8)
    ctrl = _controller(est)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    x, rejected = np.array([0.0]), []
    for t in range(30):
        s, u, info = step(s, jnp.asarray(x))
        rejected.append(bool(info.rejected_model))
        assert not bool(info.rejected_model) or bool(info.refit_skipped)
        b = 2.0 if t < 12 else -2.0
        x = 0.5 * x + b * np.asarray(u) + 0.01 * np.sin(t)
    assert not any(rejected[:12]) and any(rejected[14:])
    B = float(s.params[1, 0])
    assert B >= 0.0  # the model kept has the admissible sign
    assert step._cache_size() == 1


def test_an_inadmissible_kept_model_holds_the_input(x64):
    """No refit ever succeeds (non-finite) and the starting model has the wrong sign: the input is held."""
    bad = Estimator(init=lambda w: _linear_params(0.5, -1.0),
                    fit=lambda p, w: jnp.full_like(p, jnp.nan),
                    predict=_linear_predict)
    ctrl = _controller(bad, initial_params=_linear_params(0.5, -1.0))
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(1))
    x, U, flags = np.array([0.0]), [], []
    for t in range(12):
        s, u, info = step(s, jnp.asarray(x))
        U.append(float(u[0]))
        flags.append((bool(info.initial_phase), bool(info.inadmissible_model)))
        x = 0.5 * x + np.asarray(u)
    mpc_steps = [k for k, (initial, _) in enumerate(flags) if not initial]
    assert mpc_steps and all(flags[k][1] for k in mpc_steps)
    assert all(U[k] == U[mpc_steps[0] - 1] for k in mpc_steps)  # held at the last random input


def test_config_switches_the_check_for_the_adaptive_method_only():
    from koopjax.config import load_config
    from koopjax.control.factory import admissibility_check

    c = load_config("grasp")
    predict = lambda params, x, u: x  # noqa: E731  (not called here)
    assert admissibility_check(c, "adaptive_acd_edmd", predict) is None  # off by default
    c.adaptive.monotone = True
    assert callable(admissibility_check(c, "adaptive_acd_edmd", predict))
    assert admissibility_check(c, "online_acd_edmd", predict) is None  # the paper's rows are untouched
    c.input_fingers = "1;2;3"
    with pytest.raises(ConfigError, match="names 3 board"):
        admissibility_check(c, "adaptive_acd_edmd", predict)
