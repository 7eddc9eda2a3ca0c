"""The safe run loop: a jitted controller driving any plant at its sample rate.

Not jittable: this is the impure shell around the pure controller step.

Order of events in :func:`run_trial`:

1. the controller step is jitted, traced and run twice on a dummy observation of the real
   shape and dtype (compile + warm-up) *before the plant is reset*, so no pump is enabled
   until the control step is ready (and a retrace later would show in ``RunResult.traces``);
   a :class:`WarmController` passed in instead (``koopjax run`` warms up once for all its
   trials) is reused as it is, from a fresh ``init(key)``;
2. ``plant.reset()``; a :class:`~koopjax.data.dataset.TrialWriter` opens the trial;
3. every sample: controller step -> ``u_k`` clamped by the plant (``plant.clamp_duty``, the
   duty that will actually be applied) -> the row ``(t_k, x_k, u_k)`` is written and flushed
   *before* ``u_k`` is sent -> ``plant.step(u_k)`` (on the rig this holds the 2 Hz clock);
   a per-step shell record (pressures, timings, deadline flag, controller info) goes to
   ``<log_dir>/shell/<trial>.jsonl``, flushed too;
4. optionally the lift test: on a plant whose ``lift_test`` takes ``record`` (the rig), every
   lift, settle, hold and lowering sample goes to the shell log as it is measured
   (``{"lift": phase, "t", "tips", "duty", "pressures", "plant"}``), then the outcome
   (``{"lift_outcome": {...}}``);
5. always, whatever happened (exception, SIGINT/SIGTERM, watchdog expiry, stale mocap,
   serial loss, a controller that raised or returned a non-finite input):
   ``plant.safe_stop()`` (pumps off, vent; a further SIGINT/SIGTERM is held off until it
   returns), the logs are closed, and a fault is re-raised as :class:`RunAborted` naming the
   step, the cause and where the log is (and a ``{"fault": ...}`` record ends the shell log).
   A board whose STOP was not confirmed is logged (``{"unconfirmed_stops": [...]}``) and
   raises :class:`RunAborted` even after a trial that ran normally.

The shell log's records: control steps carry ``"k"``; lift samples ``"lift"``; then at most
one ``"lift_outcome"``, the driver's counters (``"driver"``: per board commands, retries,
garbage, stale replies, timeouts; ``"clamped_steps"``; ``"controller_traces"``, 1 unless the
step recompiled) on a plant that has them, at most one ``"unconfirmed_stops"`` and at most
one ``"fault"`` (with the phase it struck in, the rows logged and ``"wall_s"``; the shell log
is opened before the plant's reset, so a pre-flight fault is recorded too). The driver's
counters are those of this trial. Step and lift records carry ``"t"`` (the sample's time since the trial's
start, s: the end of that step's period, so step ``k``'s ``"t"`` is the time of the trial CSV's
row ``k + 1`` while its input is row ``k``'s; its ``"pressures"`` are the boards' replies to the
step's command, read at the start of the period), ``"wall_s"`` (Unix time when the record
was written, to line the log up with other recordings) and ``"plant"``, the plant's sample info
(on the rig: ``"frame"``, the NatNet frame number; ``"frames_lost"``; ``"object_height_mm"``,
null untracked; ``"arm"``, where the arm was when the sample was taken: ``"pre_grasp"`` for the
control steps, ``"lifting"`` for the ``"lift"`` samples, ``"lifted"`` for ``"settle"`` and
``"hold"``, ``"lowering"`` for ``"lower"``).
"""

from __future__ import annotations

import inspect
import json
import math
import pathlib
import signal
import threading
import time
from typing import TYPE_CHECKING, Any, Callable, NamedTuple

import numpy as np

from koopjax.errors import SafetyError
from koopjax.plants.interface import GraspOutcome

if TYPE_CHECKING:   # the run loop takes any controller; the control layer is imported where one is built
    from koopjax.control.interface import Controller


