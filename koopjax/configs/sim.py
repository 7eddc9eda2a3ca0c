"""Shared simulator settings used by every simulator protocol config.

Physical parameters live in ``koopjax/plants/params.py`` (documented in
``koopjax/plants/PARAMETERS.md``); this block only holds what experiments commonly vary.
"""

import ml_collections


def sim_block() -> ml_collections.ConfigDict:
    """The ``sim`` sub-config: time steps, usable PWM range, sensor noise, occlusion, lift."""
    s = ml_collections.ConfigDict()
    s.timestep_s = 0.002           # physics step (keep 2 ms)
    s.sample_time_s = 0.5          # 2 Hz sampling
    s.duty_range = (0.20, 0.35)    # usable PWM window
    s.noise_mm = 0.2               # mocap marker noise (std), mm
    s.occlusion_rate = 0.0         # long-run fraction of occluded marker samples
    s.mean_burst_samples = 3.0     # mean occlusion burst length, samples
    s.sensor_noise_kpa = 0.2       # board pressure sensor noise (std), kPa
    s.lift_mm = 80.0               # lift height of the lift test, mm
    return s


def policy_block(kind: str) -> ml_collections.ConfigDict:
    """An input-policy sub-config holding the keys of every policy kind (see
    ``koopjax.plants.protocols.make_duties``), so ``--config.policy.kind=...`` can switch."""
    p = ml_collections.ConfigDict()
    p.kind = kind                  # constant | ramp | random_steps | sine
    p.value = (0.30, 0.30)         # constant
    p.start = (0.20, 0.20)         # ramp: first duties
    p.end = (0.35, 0.35)           # ramp: last duties
    p.noise = 0.01                 # ramp: Gaussian noise (std) on the duties
    p.low = 0.20                   # random_steps: uniform range
    p.high = 0.35
    p.hold_samples = 4             # random_steps: samples per level
    p.mean = 0.275                 # sine
    p.amplitude = 0.06
    p.period_s = 8.0
    p.phase_deg = 90.0             # board 2 leads board 1 by this phase
    return p


def get_config() -> ml_collections.ConfigDict:
    """A config holding only the shared block (for tools that need the defaults)."""
    c = ml_collections.ConfigDict()
    c.sim = sim_block()
    return c
