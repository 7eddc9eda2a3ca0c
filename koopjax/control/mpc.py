"""Gradient-based single-shooting MPC over any :class:`~koopjax.estimators.base.Estimator`.

At every sample the controller solves (paper eq. 5)::

    min_{u_0..u_{H-1} in box}  J = sum_{i=1}^{H} (x_i - r_i)^T Q (x_i - r_i)
                                   + w_effort * sum_{i=0}^{H-1} |v_i - v_effort|^2
                                   + w_rate   * sum_{i=0}^{H-1} |v_i - v_{i-1}|^2
                                   + w_unc    * sum_{i=0}^{H-1} h(x_i, u_i)
    s.t. x_{i+1} = predict(params, x_i, u_i),   x_0 = x_t,   v_{-1} = v(u_prev)

where ``Q = diag(state_weights)`` and ``v = (u - u_min) / (u_max - u_min)`` is the input
expressed as a fraction of the box. The optimiser works on ``v``: the box becomes the unit
cube whatever the PWM range, so one learning rate suits every configuration and the
projection is a clip to ``[0, 1]``. Effort and rate terms are measured in the same
normalised units so their weights do not depend on the duty range either. The last term is
an optional cost on model uncertainty: ``h(aux, x, u)`` is supplied by the caller with the
per-solve data it needs (``aux``, e.g. the fitting window's leverage,
:mod:`koopjax.control.uncertainty`); it is off unless ``uncertainty`` is given.

Two optional hard constraints keep a plan from swinging between the box limits when the
model's input gain is poorly known (both off by default, which leaves the paper's MPC as it was):

* a *trust region* of radius ``ρ`` around the initial plan (the shifted previous plan):
  ``|v_i - v_i^init| <= ρ``;
* a *rate limit* ``δ`` per sample: ``|v_i - v_{i-1}| <= δ`` with ``v_{-1} = v(u_prev)``.

The projection clips the box and the trust region coordinate-wise, then the rate limit along
the horizon (``v_i`` into ``[v_{i-1} - δ, v_{i-1} + δ]``, in order). The rate limit and the box
therefore always hold; the trust region holds whenever it is compatible with them (always
when the initial plan itself satisfies the rate limit, as a shifted rate-limited plan does).

The solver is a fixed number of optax updates inside :func:`jax.lax.scan` (projected after
every update), so the solve is jittable, ``vmap``-able over problems and differentiable end to
end. It keeps the best iterate seen (the initial guess included): a warm start from the
shifted previous plan can only help, and a model that yields non-finite predictions never
replaces a finite plan with NaNs.

Typical use (the library does not jit; callers do)::

    mpc = shooting_mpc(est.predict, horizon=3, input_dim=2, u_min=0.20, u_max=0.35, state_weights=q)
    sol = jax.jit(mpc.solve)(params, x_t, reference, u_prev, shift_plan(prev_plan))
    u_t = sol.U[0]
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from koopjax.errors import ShapeError

Array = jax.Array
Params = Any


class MPCSolution(NamedTuple):
    """Result of one shooting solve.

    Attributes:
      U: ``(horizon, input_dim)`` best plan found, duty fractions, inside the box.
      X: ``(horizon + 1, state_dim)`` states predicted under ``U``; ``X[0]`` is ``x0``.
      cost: ``()`` cost of ``U``.
      cost_trace: ``(iterations + 1,)`` best cost so far; ``[0]`` is the initial guess's cost.
      finite: ``()`` bool, the predictions and the cost of ``U`` are finite.
    """

    U: Array
    X: Array
    cost: Array
    cost_trace: Array
    finite: Array


class ShootingMPC(NamedTuple):
    """A shooting MPC as pure functions closed over its hyper-parameters.

    Attributes:
      solve: ``solve(params, x0, reference, u_prev, U_init, aux=None) -> MPCSolution`` with ``x0 (n,)``,
        ``reference (horizon, n)`` the targets for ``x_1..x_H``, ``u_prev (m,)`` the input
        applied during the last period (for the rate term) and ``U_init (horizon, m)`` the
        initial plan (clipped into the box first); ``aux`` is the uncertainty term's data
        (required when the MPC has one, ignored otherwise).
      cost: ``cost(params, U, x0, reference, u_prev, aux=None) -> ()`` the objective ``J`` above.
      rollout: ``rollout(params, x0, U) -> X (horizon + 1, n)``.
      horizon: the prediction horizon ``H_p`` (static).
      u_min: ``(m,)`` lower duty bound, fractions.
      u_max: ``(m,)`` upper duty bound, fractions.
      trust_radius: ``ρ``, fraction of the box, or ``None`` (off).
      rate_limit: ``δ``, fraction of the box per sample, or ``None`` (off).
      uncertain: whether the cost has an uncertainty term (``solve`` then needs ``aux``).
    """

    solve: Callable[..., MPCSolution]
    cost: Callable[..., Array]
    rollout: Callable[..., Array]
    horizon: int
    u_min: Array
    u_max: Array
    trust_radius: float | None = None
    rate_limit: float | None = None
    uncertain: bool = False


def shift_plan(U: Array) -> Array:
    """The warm start for the next sample: drops ``U[0]`` and repeats the last input.

    Args:
      U: ``(horizon, m)`` the plan solved at the previous sample.

    Returns:
      ``(horizon, m)`` ``[U[1], ..., U[H-1], U[H-1]]``.
    """
    return jnp.concatenate([U[1:], U[-1:]], axis=0)


def default_optimizer(learning_rate: float = 0.1, iterations: int = 40) -> optax.GradientTransformation:
    """Adam on the normalised inputs with a cosine-decayed step and NaN-gradient guard.

    Adam's per-coordinate scaling makes the step independent of the model's gain (mm per
    duty), which a learned model changes from one sample to the next; the decay lets the last
    iterations settle inside a small neighbourhood of the optimum.

    Args:
      learning_rate: initial step, as a fraction of the box width.
      iterations: number of updates the schedule decays over.

    Returns:
      An optax gradient transformation.
    """
    schedule = optax.cosine_decay_schedule(learning_rate, max(int(iterations), 1), alpha=0.01)
    return optax.chain(optax.zero_nans(), optax.adam(schedule))


def _check_solve_shapes(x0, reference, u_prev, U_init, horizon: int, m: int, q) -> None:
    """Static shape checks of :func:`shooting_mpc`'s ``solve`` (run at trace time, free under jit)."""
    if len(x0) != 1:
        raise ShapeError(f"shooting_mpc solve: x0 must be (n,); got shape {x0}")
    n = x0[0]
    if reference not in ((horizon, n), (n,)):
        raise ShapeError(f"shooting_mpc solve: reference must be ({horizon}, {n}) (one row per horizon step) "
                         f"or ({n},); got shape {reference}")
    if u_prev != (m,):
        raise ShapeError(f"shooting_mpc solve: u_prev must be ({m},); got shape {u_prev}")
    if U_init != (horizon, m):
        raise ShapeError(f"shooting_mpc solve: U_init must be ({horizon}, {m}); got shape {U_init}")
    if q not in ((), (n,)):
        raise ShapeError(f"shooting_mpc: state_weights must be a scalar or ({n},) for {n} states; got shape {q}")