class RunResult(NamedTuple):
    """What a trial did.

    Attributes:
      trial: trial name; log_dir: dataset directory it was written to.
      steps: inputs applied; rows: rows in the trial CSV.
      deadline_misses: samples whose tick had passed before the step started.
      warmup_s: compile + warm-up time of the controller, seconds.
      warmup_end: ``time.monotonic()`` when the warm-up finished (before any pump).
      traces: how many times the controller step was traced (1 when nothing recompiled).
      controller_ms, shell_ms: ``(mean, max)`` per-step times, milliseconds (shell = plant
        I/O + logging, without the sample-clock sleep).
      outcome: the lift-test outcome, if one ran.
      fault: message of the fault that ended the trial, or ``None``.
      unconfirmed_stops: boards whose STOP could not be confirmed (watchdog covers them).
      clamped_steps: steps whose controller input the plant clamped into its duty box.
    """

    trial: str
    log_dir: pathlib.Path
    steps: int
    rows: int
    deadline_misses: int
    warmup_s: float
    warmup_end: float
    traces: int
    controller_ms: tuple
    shell_ms: tuple
    outcome: GraspOutcome | None
    fault: str | None
    unconfirmed_stops: list
    clamped_steps: int = 0


class RunAborted(SafetyError):
    """The run loop stopped on a fault; the plant was driven to the safe state first.

    Attributes:
      result: the :class:`RunResult` up to the fault.
    """

    def __init__(self, message: str, result: RunResult):
        super().__init__(message)
        self.result = result


class WarmController(NamedTuple):
    """A compiled controller ready to run: ``step`` jitted, ``state`` after the warm-up.

    Pass it to :func:`run_trial` in place of the controller to run several trials on one
    compilation: each trial starts from ``init(key)`` of its own key, and ``traces`` keeps
    counting across them (1 when nothing recompiled).
    """

    step: Callable
    state: Any
    dtype: Any
    warmup_s: float
    traces: Callable[[], int]
    init: Callable[[Any], Any]


def warm_up(controller, key, state_dim: int, *, jit: bool = True) -> WarmController:
    """Compiles the controller step and runs it twice on a zero observation.

    Args:
      controller: a :class:`koopjax.control.interface.Controller`.
      key: ``jax.random`` key for ``controller.init``.
      state_dim: length of the observation ``x_obs``.
      jit: jit the step (False only to debug a controller).

    Returns:
      The warmed controller; ``state`` is a fresh ``init(key)`` (the warm-up calls do not leak
      into the trial).

    Raises:
      SafetyError: the step fails, or returns a non-finite input, on the dummy observation.
    """
    import jax
    import jax.numpy as jnp

    count = [0]

    def counted(state, x):
        count[0] += 1
        return controller.step(state, x)

    step = jax.jit(counted) if jit else counted
    dtype = jnp.zeros(()).dtype  # float32 unless x64 is on: the dtype every real sample gets
    t0 = time.perf_counter()
    try:
        state = controller.init(key)
        x = jnp.zeros((state_dim,), dtype)
        for _ in range(2):
            s, u, _ = step(state, x)
            jax.block_until_ready(u)
    except Exception as err:
        raise SafetyError(f"controller failed during compile/warm-up, before any pump was enabled: {err!r}") from err
    if not np.all(np.isfinite(np.asarray(u))):
        raise SafetyError(f"controller returned a non-finite input {np.asarray(u)} on the warm-up "
                          "observation; fix the controller before running a plant")
    return WarmController(step, controller.init(key), dtype, time.perf_counter() - t0, lambda: count[0],
                          controller.init)


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if hasattr(value, "_asdict"):
        return {k: _jsonable(v) for k, v in value._asdict().items()}
    arr = np.asarray(value)
    if arr.dtype.kind in "biuf":
        out = arr.tolist()
        if isinstance(out, float) and not math.isfinite(out):
            return None
        return out
    return str(value)


