"""The paper's data-collection protocols (§V-A) on the simulator, as lists of trial specs.

* ``unloaded_offline``: ``n_sets`` (32) sets of constant PWM within the usable range, each
  ``duration_s`` (16 s) at 2 Hz, no object; the first half pressurise from atmospheric
  pressure, the second half depressurise from an inflated start (the steady pressure of
  ``preinflate_duty``). Duty pairs ``(u1, u2)`` come from a grid over the range (``"grid"``)
  or uniformly at random (``"random"``). The moving-average filter (window 5) is a separate
  step applied afterwards (:mod:`koopjax.data.filters`); both raw and filtered datasets are
  written.
* ``loaded_offline``: grasps of objects 1, 2, 3 (4, 2, 2 trials), ``samples`` (26) rows each,
  under an input policy, each followed by a lift test recorded in the trial metadata.
* ``online_trials``: ``n_trials`` (8) repeated grasps of object 1 under a configurable input
  policy (the data the online-learning experiments replay).

Input policies (:func:`make_duties`): ``constant``, ``ramp`` (linear from ``start`` to
``end`` plus optional Gaussian noise), ``random_steps`` (piecewise constant, uniform in
``[low, high]``, held ``hold_samples``), ``sine``. All are clipped to the usable range.

Not jittable: builds specs and runs the simulator.
"""

from __future__ import annotations

import itertools
import math
import pathlib
from typing import Callable

import ml_collections
import numpy as np

from koopjax.data.dataset import Dataset, default_units, write_dataset
from koopjax.data.filters import filter_dataset
from koopjax.errors import ConfigError
from koopjax.plants.batch import TrialSpec, run_trials
from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES
from koopjax.plants.params import MocapParams, SimParams

PROTOCOLS = ("unloaded_offline", "loaded_offline", "online_trials")


def make_duties(policy, n_steps: int, rng: np.random.Generator, duty_range=(0.20, 0.35)) -> np.ndarray:
    """Duty sequence ``(n_steps, 2)`` of an input policy (a dict/ConfigDict with ``kind``).

    Args:
      policy: ``{"kind": "constant", "value": (u1, u2)}``, ``{"kind": "ramp", "start", "end",
        "noise"}``, ``{"kind": "random_steps", "low", "high", "hold_samples"}`` or
        ``{"kind": "sine", "mean", "amplitude", "period_s", "phase_deg", "sample_time"}``.
      n_steps: number of inputs ``T``.
      rng: randomness of the noisy policies.
      duty_range: clip bounds.

    Returns:
      ``(n_steps, 2)`` duty fractions.
    """
    p = dict(policy)
    kind = p.get("kind")
    k = np.arange(n_steps)[:, None]
    if kind == "constant":
        u = np.broadcast_to(np.asarray(p["value"], dtype=float), (n_steps, 2)).copy()
    elif kind == "ramp":
        start, end = np.asarray(p["start"], dtype=float), np.asarray(p["end"], dtype=float)
        frac = k / max(n_steps - 1, 1)
        u = start + (end - start) * frac + p.get("noise", 0.0) * rng.standard_normal((n_steps, 2))
    elif kind == "random_steps":
        hold = int(p.get("hold_samples", 4))
        n_blocks = math.ceil(n_steps / hold)
        levels = rng.uniform(p.get("low", duty_range[0]), p.get("high", duty_range[1]), size=(n_blocks, 2))
        u = np.repeat(levels, hold, axis=0)[:n_steps]
    elif kind == "sine":
        ts = p.get("sample_time", 0.5)
        phase = np.radians([0.0, p.get("phase_deg", 90.0)])
        u = p["mean"] + p["amplitude"] * np.sin(2 * np.pi * k * ts / p["period_s"] + phase)
    else:
        raise ConfigError(f"unknown input policy kind {kind!r}; use constant, ramp, random_steps or sine")
    return np.clip(u, *duty_range)


def sim_params_from_config(config) -> SimParams:
    """Builds :class:`SimParams` from a config's ``sim`` block (see ``configs/sim.py``)."""
    s = config.sim
    base = SimParams()
    return base._replace(
        timestep_s=float(s.timestep_s), sample_time_s=float(s.sample_time_s),
        duty_range=tuple(s.duty_range),
        mocap=MocapParams(noise_mm=float(s.noise_mm), occlusion_rate=float(s.occlusion_rate),
                          mean_burst_samples=float(s.mean_burst_samples)),
        pneumatic=base.pneumatic._replace(sensor_noise_kpa=float(s.sensor_noise_kpa)),
        arm=base.arm._replace(lift_mm=float(s.lift_mm)),
    )


def _duty_pairs(n: int, design: str, rng: np.random.Generator, duty_range) -> list:
    lo, hi = duty_range
    if design == "grid":
        levels = max(1, math.ceil(math.sqrt(n)))
        grid = np.linspace(lo, hi, levels) if levels > 1 else np.array([(lo + hi) / 2])
        return [tuple(p) for p in itertools.islice(itertools.product(grid, grid), n)]
    if design == "random":
        return [tuple(p) for p in rng.uniform(lo, hi, size=(n, 2))]
    raise ConfigError(f"duty_design must be 'grid' or 'random'; got {design!r}")


