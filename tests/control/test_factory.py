"""make_controller: the run loop's factory, from a rig-style controller config."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from koopjax.control import make_controller
from koopjax.errors import ConfigError


def _rig_controller_config():
    c = ml_collections.ConfigDict()
    c.name = "mpc"
    c.duty = (0.27, 0.27)  # the run loop's own key, ignored here
    c.method = "online_acd_edmd"
    c.mpc = ml_collections.ConfigDict(dict(n_t=3, initial_steps=3, iterations=10))
    rest = np.tile([0.0, 60.0, -100.0], 3)
    closed = rest + np.tile([0.0, -20.0, 15.0], 3)
    c.reference = ml_collections.ConfigDict(dict(kind="waypoints", waypoint_times_s=(0.0, 4.0),
                                                 waypoints_mm=(tuple(rest), tuple(closed))))
    return c


def test_make_controller_from_waypoints_runs_in_the_box():
    ctrl = make_controller(_rig_controller_config(), state_dim=9, input_dim=2)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    # The reference is the waypoint path at the grasp config's 0.5 s period.
    np.testing.assert_allclose(np.asarray(s.reference)[1, 2], -100.0 + 15.0 * 0.5 / 4.0, rtol=1e-6)
    x = jnp.tile(jnp.array([0.0, 60.0, -100.0]), 3)
    for k in range(6):
        s, u, info = step(s, x + 0.5 * k)
        assert np.all(np.asarray(u) >= 0.20) and np.all(np.asarray(u) <= 0.35)
    assert not bool(info.initial_phase) and not bool(info.nonfinite_model)
    assert s.buffer.X.shape == (3, 9)


def test_make_controller_rejects_typos_and_wrong_plants():
    c = _rig_controller_config()
    c.mpc.horizn = 4
    with pytest.raises(ConfigError, match="horizn"):
        make_controller(c)
    with pytest.raises(ConfigError, match="9 states"):
        make_controller(_rig_controller_config(), state_dim=6, input_dim=2)
    c = _rig_controller_config()
    c.method = "magic"
    with pytest.raises(ConfigError, match="magic"):
        make_controller(c)
