"""Test-only stand-ins for the hardware-shell tests: a tiny first-order finger model and
trivial controllers (constant, proportional) standing in for the MPC."""

from __future__ import annotations

import time

import numpy as np

from koopjax.control.interface import Controller
from koopjax.hardware.emulators.rig import PhysicsSample

TIME_SCALE = 10.0  # 0.5 s sample period -> 0.05 s of the rig's clock

WAIT_S = 30.0  # wall-clock bound of wait_until: reached only when something is broken
# Replies come over real sockets and ptys, so their timeout is wall-clock. A reply that a busy
# machine delivers late must be retried, not become a fault: 3 attempts of 0.5 s each need 1.5 s
# of starvation to fail (0.1-0.2 s did fail under a CPU hog).
REPLY_TIMEOUT = 0.5


def wait_until(condition, timeout: float = WAIT_S, poll: float = 0.002) -> bool:
    """Polls ``condition()`` until it holds (True) or ``timeout`` wall seconds pass (False).

    For what another thread or process does at its own pace (a board's watchdog thread, a
    child process writing a log): the bound is generous, so a loaded machine only makes the
    wait longer, never the outcome different.
    """
    end = time.monotonic() + timeout
    while True:
        if condition():
            return True
        if time.monotonic() > end:
            return False
        time.sleep(poll)


class FirstOrderFingers:
    """Test-only physics: each finger's bend angle relaxes to ``gain * duty`` (pumping) or to
    0 (vented) with time constant ``tau``; tips on a circle of radius ``r`` at 120 degrees.
    Board 1 drives fingers 1 and 3, board 2 finger 2."""

    sample_time = 0.5

    def __init__(self, tau: float = 1.0, gain: float = 3.0, length: float = 90.0, radius: float = 40.0,
                 with_object: bool = True, grip_theta: float = 0.7):
        self.tau, self.gain, self.length, self.radius = tau, gain, length, radius
        self.with_object, self.grip_theta = with_object, grip_theta
        self.theta = np.zeros(3)
        self.lift = 0.0
        self.object_lift = 0.0
        self.history: list[np.ndarray] = []
        self.moves: list[tuple[str, float]] = []

    def tips(self) -> np.ndarray:
        ang = np.deg2rad([90.0, 210.0, 330.0])
        radial = self.radius - self.length * np.sin(self.theta)
        return np.stack([radial * np.cos(ang), radial * np.sin(ang), -self.length * np.cos(self.theta)], 1).reshape(-1)

    def advance(self, duty, valves) -> PhysicsSample:
        d = np.asarray(duty, float)[[0, 1, 0]]
        blowing = np.array([v == "BLOW" for v in valves])[[0, 1, 0]]
        target = np.where(blowing & (d > 0), self.gain * d, 0.0)
        a = np.exp(-self.sample_time / self.tau)
        self.theta = a * self.theta + (1 - a) * target
        if self.theta.min() < self.grip_theta:
            self.object_lift = 0.0  # an open hand drops the object
        self.history.append(np.asarray(duty, float).copy())
        return self.current()

    def current(self) -> PhysicsSample:
        obj = np.array([0.0, 0.0, 50.0 + self.object_lift]) if self.with_object else None
        return PhysicsSample(self.tips(), 40.0 * self.theta[[0, 1]], 250.0 + self.lift, obj)

    def arm_moved(self, phase, lift_mm):
        self.moves.append((phase, lift_mm))
        if phase == "pre_grasp":
            self.theta = np.zeros(3)  # a new trial starts with the fingers at rest
        self.lift = lift_mm
        self.object_lift = lift_mm if self.theta.min() >= self.grip_theta else 0.0


def constant_controller(u=(0.27, 0.30)) -> Controller:
    import jax.numpy as jnp

    u = jnp.asarray(u)
    return Controller(init=lambda key: jnp.zeros(()),
                      step=lambda s, x: (s + 1, u.astype(x.dtype), {"k": s}))


def proportional_controller(z_ref: float = -80.0, gain: float = 0.01) -> Controller:
    """u = clip(0.275 + gain * (z_mean - z_ref)); occluded (NaN) tips are ignored."""
    import jax.numpy as jnp

    def step(state, x):
        z = x.reshape(3, 3)[:, 2]
        ok = jnp.isfinite(z)
        zm = jnp.where(ok.any(), jnp.sum(jnp.where(ok, z, 0.0)) / jnp.maximum(ok.sum(), 1), z_ref)
        u = jnp.clip(0.275 + gain * (zm - z_ref), 0.20, 0.35)
        return state, jnp.stack([u, u]).astype(x.dtype), {"z_mean": zm}

    return Controller(init=lambda key: jnp.zeros(()), step=step)