def _driver_counts(stats) -> dict | None:
    """A copy of the plant's driver counters now (``None`` on a plant without them, or if they fail)."""
    if stats is None:
        return None
    try:
        return {board: dict(c) for board, c in stats().items()}
    except Exception:  # noqa: BLE001 - counters are diagnostics: never a reason to stop
        return None


def _counts_since(now: dict | None, before: dict | None) -> dict | None:
    """Per-board counters accumulated since ``before`` (the driver's counters span the whole run)."""
    if now is None or before is None:
        return now
    return {board: {k: v - before.get(board, {}).get(k, 0) for k, v in c.items()} for board, c in now.items()}


class _Signals:
    """SIGINT/SIGTERM -> KeyboardInterrupt while a trial runs (main thread only).

    The handler raises where the main thread happens to be. If that is inside code that drops
    exceptions (a garbage-collection callback: JAX's prints ``Exception ignored in:
    _xla_gc_callback``), the interrupt would be lost and the trial go on; every signal is
    therefore also kept in ``received``, and :meth:`check` (called once per step) raises for
    one that was swallowed.
    """

    def __enter__(self):
        self._old = {}
        self.received: list[str] = []
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.getsignal(sig)
                signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame):
        self.received.append(signal.Signals(signum).name)
        raise KeyboardInterrupt(signal.Signals(signum).name)

    def check(self) -> None:
        """Raises ``KeyboardInterrupt`` if a signal arrived whose exception was dropped on the way."""
        if self.received:
            raise KeyboardInterrupt(self.received[0])

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


class SignalShield(_Signals):
    """SIGINT/SIGTERM are held off (counted in ``held``, not raised) while the pumps are being stopped.

    A second Ctrl-C during :meth:`safe_stop` would otherwise interrupt it half-way: one board
    stopped, the other still pumping until its watchdog, and no fault record in the log.
    """

    def __enter__(self):
        self.held = []
        return super().__enter__()

    def _handle(self, signum, _frame):
        self.held.append(signal.Signals(signum).name)