def build_specs(config, params: SimParams | None = None) -> list:
    """Trial specs of ``config.protocol`` (``unloaded_offline``, ``loaded_offline``, ``online_trials``)."""
    params = params or sim_params_from_config(config)
    if config.protocol not in PROTOCOLS:
        raise ConfigError(f"unknown protocol {config.protocol!r}; choose one of {PROTOCOLS}")
    # Protocols draw from separate streams, so equal seeds never repeat trials across them.
    stream = np.random.SeedSequence([int(config.seed), PROTOCOLS.index(config.protocol)])
    policy_seq, trial_seq = stream.spawn(2)
    rng = np.random.default_rng(policy_seq)
    seeds = iter(trial_seq.generate_state(10_000))
    ts = params.sample_time_s
    specs = []
    if config.protocol == "unloaded_offline":
        n_steps = int(round(config.duration_s / ts))
        n_press = (config.n_sets + 1) // 2
        n_depress = config.n_sets - n_press
        preinflate = float(params.pneumatic.stall_pressure_kpa(config.preinflate_duty))
        pairs = (_duty_pairs(n_press, config.duty_design, rng, params.duty_range)
                 + _duty_pairs(n_depress, config.duty_design, rng, params.duty_range))
        for i, pair in enumerate(pairs):
            press = i < n_press
            mode = "pressurise" if press else "depressurise"
            specs.append(TrialSpec(
                name=f"set_{i:02d}", duties=np.tile(np.asarray(pair), (n_steps, 1)), object_id=None,
                plate=config.plate, seed=int(next(seeds)), modes=(mode, mode),
                initial_pressure_kpa=None if press else (preinflate, preinflate),
                metadata={"protocol": "unloaded_offline", "mode": mode, "duty": list(pair)}))
    elif config.protocol in ("loaded_offline", "online_trials"):
        n_steps = int(config.samples) - 1
        if config.protocol == "loaded_offline":
            plan = [(int(obj), int(count)) for obj, count in config.trials]
        else:
            plan = [(int(config.object_id), int(config.n_trials))]
        policy = config.policy.to_dict() if hasattr(config.policy, "to_dict") else dict(config.policy)
        policy.setdefault("sample_time", ts)
        for obj, count in plan:
            for r in range(count):
                specs.append(TrialSpec(
                    name=f"obj{obj}_trial{r:02d}", duties=make_duties(policy, n_steps, rng, params.duty_range),
                    object_id=obj, plate=config.plate, seed=int(next(seeds)), lift=bool(config.lift_test),
                    hold_s=float(config.hold_s),
                    metadata={"protocol": config.protocol, "repeat": r, "policy": policy["kind"]}))
    else:
        raise ConfigError(f"unknown protocol {config.protocol!r}; choose one of {PROTOCOLS}")
    return specs


def _params_summary(params: SimParams) -> dict:
    out = {"timestep_s": params.timestep_s, "sample_time_s": params.sample_time_s,
           "duty_range": list(params.duty_range)}
    for name, block in (("finger", params.finger), ("pneumatic", params.pneumatic), ("mocap", params.mocap),
                        ("arm", params.arm)):
        out[name] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in block._asdict().items()}
    return out


def run_protocol(config, out_dir, *, progress_fn: Callable[[int, int], None] | None = None) -> dict:
    """Runs a protocol and writes its dataset(s).

    Writes ``out_dir/raw`` (what the mocap logged) and, where ``config.filter_window > 1``,
    ``out_dir/filtered`` (states smoothed by the moving average; inputs and times untouched).

    Returns:
      ``{"raw": path, "filtered": path or None, "results": [TrialResult, ...]}``.
    """
    params = sim_params_from_config(config)
    specs = build_specs(config, params)
    results = run_trials(specs, threads=int(config.threads), params=params, progress_fn=progress_fn)
    meta = {"source": "simulator", "protocol": config.protocol, "seed": int(config.seed),
            "config": config.to_dict() if isinstance(config, ml_collections.ConfigDict) else dict(config),
            "sim_params": _params_summary(params),
            "frame": "tips in mm, plate frame: origin at the centre of the plate's lower face, z up along "
                     "the plate normal (hanging tips have negative z)"}
    ds = Dataset([r.trial for r in results], STATE_NAMES, INPUT_NAMES, params.sample_time_s,
                 default_units(STATE_NAMES, INPUT_NAMES), meta)
    out = pathlib.Path(out_dir)
    raw = write_dataset(out / "raw", ds, overwrite=True)
    filtered = None
    window = int(config.get("filter_window", 0) or 0)
    if window > 1:
        filtered = write_dataset(out / "filtered", filter_dataset(ds, window), overwrite=True)
    return {"raw": raw, "filtered": filtered, "results": results}

