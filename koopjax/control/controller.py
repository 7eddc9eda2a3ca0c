"""The online modelling-and-control loop of paper Alg. 1 as one pure controller step.

``step(state, x_t)`` receives the observation ``x_t`` that followed the input applied at the
previous call and returns the input ``u_t`` to apply now::

    1. window update: push the pair (x_{t-1}, u_{t-1}) -> x_t into the ring buffer
    2. refit:         params = estimator.fit(params, last N_T pairs)
    3. input:         t < M  -> a random valid input (explicit RNG; Alg. 1's initial phase), or a fixed one
                      t >= M -> shooting MPC with the refreshed model toward r_{t+1..t+H_p},
                                warm-started from the previous plan shifted by one sample

The first call (``t = 0``) has no previous pair; from the M-th call on, the window holds M
pairs. The same jitted step runs against the simulator, the emulated rig and the real rig.

Bad input never produces a bad input to the plant (every output is finite and in the box):

* an observation with any non-finite entry (an occluded marker) holds the last applied input,
  skips the refit and raises ``info.held_input`` (the pair it belongs to is stored masked by
  the buffer, so it never enters a fit);
* a refit whose parameters come out non-finite is discarded (``info.refit_skipped``), the
  previous model is kept; so is a finite refit that fails the optional ``admissible`` check
  (for example an input gain of the wrong sign, :mod:`koopjax.control.admissible`), which also
  raises ``info.rejected_model``; if the model kept fails that check at the new observation
  too, the last input is held (``info.inadmissible_model``);
* a reference window with a non-finite entry raises ``info.infeasible_reference`` and holds
  the last input;
* a model whose predictions or cost are non-finite raises ``info.nonfinite_model`` and holds
  the last input.

With a trust region in the MPC (``mpc.trust_radius``), every step that does not come from the
MPC resets the stored plan to the input applied, so the region is centred on what the plant
last received.

Holding the last input is the safe choice for a grasp: it neither drops a held object nor
pressurises further. Before any input was applied the hold value is ``safe_input``.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.control.interface import Controller
from koopjax.control.mpc import ShootingMPC, shift_plan
from koopjax.estimators.base import Estimator
from koopjax.online.buffer import PairBuffer, buffer_init, buffer_push, buffer_window

Array = jax.Array


class OnlineMPCState(NamedTuple):
    """State carried between controller steps (fixed shapes and dtypes).

    Attributes:
      t: ``()`` int32, number of steps taken so far.
      key: PRNG key for the initial random phase.
      buffer: the :class:`PairBuffer` of the most recent pairs.
      params: the estimator's current parameters.
      plan: ``(horizon, m)`` the last MPC plan, duty fractions (the next warm start).
      u_last: ``(m,)`` the input returned by the last step (finite, in the box).
      x_last: ``(n,)`` the last observation as received (NaN if it was occluded).
      reference: ``(T_ref, n)`` desired trajectory sampled at the period; row ``k`` is the
        target for the observation at step ``k``. Past its end the last row is held.
      contact: ``(n,)`` where each coordinate was when contact was detected (NaN before;
        see ``contact_lag`` in :func:`online_mpc_controller`, all NaN when that is off).
    """

    t: Array
    key: Array
    buffer: PairBuffer
    params: Any
    plan: Array
    u_last: Array
    x_last: Array
    reference: Array
    contact: Array


class StepInfo(NamedTuple):
    """What one controller step did (all arrays; the shell logs them).

    Attributes:
      t: ``()`` int32 step index of this call.
      initial_phase: ``()`` bool, the input is one of the M initial inputs (random, or ``initial_input``).
      held_input: ``()`` bool, the observation was non-finite and the last input was held.
      refit_skipped: ``()`` bool, the model was not refitted at this step (occluded sample,
        empty window, refit disabled, or a non-finite or rejected fit that was discarded).
      rejected_model: ``()`` bool, a finite refit failed the ``admissible`` check and was discarded.
      inadmissible_model: ``()`` bool, the model kept fails the ``admissible`` check at this
        observation too, so the last input was held.
      nonfinite_model: ``()`` bool, the MPC's predictions or cost were non-finite.
      infeasible_reference: ``()`` bool, the reference window had non-finite entries.
      cost: ``()`` MPC cost of the plan (NaN during the initial phase).
      predicted: ``(horizon + 1, n)`` states the model predicts under the plan.
      plan: ``(horizon, m)`` the MPC plan (duty fractions).
      window_count: ``()`` number of valid pairs in the fitting window.
    """

    t: Array
    initial_phase: Array
    held_input: Array
    refit_skipped: Array
    rejected_model: Array
    inadmissible_model: Array
    nonfinite_model: Array
    infeasible_reference: Array
    cost: Array
    predicted: Array
    plan: Array
    window_count: Array


def _all_finite(tree) -> Array:
    leaves = [jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(jnp.asarray(a).dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


def cast_floating(tree, dtype):
    """``tree`` with every floating-point leaf cast to ``dtype`` (integer leaves, e.g. ranks, kept)."""
    return jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, dtype) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating) else a, tree)


def reference_window(reference: Array, t: Array, horizon: int) -> Array:
    """Targets ``r_{t+1} .. r_{t+H}`` for the states the MPC predicts from ``x_t``.

    Args:
      reference: ``(T_ref, n)`` desired trajectory, one row per sample.
      t: ``()`` current step (may be traced).
      horizon: ``H`` (static).

    Returns:
      ``(horizon, n)``; indices past the end repeat the last row.
    """
    idx = jnp.clip(t + 1 + jnp.arange(horizon), 0, reference.shape[0] - 1)
    return reference[idx]


def contact_limited_reference(r: Array, contact: Array, direction: Array, indentation: float) -> Array:
    """Caps the targets of coordinates in contact at ``indentation`` past the contact point.

    Args:
      r: ``(horizon, n)`` targets.
      contact: ``(n,)`` each coordinate at detected contact, NaN where none was detected.
      direction: ``(n,)`` ``+1`` / ``-1``, the sign in which the reference advances (0: never capped).
      indentation: the largest advance past ``contact``, state units (mm for tips).

    Returns:
      ``(horizon, n)``: ``r`` where no contact was detected, else ``contact + direction ·
      min(direction · (r - contact), indentation)``.
    """
    latched = jnp.isfinite(contact) & (direction != 0)
    c = jnp.where(latched, contact, 0.0)
    capped = c + direction * jnp.minimum(direction * (r - c), indentation)
    return jnp.where(latched, capped, r)


def online_mpc_controller(
    estimator: Estimator,
    mpc: ShootingMPC,
    reference: Array,
    *,
    state_dim: int,
    n_t: int = 5,
    initial_steps: int | None = None,
    capacity: int | None = None,
    refit: bool = True,
    initial_params: Any = None,
    safe_input: Array | float | None = None,
    initial_input: Array | float | None = None,
    admissible: Callable | None = None,
    contact_lag: float | None = None,
    indentation: float | None = None,
    uncertainty: Any = None,
    dtype=jnp.float32,
) -> Controller:
    """Builds the Alg. 1 controller: online refit of ``estimator`` + shooting ``mpc``.

    Args:
      estimator: any :class:`Estimator` (ACD-EDMD, EDMDc, SINDy, LSTM, a linear model).
      mpc: a :class:`ShootingMPC` built on ``estimator.predict``.
      reference: ``(T_ref, n)`` desired trajectory at the sample period (state units); it is
        stored in the state, so ``state._replace(reference=...)`` swaps it without a recompile.
      state_dim: ``n``.
      n_t: window length ``N_T`` of the refit (paper: 5 for control).
      initial_steps: ``M``, number of random initial inputs (default ``n_t``, so the first
        MPC step has a full window).
      capacity: ring-buffer capacity (default ``n_t``); ``n_t <= capacity``.
      refit: ``False`` keeps ``initial_params`` fixed (the offline-model baseline).
      initial_params: the estimator's starting parameters (default ``estimator.init`` on an
        empty window); required when ``refit`` is False.
      safe_input: ``(m,)`` or scalar duty held when nothing has been applied yet (default:
        the lower box bound, least pressure).
      initial_input: ``(m,)`` or scalar duty applied in the ``M`` initial steps instead of
        Alg. 1's uniform random inputs (``None``: random, the paper's controller); useful when
        the model does not need the excitation (a prior fitted offline). It must lie in the box.
      admissible: ``admissible(params, x (n,), u (m,)) -> () bool``, checked on every finite
        refit at the newest observation and the last input; a refit it rejects is discarded
        (the last admitted model is kept). None admits every finite refit.
      contact_lag: with ``indentation``, a contact-limited reference (both ``None``: off, the
        paper's controller). After the initial phase, a coordinate whose observation trails
        its reference row by more than ``contact_lag`` (state units, in the direction the
        reference advances from its first to its last row) is in contact from then on: its
        position is latched in ``state.contact`` and its MPC targets are capped at
        ``indentation`` past that point (:func:`contact_limited_reference`). A tip pressed
        against a rigid object never reaches the cap, so the MPC keeps pressing; a tip
        sinking into a soft one stops at the cap instead of squeezing it out of the grasp.
      indentation: the cap, state units (mm for tips).
      uncertainty: a :class:`~koopjax.control.uncertainty.ModelUncertainty` whose ``aux`` is
        computed at every step from the refreshed parameters and the fitting window and
        handed to the MPC's uncertainty term; required exactly when ``mpc`` has one.
      dtype: float dtype of the buffer and the model.

    Returns:
      A :class:`~koopjax.control.interface.Controller`; ``step`` returns
      ``(OnlineMPCState, u (m,), StepInfo)``. Nothing is jitted here.
    """
    m = int(mpc.u_min.shape[0])
    n = int(state_dim)
    horizon = mpc.horizon
    capacity = int(capacity or n_t)
    if not 1 <= n_t <= capacity:
        raise ValueError(f"online_mpc_controller: need 1 <= n_t <= capacity; got n_t={n_t}, capacity={capacity}")
    M = int(n_t if initial_steps is None else initial_steps)
    if M < 0:
        raise ValueError(f"online_mpc_controller: initial_steps must be >= 0, got {M}")
    if not refit and initial_params is None:
        raise ValueError("online_mpc_controller: refit=False needs initial_params (the fixed model)")
    reference = jnp.asarray(reference, dtype)
    if reference.ndim != 2 or reference.shape[1] != n:
        raise ValueError(f"online_mpc_controller: reference must have shape (T, {n}); got {reference.shape}")
    if (contact_lag is None) != (indentation is None):
        raise ValueError("online_mpc_controller: contact_lag and indentation go together (both None: off); "
                         f"got contact_lag={contact_lag}, indentation={indentation}")
    limited = contact_lag is not None
    if limited and not (float(contact_lag) > 0 and float(indentation) >= 0):
        raise ValueError(f"online_mpc_controller: need contact_lag > 0 and indentation >= 0; "
                         f"got {contact_lag} and {indentation}")
    if mpc.uncertain != (uncertainty is not None):
        raise ValueError("online_mpc_controller: an MPC with an uncertainty term needs `uncertainty` (its aux), "
                         "and only such an MPC takes one")
    u_lo = mpc.u_min.astype(dtype)
    u_hi = mpc.u_max.astype(dtype)

    def _in_box(name, value):
        if np.shape(value) not in ((), (m,)):
            raise ValueError(f"online_mpc_controller: {name} must be a scalar or ({m},); got shape {np.shape(value)}")
        duty = jnp.broadcast_to(jnp.asarray(value, dtype), (m,))
        if not bool(jnp.all((duty >= u_lo) & (duty <= u_hi))):
            raise ValueError(f"online_mpc_controller: {name} must lie in the input box [{u_lo}, {u_hi}]; "
                             f"got {value}")
        return duty

    safe = u_lo if safe_input is None else _in_box("safe_input", safe_input)
    fixed_initial = None if initial_input is None else _in_box("initial_input", initial_input)
    if initial_params is None:
        initial_params = estimator.init(buffer_window(buffer_init(capacity, n, m, dtype), n_t))
    initial_params = cast_floating(initial_params, dtype)

    def init(key: Array) -> OnlineMPCState:
        return OnlineMPCState(
            t=jnp.zeros((), jnp.int32), key=key, buffer=buffer_init(capacity, n, m, dtype),
            params=initial_params, plan=jnp.broadcast_to(safe, (horizon, m)),
            u_last=safe, x_last=jnp.full((n,), jnp.nan, dtype), reference=reference,
            contact=jnp.full((n,), jnp.nan, dtype))

    def step(state: OnlineMPCState, x_obs: Array):
        if jnp.shape(x_obs) != (n,):        # static: checked when traced, free under jit
            raise ValueError(f"online_mpc_controller step: x_obs must be ({n},), the measured state; "
                             f"got shape {jnp.shape(x_obs)}")
        x_obs = jnp.asarray(x_obs, dtype)
        observed = jnp.all(jnp.isfinite(x_obs))
        x_safe = jnp.where(observed, x_obs, 0.0)

        # 1. window update (the buffer masks the pair if either end is non-finite).
        buf = buffer_push(state.buffer, state.x_last, state.u_last, x_obs)
        window = buffer_window(buf, n_t)

        # 2. refit, skipped when the observation is occluded or refit is disabled.
        do_refit = observed & refit & (window.count() > 0)
        if refit:
            fitted = estimator.fit(state.params, window)
            # A fit that came out non-finite (a degenerate window) is discarded rather than kept:
            # estimators that start from their previous parameters would never recover from it.
            finite = _all_finite(fitted)
            rejected = jnp.zeros((), bool)
            if admissible is not None:
                rejected = do_refit & finite & ~admissible(fitted, x_safe, state.u_last)
            do_refit = do_refit & finite & ~rejected
            params = jax.tree_util.tree_map(lambda new, old: jnp.where(do_refit, new, old),
                                            fitted, state.params)
        else:
            params, rejected = state.params, jnp.zeros((), bool)
        # The model kept after a rejection was admitted at an earlier state; re-checked here, a
        # model that is not admissible at this state does not plan (the last input is held).
        admitted = jnp.ones((), bool)
        if admissible is not None:
            admitted = do_refit | admissible(params, x_safe, state.u_last)

        # 3a. initial phase: a uniform random input in the box (or the fixed initial input).
        key, sub = jax.random.split(state.key)
        u_initial = jax.random.uniform(sub, (m,), dtype, u_lo, u_hi) if fixed_initial is None else fixed_initial

        # 3b. MPC toward r_{t+1..t+H} with the refreshed model.
        r = reference_window(state.reference, state.t, horizon)
        reference_ok = jnp.all(jnp.isfinite(r))
        r_safe = jnp.where(reference_ok, r, 0.0)
        initial = state.t < M
        contact = state.contact
        if limited:
            direction = jnp.sign(state.reference[-1] - state.reference[0])
            r_now = state.reference[jnp.clip(state.t, 0, state.reference.shape[0] - 1)]
            trails = observed & ~initial & (direction * (r_now - x_safe) > contact_lag)
            contact = jnp.where(jnp.isnan(contact) & trails, x_safe, contact)
            r_safe = contact_limited_reference(r_safe, contact, direction, indentation)
        aux = None if uncertainty is None else uncertainty.aux(params, window)
        sol = mpc.solve(params, x_safe, r_safe, state.u_last, shift_plan(state.plan), aux)
        model_ok = sol.finite

        use_mpc = ~initial & observed & reference_ok & model_ok & admitted
        u = jnp.where(initial & observed, u_initial, state.u_last)
        u = jnp.where(use_mpc, sol.U[0].astype(dtype), u)
        # Last line of defence: whatever happened above, emit a finite in-box input.
        u = jnp.clip(jnp.where(jnp.isfinite(u), u, safe), u_lo, u_hi)
        if mpc.trust_radius is None:
            plan = jnp.where(use_mpc, sol.U.astype(dtype), state.plan)
        else:
            # The trust region is centred on the warm start: after a step the MPC did not plan
            # (random phase, held input) that is the input actually applied, not a stale plan.
            plan = jnp.where(use_mpc, sol.U.astype(dtype), jnp.broadcast_to(u, (horizon, m)))

        mpc_step = ~initial & observed
        info = StepInfo(
            t=state.t, initial_phase=initial, held_input=~observed, refit_skipped=~do_refit, rejected_model=rejected,
            inadmissible_model=mpc_step & ~admitted,
            nonfinite_model=mpc_step & reference_ok & ~model_ok,
            infeasible_reference=mpc_step & ~reference_ok,
            cost=jnp.where(use_mpc, sol.cost, jnp.nan).astype(dtype),
            predicted=sol.X.astype(dtype), plan=sol.U.astype(dtype),
            window_count=window.count().astype(jnp.int32))
        new_state = OnlineMPCState(t=state.t + 1, key=key, buffer=buf, params=params, plan=plan,
                                   u_last=u, x_last=x_obs, reference=state.reference, contact=contact)
        return new_state, u, info

    return Controller(init=init, step=step)


def run_closed_loop(controller: Controller, dynamics, key: Array, x0: Array, steps: int):
    """Runs ``controller`` against a pure plant ``dynamics(x, u) -> x_next`` in one scan.

    The batch case of the benchmark and the tests: the observation at step ``k`` is the
    plant state ``x_k``; the input returned is applied for one period.

    Args:
      controller: a :class:`Controller`.
      dynamics: ``dynamics(x (n,), u (m,)) -> (n,)``, pure.
      key: PRNG key for ``controller.init``.
      x0: ``(n,)`` initial plant state.
      steps: number of periods (static).

    Returns:
      ``(X (steps + 1, n), U (steps, m), infos)`` with ``infos`` a :class:`StepInfo` whose
      leaves have a leading ``steps`` axis. Pure and jittable.
    """

    def _step(carry, _):
        cstate, x = carry
        cstate, u, info = controller.step(cstate, x)
        x_next = dynamics(x, u)
        return (cstate, x_next), (x_next, u, info)

    (_, _), (X, U, infos) = jax.lax.scan(_step, (controller.init(key), x0), None, length=steps)
    return jnp.concatenate([x0[None], X], axis=0), U, infos
