"""Batched simulated trials on several threads (MuJoCo releases the GIL while it steps).

A trial is described by a :class:`TrialSpec` (object, plate, seed, the duty sequence, pump
modes, an optional lift test) and run by :func:`run_trial` on one :class:`GripperSim`;
:func:`run_trials` spreads a list of specs over ``threads`` workers, each with its own
simulator, and returns the results in the order of the specs. A trial depends only on its
spec, so results are identical whatever the number of threads.

Not jittable: runs a physics engine.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, NamedTuple, Sequence

import numpy as np

from koopjax.data.dataset import Trial
from koopjax.plants.interface import GraspOutcome
from koopjax.plants.params import SimParams
from koopjax.plants.sim import GripperSim


class TrialSpec(NamedTuple):
    """One simulated trial.

    Attributes:
      name: trial name (CSV file stem).
      duties: ``(T, 2)`` duty fractions applied from sample ``k`` to ``k + 1``.
      object_id: 1..6 or None (unloaded).
      plate: ``"symmetric"`` | ``"asymmetric"``.
      seed: trial seed (placement, noise, occlusion).
      modes: pump mode of each board during the trial (see :data:`koopjax.plants.sim.MODES`).
      initial_pressure_kpa: ``(2,)`` board pressures at the start, or None (atmospheric).
      lift: run the lift test after the last sample, with the last duties.
      hold_s: hold time of the lift test, seconds.
      metadata: extra per-trial metadata for the dataset.
    """

    name: str
    duties: np.ndarray
    object_id: int | None = None
    plate: str = "symmetric"
    seed: int = 0
    modes: tuple = ("pressurise", "pressurise")
    initial_pressure_kpa: tuple | None = None
    lift: bool = False
    hold_s: float = 3.0
    metadata: dict = {}


class TrialResult(NamedTuple):
    """What one simulated trial produced.

    Attributes:
      trial: the logged :class:`Trial` (mocap tips with noise/occlusion, duties).
      tips_true: ``(T+1, 9)`` noise-free tips, mm.
      pressures: ``(T+1, 2)`` noise-free board pressures, kPa.
      outcome: :class:`GraspOutcome` of the lift test, or None.
      lift_trace: ``(K, 3)`` rows ``(t_s, plate_mm, object_mm)`` of the lift, or None.
    """

    trial: Trial
    tips_true: np.ndarray
    pressures: np.ndarray
    outcome: GraspOutcome | None
    lift_trace: np.ndarray | None


def run_trial(sim: GripperSim, spec: TrialSpec) -> TrialResult:
    """Runs one trial on ``sim`` (reset, ``T`` steps, optional lift test).

    Returns:
      :class:`TrialResult` with ``T + 1`` rows (the last row's input is NaN).
    """
    duties = np.asarray(spec.duties, dtype=float)
    obs = sim.reset(object_id=spec.object_id, plate=spec.plate, seed=spec.seed,
                    initial_pressure_kpa=spec.initial_pressure_kpa)
    sim.set_mode(spec.modes)
    T = duties.shape[0]
    t = np.empty(T + 1)
    X = np.empty((T + 1, 9))
    truth = np.empty((T + 1, 9))
    P = np.empty((T + 1, 2))
    U = np.full((T + 1, 2), np.nan)

    def record(k, o):
        t[k], X[k], truth[k], P[k] = o.t, o.tips, o.info["tips_true"], o.info["pressures_true"]

    record(0, obs)
    for k in range(T):
        obs = sim.step(duties[k])
        U[k] = obs.duty  # the duty actually applied (after clamping)
        record(k + 1, obs)
    outcome = trace = None
    if spec.lift and spec.object_id is not None:
        outcome = sim.lift_test(duties[-1], hold_s=spec.hold_s)
        trace = sim.last_lift_trace
    obj = sim.objects[spec.object_id] if spec.object_id is not None else None
    meta = {"object": spec.object_id, "object_name": obj.name if obj else None, "plate": spec.plate,
            "loaded": spec.object_id is not None, "source": "simulator", "seed": int(spec.seed),
            "modes": list(spec.modes)}
    if outcome is not None:
        meta["grasp"] = outcome._asdict()
    meta.update(spec.metadata)
    sim.safe_stop()
    return TrialResult(Trial(spec.name, t, X, U, meta), truth, P, outcome, trace)


def run_trials(specs: Sequence[TrialSpec], *, threads: int = 2, params: SimParams | None = None,
               sim_kwargs: dict | None = None,
               progress_fn: Callable[[int, int], None] | None = None) -> list:
    """Runs ``specs`` on ``threads`` worker threads, one :class:`GripperSim` per thread.

    Args:
      specs: the trials.
      threads: number of worker threads (2 uses both cores of a small machine).
      params: simulator parameters shared by all trials.
      sim_kwargs: extra keyword arguments of :class:`GripperSim` (noise, occlusion, objects).
      progress_fn: called as ``progress_fn(done, total)`` after each trial.

    Returns:
      List of :class:`TrialResult`, in the order of ``specs``.
    """
    local = threading.local()
    lock = threading.Lock()
    done = [0]

    def work(spec):
        if not hasattr(local, "sim"):
            local.sim = GripperSim(params, **(sim_kwargs or {}))
        result = run_trial(local.sim, spec)
        if progress_fn is not None:
            with lock:
                done[0] += 1
                progress_fn(done[0], len(specs))
        return result

    if threads <= 1:
        return [work(s) for s in specs]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(work, specs))
