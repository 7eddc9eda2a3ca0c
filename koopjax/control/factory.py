"""Building the Alg. 1 controller from a config (the run loop's and the grasp driver's entry).

The defaults are those of ``configs/grasp.py`` (blocks ``mpc``, ``edmd``, ``sindy``,
``reference`` and ``dtype``); a controller config may override any key of those blocks and
choose ``method`` (``online_acd_edmd``, ``online_sindy``, or ``offline_acd_edmd`` with given
parameters). For example, in a rig config::

    c.controller.name = "mpc"
    c.controller.method = "online_acd_edmd"
    c.controller.mpc = ml_collections.ConfigDict(dict(n_t=5, horizon=3))
    c.controller.reference = ml_collections.ConfigDict(dict(
        kind="waypoints", waypoint_times_s=(0.0, 6.0), waypoints_mm=((...9 values...), (...))))

Not jittable: builds closures and reads config files; jit the returned ``step`` yourself
(once, before the actuators are enabled).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from koopjax.control.controller import online_mpc_controller
from koopjax.control.interface import Controller
from koopjax.control.mpc import shooting_mpc
from koopjax.control.references import tracking_weights, waypoint_reference
from koopjax.errors import ConfigError

CONTROLLER_METHODS = ("online_acd_edmd", "online_sindy", "offline_acd_edmd")
STATE_DIM, INPUT_DIM = 9, 2  # three tips (x, y, z) and two boards: what the gripper dictionary lifts


def default_config():
    """The controller blocks of ``configs/grasp.py`` (a fresh ConfigDict)."""
    from koopjax.config import load_config

    return load_config("grasp")


def merged_config(controller_config=None):
    """``configs/grasp.py`` with the blocks and keys of ``controller_config`` laid over it.

    Raises:
      ConfigError: a key that the grasp config does not define (a typo).
    """
    base = default_config()
    if controller_config is None:
        return base
    for key in controller_config.keys():
        value = controller_config[key]
        if key in ("name", "duty", "method"):  # the run loop's own keys; method is read apart
            continue
        if key not in base:
            raise ConfigError(f"controller config: unknown key {key!r} (known: {', '.join(sorted(base.keys()))})")
        if hasattr(value, "keys"):
            for sub in value.keys():
                if sub not in base[key]:
                    raise ConfigError(f"controller config: unknown key {key}.{sub} "
                                      f"(known: {', '.join(sorted(base[key].keys()))})")
                base[key][sub] = value[sub]
        else:
            base[key] = value
    return base


def config_dtype(config):
    """The float dtype named by ``config.dtype`` (``float64`` needs x64 enabled)."""
    import jax

    name = str(config.get("dtype", "float32"))
    if name not in ("float32", "float64"):
        raise ConfigError(f"config: dtype must be 'float32' or 'float64'; got {name!r}")
    if name == "float64" and not jax.config.read("jax_enable_x64"):
        raise ConfigError("config: dtype float64 needs JAX_ENABLE_X64=1 in the environment")
    return jnp.dtype(name)


def gripper_model_dictionary(config):
    """The paper's 29-term gripper dictionary with the config's fixed normalisation bounds.

    Each tip coordinate is mapped affinely from its workspace bounds (``edmd.xy_bounds_mm``
    for x and y, ``edmd.z_bounds_mm`` for z, plate frame) to ``[-1, 1]``, and the duties
    from the PWM box, so products of coordinates stay O(1) in float32.
    """
    from koopjax.dictionaries import gripper_dictionary

    e = config.edmd
    names = [f"{a}{i}" for i in (1, 2, 3) for a in "xyz"]
    lo = np.array([(e.z_bounds_mm if n[0] == "z" else e.xy_bounds_mm)[0] for n in names], float)
    hi = np.array([(e.z_bounds_mm if n[0] == "z" else e.xy_bounds_mm)[1] for n in names], float)
    return gripper_dictionary().with_bounds((lo, hi), (config.mpc.u_min, config.mpc.u_max))


def estimator_for(config, method: str):
    """The estimator of ``method`` configured by ``config.edmd`` / ``config.sindy``."""
    if method in ("online_acd_edmd", "offline_acd_edmd"):
        from koopjax.estimators.edmd import edmd_estimator

        prior = str(config.edmd.get("prior", "none"))
        if prior not in ("none", "previous"):
            raise ConfigError(f"config: edmd.prior must be 'none' or 'previous'; got {prior!r}")
        use_previous = prior == "previous" and method == "online_acd_edmd"
        return edmd_estimator(gripper_model_dictionary(config), rcond=config.edmd.rcond,
                              ridge=config.edmd.ridge, prior="previous" if use_previous else None)
    if method == "online_sindy":
        from koopjax.models.sindy import sindy_estimator

        iters = config.sindy.get("num_iters", None)
        return sindy_estimator(alpha=config.sindy.alpha, solver=str(config.sindy.get("solver", "admm")),
                               num_iters=None if iters is None else int(iters))
    raise ConfigError(f"config: unknown controller method {method!r}; choose from {', '.join(CONTROLLER_METHODS)}")


def controller_from_config(config, method: str, reference, *, initial_params=None) -> Controller:
    """The Alg. 1 controller of ``method`` with the MPC of ``config.mpc``.

    Args:
      config: a config with the blocks of ``configs/grasp.py``.
      method: one of :data:`CONTROLLER_METHODS`.
      reference: ``(T_ref, 9)`` desired tip trajectory, mm (swappable later in the state).
      initial_params: the fixed model of ``offline_acd_edmd`` (estimator params).

    Returns:
      A :class:`Controller` (not jitted).
    """
    est = estimator_for(config, method)
    m, r = config.mpc, config.reference
    q = tracking_weights(STATE_DIM, r.tracked, 1.0 / float(r.weight_mm) ** 2)
    mpc = shooting_mpc(est.predict, horizon=int(m.horizon), input_dim=INPUT_DIM, u_min=m.u_min, u_max=m.u_max,
                       state_weights=q, terminal_weight=m.terminal_weight, effort_weight=m.effort_weight,
                       rate_weight=m.rate_weight, iterations=int(m.iterations), learning_rate=m.learning_rate)
    kw = dict(state_dim=STATE_DIM, n_t=int(m.n_t), initial_steps=int(m.initial_steps), dtype=config_dtype(config))
    if method == "offline_acd_edmd":
        if initial_params is None:
            raise ConfigError("offline_acd_edmd needs initial_params (a model fitted offline)")
        return online_mpc_controller(est, mpc, reference, refit=False, initial_params=initial_params, **kw)
    return online_mpc_controller(est, mpc, reference, **kw)


def make_controller(controller_config=None, *, state_dim: int = STATE_DIM, input_dim: int = INPUT_DIM,
                    reference=None, plate: str = "symmetric") -> Controller:
    """The run loop's factory: the configured online MPC controller of paper Alg. 1.

    Args:
      controller_config: overrides of the grasp config's blocks plus ``method`` (see the
        module docstring); None uses ``configs/grasp.py`` as is.
      state_dim: must be 9 (three tips); input_dim: must be 2 (two boards).
      reference: ``(T_ref, 9)`` desired trajectory in mm; default from ``reference.kind``:
        ``waypoints`` (pure: ``reference.waypoint_times_s`` and ``reference.waypoints_mm``),
        or ``free_space_schedule`` / ``blend`` computed on the simulator for ``plate`` (its
        geometry, not a real rig's: give waypoints measured on the rig instead).
      plate: plate of the simulator-derived reference.

    Returns:
      A :class:`Controller` (not jitted).

    Raises:
      ConfigError: wrong dimensions, unknown keys or method.
    """
    if state_dim != STATE_DIM or input_dim != INPUT_DIM:
        raise ConfigError(f"make_controller: the gripper controller takes {STATE_DIM} states and {INPUT_DIM} "
                          f"inputs; the plant has {state_dim} and {input_dim}")
    config = merged_config(controller_config)
    method = "online_acd_edmd"
    if controller_config is not None and "method" in controller_config:
        method = str(controller_config["method"])
    if method == "offline_acd_edmd":
        raise ConfigError("make_controller: offline_acd_edmd needs a fitted model; use controller_from_config")
    if reference is None:
        r = config.reference
        steps = int(config.steps) + 1
        if r.kind == "waypoints":
            values = np.asarray(r.waypoints_mm, float)
            if values.ndim != 2 or values.shape[1] != STATE_DIM:
                raise ConfigError(f"reference.waypoints_mm must be (W, {STATE_DIM}) mm; got shape {values.shape}")
            reference = np.asarray(waypoint_reference(r.waypoint_times_s, values, config.sim.sample_time_s, steps))
        else:
            from koopjax.control.grasp_reference import build_reference
            from koopjax.plants.protocols import sim_params_from_config
            from koopjax.plants.sim import GripperSim

            sim = GripperSim(sim_params_from_config(config))
            try:
                reference = build_reference(sim, plate, config)
            finally:
                sim.close()
    return controller_from_config(config, method, np.asarray(reference))
