"""Process-level JAX runtime settings for the real-time shell (impure; call once, first).

A control step at 2 Hz is a few small jitted calls whose cost on a CPU is dominated not by
arithmetic but by the runtime around it. Two defaults of JAX's CPU backend hurt here:

* **asynchronous dispatch** hands every call to a worker thread and wakes the caller when it
  is done, a round trip of tens of microseconds on a busy or virtualised machine;
* **intra-op parallelism**: XLA splits a fusion over all cores once its output exceeds a few
  kilobytes (e.g. a step that returns a model's parameters), and waking the pool costs
  ~100-200 µs per call, more than the work itself.

:func:`low_latency` turns both off for this process: it pins the process to one core before
the backend starts (XLA sizes its pool from the affinity mask) and makes CPU dispatch
synchronous. Measured on the 2-core development VM (``experiments/bench_training_time.py``
runs both ways): a jitted ACD-EDMD fit + predict that returns the fitted parameters takes
0.6-1.0 ms per call by default and about 0.1-0.2 ms pinned.

The price: one core for everything in the process, so big batched work (an evaluation
sweep, a vmapped benchmark over thousands of windows) is better run with the default
settings in a separate process.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import jax

from koopjax.errors import ConfigError


class RuntimeSettings(NamedTuple):
    """What :func:`low_latency` did.

    Attributes:
      applied: whether the settings took effect (False: JAX's backend had already started).
      cpus: the CPUs the process is allowed to run on afterwards.
      synchronous: whether CPU dispatch is synchronous.
      note: one line for logs.
    """

    applied: bool
    cpus: tuple[int, ...]
    synchronous: bool
    note: str


def backend_started() -> bool:
    """Whether JAX has created its backends in this process (after which the thread pool and
    the dispatch mode are fixed)."""
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # private API moved: assume the worst
        return True


def low_latency(cpu: int | None = None, *, strict: bool = True) -> RuntimeSettings:
    """Pins this process to one core and makes JAX's CPU dispatch synchronous.

    Call it before the first JAX computation (before building the controller). It affects the
    whole process, threads started afterwards included.

    Args:
      cpu: the core to pin to (default: the lowest one this process may use now).
      strict: if JAX's backend has already started, raise (True) or leave everything as it
        is and say so in the returned note (False; e.g. inside a test or a notebook).

    Returns:
      :class:`RuntimeSettings`.

    Raises:
      ConfigError: ``cpu`` is not one this process may run on, or (``strict``) JAX's backend
        has already started in this process.
    """
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if backend_started():
        msg = ("koopjax.runtime.low_latency: JAX's backend has already started in this process, "
               "so its thread pool and dispatch mode are fixed; call it before the first JAX "
               "computation (restart the kernel/process)")
        if strict:
            raise ConfigError(msg)
        return RuntimeSettings(False, tuple(allowed), False,
                               "default runtime (JAX already started in this process)")
    if not allowed:  # no affinity API (macOS, Windows): synchronous dispatch only
        jax.config.update("jax_cpu_enable_async_dispatch", False)
        return RuntimeSettings(True, (), True, "synchronous dispatch (no CPU pinning on this OS)")
    core = allowed[0] if cpu is None else int(cpu)
    if core not in allowed:
        raise ConfigError(f"koopjax.runtime.low_latency: cpu={cpu} is not one this process may "
                          f"use {allowed}")
    os.sched_setaffinity(0, {core})
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    return RuntimeSettings(True, (core,), True,
                           f"low-latency runtime: pinned to CPU {core}, synchronous dispatch")