def shooting_mpc(
    predict: Callable[[Params, Array, Array], Array],
    *,
    horizon: int,
    input_dim: int,
    u_min: float | Array = 0.20,
    u_max: float | Array = 0.35,
    state_weights: float | Array = 1.0,
    terminal_weight: float = 1.0,
    effort_weight: float = 0.0,
    effort_reference: float | Array = 0.0,
    rate_weight: float = 0.0,
    iterations: int = 40,
    learning_rate: float = 0.1,
    optimizer: optax.GradientTransformation | None = None,
    trust_radius: float | None = None,
    rate_limit: float | None = None,
    uncertainty: Callable[[Any, Array, Array], Array] | None = None,
    uncertainty_weight: float = 0.0,
) -> ShootingMPC:
    """Builds a projected-gradient shooting MPC for a one-step model ``predict``.

    Args:
      predict: ``predict(params, x (n,), u (m,)) -> x_next (n,)``, e.g. ``Estimator.predict``.
      horizon: prediction horizon ``H_p`` (paper: 3), samples.
      input_dim: ``m``, number of inputs.
      u_min: lower duty bound(s), scalar or ``(m,)``, fractions (paper: 0.20).
      u_max: upper duty bound(s), scalar or ``(m,)``, fractions (paper: 0.35).
      state_weights: ``Q`` diagonal, scalar or ``(n,)``, in 1/state-unit^2 (mm^-2 for tips);
        zero entries leave a coordinate untracked.
      terminal_weight: extra factor on the last tracking term ``i = H``.
      effort_weight: weight of ``|v - v_effort|^2`` (normalised inputs).
      effort_reference: ``v_effort``, scalar or ``(m,)``, fraction of the box (0 = ``u_min``).
      rate_weight: weight of ``|v_i - v_{i-1}|^2`` (normalised inputs).
      iterations: fixed number of optimiser updates per solve.
      learning_rate: initial step of the default optimiser, fraction of the box width.
      optimizer: optional optax transformation replacing :func:`default_optimizer`; it acts on
        the normalised plan ``V (horizon, m)`` in ``[0, 1]``.
      trust_radius: ``ρ`` in ``(0, 1]``, the largest move of any planned input away from the
        initial plan, fraction of the box; ``None`` for no trust region.
      rate_limit: ``δ`` in ``(0, 1]``, the largest change between consecutive inputs (the
        first against ``u_prev``), fraction of the box per sample; ``None`` for no limit.
      uncertainty: ``h(aux, x (n,), u (m,)) -> ()``, the uncertainty of the one-step
        prediction from ``(x, u)`` (e.g. :func:`koopjax.control.uncertainty.leverage`), summed
        over the nominal rollout's ``(x_i, u_i)``, ``i < H``; ``None`` for no such term.
      uncertainty_weight: ``w_unc >= 0``, its weight (in units of the tracking cost).

    Returns:
      A :class:`ShootingMPC`. Nothing is jitted here.
    """
    if horizon < 1:
        raise ValueError(f"shooting_mpc: horizon must be >= 1, got {horizon}")
    if iterations < 1:
        raise ValueError(f"shooting_mpc: iterations must be >= 1, got {iterations}")
    for name, value in (("trust_radius", trust_radius), ("rate_limit", rate_limit)):
        if value is not None and not 0.0 < float(value) <= 1.0:
            raise ValueError(f"shooting_mpc: {name} must be None or in (0, 1] (fraction of the box), got {value}")
    if isinstance(input_dim, bool) or not isinstance(input_dim, (int, np.integer)) or input_dim < 1:
        raise ValueError(f"shooting_mpc: input_dim must be an int >= 1, got {input_dim!r}")
    if not (np.isfinite(float(learning_rate)) and float(learning_rate) > 0):
        raise ValueError(f"shooting_mpc: learning_rate must be finite and > 0, got {learning_rate}")
    for name, value in (("terminal_weight", terminal_weight), ("effort_weight", effort_weight),
                        ("rate_weight", rate_weight), ("uncertainty_weight", uncertainty_weight)):
        if not (np.isfinite(float(value)) and float(value) >= 0):
            raise ValueError(f"shooting_mpc: {name} must be finite and >= 0, got {value}")
    q = np.asarray(state_weights, float)
    if q.ndim > 1 or not np.all(np.isfinite(q)) or np.any(q < 0):
        raise ValueError(f"shooting_mpc: state_weights must be a scalar or (n,) of finite values >= 0, got {q}")
    for name, value in (("u_min", u_min), ("u_max", u_max), ("effort_reference", effort_reference)):
        if np.shape(value) not in ((), (input_dim,)):
            raise ShapeError(f"shooting_mpc: {name} must be a scalar or ({input_dim},) (one per input); "
                             f"got shape {np.shape(value)}")
    _float = jnp.result_type(float)  # float64 only when x64 is enabled
    u_lo = jnp.broadcast_to(jnp.asarray(u_min, dtype=_float), (input_dim,))
    u_hi = jnp.broadcast_to(jnp.asarray(u_max, dtype=_float), (input_dim,))
    if not bool(jnp.all(u_hi > u_lo)):
        raise ValueError(f"shooting_mpc: need u_max > u_min elementwise, got {u_min} and {u_max}")
    span = u_hi - u_lo
    v_effort = jnp.broadcast_to(jnp.asarray(effort_reference, dtype=_float), (input_dim,))
    # Tracking weight per horizon step: 1, ..., 1, terminal_weight.
    step_weights = jnp.ones((horizon,)).at[-1].set(terminal_weight)
    opt = optimizer if optimizer is not None else default_optimizer(learning_rate, iterations)
    if uncertainty is not None and not callable(uncertainty):
        raise ValueError(f"shooting_mpc: uncertainty must be callable h(aux, x, u) or None, got {uncertainty!r}")
    uncertain = uncertainty is not None

    def to_v(U):
        return (U - u_lo.astype(U.dtype)) / span.astype(U.dtype)

    def to_u(V):
        return u_lo.astype(V.dtype) + V * span.astype(V.dtype)

    def rollout(params, x0, U):
        def _step(x, u):
            x_next = predict(params, x, u)
            return x_next, x_next

        _, X = jax.lax.scan(_step, x0, U)
        return jnp.concatenate([x0[None], X], axis=0)

    def _cost_v(params, V, x0, reference, u_prev, aux):
        U = to_u(V)
        X = rollout(params, x0, U)
        q = jnp.broadcast_to(jnp.asarray(state_weights, X.dtype), X.shape[-1:])
        err = X[1:] - reference
        tracking = jnp.sum(step_weights.astype(X.dtype) * jnp.sum(q * err**2, axis=-1))
        effort = jnp.sum((V - v_effort.astype(V.dtype)) ** 2)
        V_before = jnp.concatenate([to_v(u_prev)[None], V[:-1]], axis=0)
        rate = jnp.sum((V - V_before) ** 2)
        J = tracking + effort_weight * effort + rate_weight * rate
        if uncertain:
            J = J + uncertainty_weight * jnp.sum(jax.vmap(uncertainty, in_axes=(None, 0, 0))(aux, X[:-1], U))
        return J, X

    def _need_aux(aux):
        if uncertain and aux is None:
            raise ValueError("shooting_mpc: this MPC has an uncertainty term; pass its aux to solve / cost")

    def cost(params, U, x0, reference, u_prev, aux=None):
        """Objective ``J`` of plan ``U (horizon, m)``; see the module docstring."""
        _need_aux(aux)
        return _cost_v(params, to_v(U), x0, reference, u_prev, aux)[0]

    value_and_grad = jax.value_and_grad(_cost_v, argnums=1, has_aux=True)

    def project(V, V_center, v_prev):
        """Box, then trust region around ``V_center``, then the rate limit from ``v_prev``."""
        V = jnp.clip(V, 0.0, 1.0)
        if trust_radius is not None:
            V = jnp.clip(V, V_center - trust_radius, V_center + trust_radius)
        if rate_limit is None:
            return V

        def _limit(v_before, v):
            v = jnp.clip(v, v_before - rate_limit, v_before + rate_limit)
            return v, v

        _, V = jax.lax.scan(_limit, v_prev, V)
        return jnp.clip(V, 0.0, 1.0)

    def solve(params, x0, reference, u_prev, U_init, aux=None):
        """One fixed-iteration projected solve; see :class:`ShootingMPC`."""
        _need_aux(aux)
        _check_solve_shapes(jnp.shape(x0), jnp.shape(reference), jnp.shape(u_prev), jnp.shape(U_init),
                            int(horizon), int(input_dim), q.shape)
        dtype = jnp.result_type(x0.dtype, U_init.dtype)
        V0 = jnp.clip(to_v(jnp.asarray(U_init, dtype)), 0.0, 1.0)
        # A non-finite initial plan would poison Adam's moments: start from mid-box instead.
        V0 = jnp.where(jnp.isfinite(V0), V0, 0.5)
        u_prev = jnp.where(jnp.isfinite(u_prev), u_prev, to_u(jnp.full_like(u_prev, 0.5)))
        V_center = V0
        constrained = trust_radius is not None or rate_limit is not None
        if constrained:
            v_prev = jnp.clip(to_v(jnp.asarray(u_prev, dtype)), 0.0, 1.0)
            V0 = project(V0, V_center, v_prev)

        def _step(carry, _):
            V, opt_state, best_V, best_cost = carry
            (J, _), g = value_and_grad(params, V, x0, reference, u_prev, aux)
            better = J < best_cost  # False for NaN: a non-finite cost never wins
            best_V = jnp.where(better, V, best_V)
            best_cost = jnp.where(better, J, best_cost)
            updates, opt_state = opt.update(g, opt_state, V)
            V = optax.apply_updates(V, updates)
            V = project(V, V_center, v_prev) if constrained else jnp.clip(V, 0.0, 1.0)
            return (V, opt_state, best_V, best_cost), best_cost

        inf = jnp.asarray(jnp.inf, dtype)
        carry0 = (V0, opt.init(V0), V0, inf)
        (V, _, best_V, best_cost), trace = jax.lax.scan(_step, carry0, None, length=iterations)
        # The last update's iterate has not been evaluated yet.
        J_last, X_last = _cost_v(params, V, x0, reference, u_prev, aux)
        last_better = J_last < best_cost
        best_V = jnp.where(last_better, V, best_V)
        J_best, X_best = _cost_v(params, best_V, x0, reference, u_prev, aux)
        trace = jnp.concatenate([trace, jnp.minimum(best_cost, jnp.where(last_better, J_last, best_cost))[None]])
        finite = jnp.isfinite(J_best) & jnp.all(jnp.isfinite(X_best))
        return MPCSolution(U=to_u(best_V), X=X_best, cost=J_best, cost_trace=trace, finite=finite)

    return ShootingMPC(solve=solve, cost=cost, rollout=rollout, horizon=int(horizon), u_min=u_lo, u_max=u_hi,
                       trust_radius=None if trust_radius is None else float(trust_radius),
                       rate_limit=None if rate_limit is None else float(rate_limit), uncertain=uncertain)