def run_trial(plant, controller, *, steps: int, log_dir, trial: str, key=None, metadata: dict | None = None,
              lift: bool = False, hold_s: float = 3.0, jit: bool = True, object_id: int | None = None,
              plate: str = "symmetric", seed: int = 0,
              progress: Callable[[int, Any], None] | None = None) -> RunResult:
    """Runs one closed-loop trial on ``plant``, safely.

    Args:
      plant: any :class:`koopjax.plants.interface.Plant`.
      controller: a :class:`koopjax.control.interface.Controller` (compiled and warmed up here),
        or a :class:`WarmController` from :func:`warm_up` (already compiled: its step is reused,
        from a fresh ``init(key)``, and the trial's ``controller_warmup_s`` is 0).
      steps: number of inputs to apply (the trial logs ``steps + 1`` samples).
      log_dir: dataset directory (created; may already hold other trials).
      trial: trial name (CSV stem).
      key: ``jax.random`` key for the controller (default ``PRNGKey(seed)``).
      metadata: extra per-trial metadata for ``dataset.json``.
      lift: run the lift test after the last step, holding the last input.
      hold_s: hold time of the lift test, seconds.
      jit: jit the controller step.
      object_id, plate, seed: passed to ``plant.reset``.
      progress: called as ``progress(k, observation)`` after every step.

    Returns:
      The :class:`RunResult` of a trial that ended normally.

    Raises:
      RunAborted: any fault (the plant is stopped and vented first; ``err.result`` has the
        counts up to the fault and the log holds every sample measured before it).
      SafetyError: the controller failed its warm-up (nothing was enabled).
    """
    import jax

    from koopjax.data.dataset import TrialWriter

    log_dir = pathlib.Path(log_dir)
    key = jax.random.PRNGKey(seed) if key is None else key
    n = len(plant.state_names)
    if isinstance(controller, WarmController):
        warm = controller._replace(state=controller.init(key), warmup_s=0.0)
    else:
        warm = warm_up(controller, key, n, jit=jit)
    warmup_end = time.monotonic()
    state = warm.state
    writer = shell = None
    k = rows = misses = clamped = 0
    ctrl_ms: list[float] = []
    shell_ms: list[float] = []
    outcome = None
    fault = None
    unconfirmed: list = []
    phase = "reset"
    u = np.full(len(plant.input_names), np.nan)
    stats = getattr(plant, "driver_stats", None)
    stats0 = None
    try:
        with _Signals() as signals:
            # The shell log opens first, so a fault at the reset (the pre-flight) is on disk too.
            (log_dir / "shell").mkdir(parents=True, exist_ok=True)
            shell = open(log_dir / "shell" / f"{trial}.jsonl", "w", encoding="utf-8")
            stats0 = _driver_counts(stats)
            obs = plant.reset(object_id=object_id, plate=plate, seed=seed)
            meta = {"object": object_id, "plate": plate, "loaded": object_id is not None,
                    "source": type(plant).__name__, "controller_warmup_s": warm.warmup_s, **(metadata or {})}
            writer = TrialWriter(log_dir, trial, state_names=plant.state_names, input_names=plant.input_names,
                                 sample_time=plant.sample_time, trial_metadata=meta,
                                 dataset_metadata={"source": "koopjax run"})
            for k in range(steps):
                phase = f"step {k}"
                t_c = time.perf_counter()
                x = np.asarray(obs.tips, dtype=warm.dtype)
                try:
                    state, u, info = warm.step(state, x)
                    u = np.asarray(u, dtype=float)
                except Exception as err:
                    raise SafetyError(f"controller raised {err!r}") from err
                t_l = time.perf_counter()
                ctrl_ms.append((t_l - t_c) * 1e3)
                if u.shape != (len(plant.input_names),) or not np.all(np.isfinite(u)):
                    raise SafetyError(f"controller returned input {u} (must be finite, shape "
                                      f"({len(plant.input_names)},))")
                u_raw = u
                clamp = getattr(plant, "clamp_duty", None)
                if clamp is not None:
                    u = np.asarray(clamp(u), dtype=float)
                    clamped += int(np.any(np.abs(u - u_raw) > 5e-4))
                writer.append(obs.t, obs.tips, u)
                rows += 1
                log_s = time.perf_counter() - t_l
                obs = plant.step(u)
                signals.check()   # a Ctrl-C that code in the step swallowed stops the trial here
                missed = bool(obs.info.get("deadline_missed", False))
                misses += missed
                io_s = getattr(plant, "io_time", 0.0)
                shell_ms.append((log_s + io_s) * 1e3)
                record = {"k": k, "t": obs.t, "wall_s": time.time(), "u_controller": u_raw.tolist(),
                          "duty": _jsonable(obs.duty),
                          "pressures": _jsonable(obs.pressures), "deadline_missed": missed,
                          "controller_ms": ctrl_ms[-1], "shell_ms": shell_ms[-1],
                          "info": _jsonable(info), "plant": _jsonable({a: b for a, b in obs.info.items()
                                                                       if a != "deadline_missed"})}
                shell.write(json.dumps(record) + "\n")
                shell.flush()
                if progress is not None:
                    progress(k, obs)
            k = steps
            phase = "final sample"
            writer.append(obs.t, obs.tips, None)
            rows += 1
            if lift:
                phase = "lift test"
                if not np.all(np.isfinite(u)):
                    raise SafetyError("the lift test holds the last input: run at least one step first")
                if "record" in inspect.signature(plant.lift_test).parameters:
                    def record(lift_phase, sample):  # every lift and hold sample, flushed as it comes
                        shell.write(json.dumps({"lift": lift_phase, "t": sample.t, "wall_s": time.time(),
                                                "tips": _jsonable(sample.tips),
                                                "duty": _jsonable(sample.duty),
                                                "pressures": _jsonable(sample.pressures),
                                                "plant": _jsonable(sample.info)}) + "\n")
                        shell.flush()

                    outcome = plant.lift_test(np.asarray(u), hold_s=hold_s, record=record)
                else:   # a plant that judges the lift internally (the simulator)
                    outcome = plant.lift_test(np.asarray(u), hold_s=hold_s)
                signals.check()
                shell.write(json.dumps({"lift_outcome": _jsonable(outcome._asdict())}) + "\n")
                shell.flush()
    except KeyboardInterrupt as err:
        fault = f"interrupted ({err.args[0] if err.args else 'SIGINT'}) at {phase}"
    except Exception as err:  # noqa: BLE001 - every fault ends in the safe state
        fault = f"{type(err).__name__} at {phase}: {err}"
    finally:
        with SignalShield() as shield:
            try:
                unconfirmed = plant.safe_stop() or []
            except Exception as err:  # noqa: BLE001 - a plant's safe_stop should never raise; report it
                unconfirmed = [f"safe_stop raised {err!r}"]
            if shield.held:
                fault = (fault or "interrupted") + (f" ({' and '.join(shield.held)} during the stop held off "
                                                    "until the pumps were stopped)")
            if writer is not None:
                writer.close()
            if shell is not None:
                if stats is not None:
                    try:
                        shell.write(json.dumps({"driver": _jsonable(_counts_since(_driver_counts(stats), stats0)),
                                                "clamped_steps": clamped, "controller_traces": warm.traces()}) + "\n")
                    except Exception:  # noqa: BLE001 - the counters must not hide the fault below
                        pass
                if unconfirmed:
                    shell.write(json.dumps({"unconfirmed_stops": [str(m) for m in unconfirmed]}) + "\n")
                if fault is not None:
                    shell.write(json.dumps({"fault": fault, "phase": phase, "rows": rows, "wall_s": time.time()})
                                + "\n")
                shell.close()

    def _stats(v):
        return (float(np.mean(v)), float(np.max(v))) if v else (float("nan"), float("nan"))

    result = RunResult(trial, log_dir, k, rows, misses, warm.warmup_s, warmup_end, warm.traces(),
                       _stats(ctrl_ms), _stats(shell_ms), outcome, fault, list(unconfirmed), clamped)
    if fault is not None:
        stopped = "pumps stopped and vented" if not unconfirmed else "STOP NOT CONFIRMED on: " + "; ".join(unconfirmed)
        where = (f"{rows} samples logged in {log_dir / (trial + '.csv')}" if writer is not None else
                 f"no sample was logged (the fault came before the first); the fault is in "
                 f"{log_dir / 'shell' / (trial + '.jsonl')}")
        raise RunAborted(f"run stopped: {fault}. {stopped}; {where}", result)
    if unconfirmed:   # the trial ran, but a board may still be pumping until its watchdog stops it
        raise RunAborted(f"trial {trial} ended, but STOP NOT CONFIRMED on: {'; '.join(unconfirmed)}. Check that "
                         f"board before going on (its firmware watchdog stops the pumps); {rows} samples logged "
                         f"in {log_dir / (trial + '.csv')}", result)
    return result


def hold_duty_controller(duty) -> "Controller":
    """A controller that applies the same duty at every step (rig bring-up, constant-PWM sets).

    Args:
      duty: ``(m,)`` duties, fractions.

    Returns:
      A pure :class:`koopjax.control.interface.Controller`; its state counts steps.
    """
    import jax.numpy as jnp

    from koopjax.control.interface import Controller

    u = jnp.asarray(duty)

    def step(state, x_obs):
        return state + 1, u.astype(x_obs.dtype), ()

    return Controller(init=lambda key: jnp.zeros((), jnp.int32), step=step)
