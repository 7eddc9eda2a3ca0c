"""One-layer LSTM baseline (paper §V-B: 20 hidden units), refit on every window (pure JAX).

The network is written with ``flax.linen`` (one LSTM layer with the four gates in a fused
kernel, then a linear read-out, see ``_LstmNet``): linen modules are stateless descriptions whose parameters are a plain pytree, which
is what crosses ``jit``/``vmap``/``lax.scan`` here; nothing mutable is kept.

Per window, the pairs ``(x_m, u_m) -> x_{m+1}`` are read as one sequence in row order (rows are
expected in time order; rows of weight 0 are skipped: the recurrent state is carried over
them unchanged and they add nothing to the loss). At each step the cell sees the standardised
``[x_m, u_m]`` and the read-out predicts the standardised increment ``x_{m+1} - x_m``
(``target="increment"``, default) or the next state (``target="state"``). Standardisation uses
the window's weighted means and standard deviations, with floors so that constant inputs and
tiny windows stay finite.

Training: full-batch ``optax.adam`` for a fixed number of steps in ``lax.scan`` on the
weighted mean squared error, from the fixed initial weights of the closed-over seed
(``warm_start=False``, every window trained afresh as in the paper) or from the previous
window's weights (``warm_start=True``). After training the network is run once more over the
window; its final recurrent state is stored, and ``predict(params, x, u)`` takes one LSTM step
from it. ``predict`` is therefore a one-step model conditioned on the window (the same
recurrent state serves every call, e.g. every step of an MPC horizon).

Warm start (beyond the paper) changes what is learnt, not the cost: a step costs the same
number of Adam iterations either way. In ``experiments/bench_training_time.py`` on the
synthetic trajectory it roughly halved the one-step online MSE at ``N_T = 10`` and made it
slightly worse at ``N_T = 5``; the weights then carry information from earlier windows, so the
model is no longer a pure function of the current window.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from koopjax.errors import ConfigError
from koopjax.estimators.base import Estimator, Window
from koopjax.models._weighted import normalized_weights, weighted_moments

Array = jax.Array

TARGETS = ("increment", "state")


class _LstmNet(nn.Module):
    """One LSTM layer and a linear read-out over a sequence: ``(carry, Z, active) -> (carry, Y)``.

    Standard LSTM equations with gates ``[i, f, g, o]`` in one fused kernel. The input
    projection ``Z W_in`` does not depend on the recurrence, so it is one matrix product for
    the whole window and the scan only carries ``h W_h``: the fewer tiny operations per time
    step, the faster small windows train on a CPU. Rows with ``active = False`` leave the
    recurrent state unchanged.
    """

    hidden: int
    out: int
    unroll: bool = False

    @nn.compact
    def __call__(self, carry, Z, active):
        H, dtype = self.hidden, Z.dtype
        W_in = self.param("W_in", nn.initializers.lecun_normal(), (Z.shape[-1], 4 * H), dtype)
        W_h = self.param("W_h", nn.initializers.orthogonal(), (H, 4 * H), dtype)
        b = self.param("b", nn.initializers.zeros, (4 * H,), dtype)
        W_out = self.param("W_out", nn.initializers.lecun_normal(), (H, self.out), dtype)
        b_out = self.param("b_out", nn.initializers.zeros, (self.out,), dtype)
        P = Z @ W_in + b[None, :]                                  # (C, 4H)

        def _step(carry, inp):
            p, a = inp
            c, h = carry
            i, f, g, o = jnp.split(p + h @ W_h, 4)
            c_new = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
            h_new = jax.nn.sigmoid(o) * jnp.tanh(c_new)
            return (jnp.where(a, c_new, c), jnp.where(a, h_new, h)), h_new

        carry, Hs = jax.lax.scan(_step, carry, (P, active), unroll=self.unroll)
        return carry, Hs @ W_out + b_out[None, :]


class LstmParams(NamedTuple):
    """A window-trained LSTM.

    Attributes:
      net: flax parameter pytree of the trained network.
      net_init: the initial weights drawn from the estimator's seed (cold starts restart here).
      x_mean, x_scale: ``(n,)`` state standardisation (window statistics).
      u_mean, u_scale: ``(m,)`` input standardisation.
      y_scale: ``(n,)`` scale of the standardised target (increments or states).
      carry: ``(c, h)``, each ``(hidden,)``: the recurrent state after the window.
      count: ``()`` number of pairs used; 0 means ``predict`` returns ``x`` unchanged.
      losses: ``(num_steps + 1,)`` training loss before each Adam step and after the last
        (weighted mean squared error in standardised units), for diagnostics.
    """

    net: Any
    net_init: Any
    x_mean: Array
    x_scale: Array
    u_mean: Array
    u_scale: Array
    y_scale: Array
    carry: tuple[Array, Array]
    count: Array
    losses: Array


def _floored_scale(std: Array, mean: Array, rel: float = 1e-3) -> Array:
    # a floor relative to the magnitude keeps constant columns from dividing by ~0
    return jnp.maximum(std, rel * jnp.maximum(jnp.abs(mean), 1.0))


def lstm_estimator(*, hidden: int = 20, num_steps: int = 100, learning_rate: float = 1e-2,
                   seed: int = 0, warm_start: bool = False, target: str = "increment",
                   unroll: bool = False) -> Estimator:
    """LSTM baseline as an :class:`~koopjax.estimators.base.Estimator`.

    Args:
      hidden: LSTM hidden units (paper: 20, one layer).
      num_steps: fixed number of Adam steps per window (static).
      learning_rate: Adam step size.
      seed: seed of the initial weights (explicit; the same for every window on a cold start).
      warm_start: start training from ``params_prev.net`` instead of the seed's weights.
      target: ``"increment"`` (default) predicts ``x_{t+1} - x_t``; ``"state"`` predicts
        ``x_{t+1}`` directly, as the paper's network does.
      unroll: unroll the recurrence over the window (static; on a CPU not unrolling measured
        as fast or faster for windows of up to 10 pairs).

    Returns:
      ``Estimator(init, fit, predict)`` with :class:`LstmParams`. Pure; jit ``fit``/``predict``.

    Raises:
      ConfigError: on an unknown ``target`` or non-positive sizes.
    """
    if target not in TARGETS:
        raise ConfigError(f"lstm_estimator: target must be one of {TARGETS}; got {target!r}")
    if hidden < 1 or num_steps < 0:
        raise ConfigError(f"lstm_estimator: need hidden >= 1 and num_steps >= 0; "
                          f"got hidden={hidden}, num_steps={num_steps}")
    optimizer = optax.adam(learning_rate)

    def _net(n: int) -> _LstmNet:
        return _LstmNet(hidden=hidden, out=n, unroll=unroll)

    def _zero_carry(dtype):
        return (jnp.zeros((hidden,), dtype), jnp.zeros((hidden,), dtype))

    def init(window: Window) -> LstmParams:
        n, m = window.X.shape[-1], window.U.shape[-1]
        dtype = window.X.dtype
        net = _net(n).init(jax.random.key(seed), _zero_carry(dtype),
                           jnp.zeros((1, n + m), dtype), jnp.ones((1,), bool))
        return LstmParams(net, net, jnp.zeros((n,), dtype), jnp.ones((n,), dtype),
                          jnp.zeros((m,), dtype), jnp.ones((m,), dtype), jnp.ones((n,), dtype),
                          _zero_carry(dtype), jnp.zeros((), jnp.int32),
                          jnp.zeros((num_steps + 1,), dtype))

    def _run(module, net, Z, active, carry0):
        return module.apply(net, carry0, Z, active)

    def fit(params: LstmParams, window: Window) -> LstmParams:
        X, U, Xn = window.X, window.U, window.X_next
        n = X.shape[-1]
        dtype = X.dtype
        module = _net(n)
        wn = normalized_weights(window.weights.astype(dtype))
        active = window.weights > 0
        x_mean, x_std, _ = weighted_moments(X, wn)
        u_mean, u_std, _ = weighted_moments(U, wn)
        x_scale = _floored_scale(x_std, x_mean)
        u_scale = _floored_scale(u_std, u_mean)
        if target == "increment":
            D = Xn - X
            _, d_std, _ = weighted_moments(D, wn)
            y_scale = jnp.maximum(d_std, 1e-2 * x_scale)
            Y = D / y_scale[None, :]
        else:
            y_scale = x_scale
            Y = (Xn - x_mean[None, :]) / x_scale[None, :]
        Z = jnp.concatenate([(X - x_mean[None, :]) / x_scale[None, :],
                             (U - u_mean[None, :]) / u_scale[None, :]], axis=-1)
        Z = jnp.where(active[:, None], Z, 0.0)
        Y = jnp.where(active[:, None], Y, 0.0)
        carry0 = _zero_carry(dtype)

        def _loss(Yhat):
            return jnp.sum(wn[:, None] * (Yhat - Y) ** 2) / n

        def loss_fn(net):
            return _loss(_run(module, net, Z, active, carry0)[1])

        net0 = params.net if warm_start else params.net_init

        def _train_step(state, _):
            net, opt_state = state
            loss, grads = jax.value_and_grad(loss_fn)(net)
            updates, opt_state = optimizer.update(grads, opt_state, net)
            return (optax.apply_updates(net, updates), opt_state), loss

        (net, _), losses = jax.lax.scan(_train_step, (net0, optimizer.init(net0)), None,
                                        length=num_steps)
        carry, Yhat = _run(module, net, Z, active, carry0)
        losses = jnp.concatenate([losses, _loss(Yhat)[None]])
        return LstmParams(net, params.net_init, x_mean, x_scale, u_mean, u_scale, y_scale,
                          carry, window.count().astype(jnp.int32), losses)

    def predict(params: LstmParams, x: Array, u: Array) -> Array:
        n = x.shape[-1]
        z = jnp.concatenate([(x - params.x_mean) / params.x_scale,
                             (u - params.u_mean) / params.u_scale], axis=-1)
        _, y = _net(n).apply(params.net, params.carry, z[None], jnp.ones((1,), bool))
        y = y[0]
        if target == "increment":
            x_next = x + y * params.y_scale
        else:
            x_next = params.x_mean + y * params.x_scale
        return jnp.where(params.count > 0, x_next, x)

    return Estimator(init, fit, predict)

