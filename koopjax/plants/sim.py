"""``GripperSim``: the MuJoCo simulator of the soft 3-finger gripper, as a :class:`Plant`.

One :meth:`GripperSim.step` applies the two PWM duties for one sample period (0.5 s, 250
physics steps of 2 ms run inside MuJoCo in one call) and returns the mocap observation at
the end of the period. The pneumatics (duty -> pump -> chamber pressure) are a piecewise
first-order model with the time constants of :func:`koopjax.plants.params.board_time_constants`,
integrated exactly by MuJoCo's ``filterexact`` actuator dynamics; the pressure bends every
joint of the fingers on that board (see :mod:`koopjax.plants.mjcf`).

Pump modes per board: ``"pressurise"`` (target = +stall pressure of the duty), ``"depressurise"``
(target = -stall pressure, the vacuum side), ``"hold"`` (pump off, valves closed, slow leak)
and ``"vent"`` (valve open to atmosphere).

Observations: ``tips`` are mocap samples (Gaussian noise, occlusion bursts as NaN), in mm in
the plate frame (origin at the centre of the plate's lower face, z up along the plate normal,
so hanging tips have z ~ -100 mm); ``pressures`` are the boards' sensor readings (kPa, with
sensor noise). The noise-free truth is in ``info["tips_true"]`` and
``info["pressures_true"]``, for emulators and tests; ``info`` also holds ``occluded`` (3,),
``modes``, ``arm_phase`` (grasp | lift | hold), ``arm_height_mm``, ``object_pos_mm``,
``object_contacts`` and ``sim_time_s``. For emulators that run at other rates,
:meth:`GripperSim.advance` moves the physics by any multiple of 2 ms with the current command,
and :meth:`GripperSim.set_mode` switches a board between pressurise, depressurise, hold, vent.
An emulator whose arm moves over time (as the real one does) starts the move with
:meth:`GripperSim.start_arm_move`; every later :meth:`GripperSim.advance` (or
:meth:`GripperSim.step`) then carries the arm's set point along the same ramp that
:meth:`GripperSim.lift_test` uses, a little per 10 ms, until it reaches the target.

Determinism: for a given seed, object placement, mocap noise, occlusions and sensor noise come
from separate streams of ``numpy.random.SeedSequence(seed)``; MuJoCo itself is deterministic.

Not jittable: advances a physics engine.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import mujoco
import numpy as np

from koopjax.errors import ConfigError, ShapeError
from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES, GraspOutcome, Observation
from koopjax.plants.mjcf import ARM_ACTUATOR, build_mjcf
from koopjax.plants.params import OBJECTS, PLATES, SimParams, board_fingers, board_time_constants

MODES = ("pressurise", "depressurise", "hold", "vent")
_CHUNK_STEPS = 5  # physics steps between arm set-point updates while the arm moves (10 ms)


class OcclusionProcess:
    """Per-marker two-state Markov chain: visible <-> occluded, giving NaN in bursts.

    With long-run occluded fraction ``r`` and mean burst length ``b`` samples, a hidden marker
    reappears with probability ``1/b`` per sample and a visible one disappears with
    probability ``r / (b (1 - r))``, so the stationary occluded fraction is ``r``.
    """

    def __init__(self, n_markers: int, rate: float, mean_burst: float, rng: np.random.Generator):
        if not 0.0 <= rate < 1.0:
            raise ConfigError(f"occlusion_rate must be in [0, 1); got {rate}")
        if mean_burst < 1.0:
            raise ConfigError(f"mean_burst_samples must be >= 1; got {mean_burst}")
        self.rate, self.mean_burst, self.rng = rate, mean_burst, rng
        self.p_end = 1.0 / mean_burst
        self.p_start = rate * self.p_end / (1.0 - rate) if rate > 0 else 0.0
        # Start in the stationary distribution so the rate holds from the first sample.
        self.hidden = rng.random(n_markers) < rate

    def sample(self) -> np.ndarray:
        """Advances one sample; returns the ``(n_markers,)`` boolean mask of hidden markers."""
        u = self.rng.random(self.hidden.shape[0])
        self.hidden = np.where(self.hidden, u >= self.p_end, u < self.p_start)
        return self.hidden.copy()


def arm_ramp(start_m: float, target_m: float, speed_mm_s: float, timestep_s: float,
             chunk_steps: int = _CHUNK_STEPS) -> tuple[float, ...]:
    """The arm set points of a straight move, one per chunk of ``chunk_steps`` physics steps.

    The move from ``start_m`` to ``target_m`` (arm joint coordinate, m) at ``speed_mm_s`` takes
    ``|target - start| / speed`` seconds, rounded up to whole chunks (at least one); the set
    point steps linearly and ends at ``target_m`` (as ``start + (target - start)``, so to the
    last bit of rounding). Pure.

    Args:
      start_m, target_m: set point before the move and at its end, m.
      speed_mm_s: arm speed, mm/s (> 0).
      timestep_s: physics time step, s.
      chunk_steps: physics steps per set point (10 ms at the default 2 ms step).

    Returns:
      ``(n_chunks,)`` set points, m: chunk ``c`` (from 0) runs with the ``c``-th.

    Raises:
      ConfigError: a speed, time step or chunk length that is not positive.
    """
    if not (speed_mm_s > 0 and timestep_s > 0 and chunk_steps >= 1):
        raise ConfigError(f"arm ramp: speed_mm_s ({speed_mm_s}), timestep_s ({timestep_s}) and chunk_steps "
                          f"({chunk_steps}) must be positive")
    dist = target_m - start_m
    duration = abs(dist) * 1000.0 / speed_mm_s
    n_chunks = max(1, int(math.ceil(duration / (chunk_steps * timestep_s))))
    return tuple(start_m + dist * c / n_chunks for c in range(1, n_chunks + 1))


class LiftStart(NamedTuple):
    """What the lift judgement compares against, taken just before the arm starts to rise.

    Attributes:
      object_z_m: object centre height (world z), m; NaN without an object.
      plate_z_m: plate height (world z), m.
      touching: number of finger-object contacts.
    """

    object_z_m: float
    plate_z_m: float
    touching: int


def judge_lift(start: LiftStart, object_z_m: float, plate_z_m: float, on_table: bool) -> GraspOutcome:
    """The outcome at the end of a lift (before any hold), by the rules of :meth:`GripperSim.lift_test`.

    Judged from the contact state, never from object identity: the object must be off the table
    and have risen at least half the plate's rise (a grasp may tilt the object). Pure.

    Args:
      start: the state before the lift.
      object_z_m, plate_z_m: object centre and plate heights at the end of the lift, m.
      on_table: whether the object touches the table at the end of the lift.

    Returns:
      ``GraspOutcome(True, lifted_mm, 0.0, "held")`` when the lift carried the object (a hold,
      if any, is judged after it), else the failure with its reason; ``lifted_mm`` is the
      object's rise, mm.
    """
    rise_plate = plate_z_m - start.plate_z_m
    rise_obj = object_z_m - start.object_z_m
    lifted_mm = rise_obj * 1000.0
    if rise_obj < 0.5 * rise_plate or on_table:
        reason = "slipped during lift" if start.touching else "no finger touched the object before the lift"
        return GraspOutcome(False, lifted_mm, 0.0, reason)
    return GraspOutcome(True, lifted_mm, 0.0, "held")


class _ArmMove:
    """An arm move in progress (:meth:`GripperSim.start_arm_move`): its set points and how far it got."""

    def __init__(self, set_points: tuple[float, ...], end_phase: str, on_end: Callable[[], None] | None):
        self.set_points, self.end_phase, self.on_end = set_points, end_phase, on_end
        self.steps = 0  # physics steps run since the move started
        self.total = len(set_points) * _CHUNK_STEPS


def object_placement(seed: int, params: SimParams) -> tuple:
    """Where ``GripperSim.reset(seed=seed)`` puts the object: ``(xy (2,) m, yaw rad)``.

    The first of the trial seed's four streams (the others are mocap noise, occlusions and
    sensor noise): plate-frame offset ``N(0, object_jitter_mm)`` per axis and a yaw uniform in
    ``±object_yaw_jitter_deg``. Pure given the seed.
    """
    place_rng = np.random.default_rng(np.random.SeedSequence(int(seed)).spawn(4)[0])
    xy = place_rng.normal(0.0, params.object_jitter_mm / 1000.0, size=2)
    yaw = math.radians(place_rng.uniform(-1, 1) * params.object_yaw_jitter_deg)
    return xy, yaw


class GripperSim:
    """The simulated gripper: MuJoCo physics, pneumatic boards, arm positioner and mocap.

    Example::

        sim = GripperSim()
        obs = sim.reset(object_id=1, plate="symmetric", seed=0)
        for _ in range(20):
            obs = sim.step(np.array([0.30, 0.30]))
        outcome = sim.lift_test(np.array([0.30, 0.30]))

    Not jittable: advances a physics engine and draws random numbers.
    """

    state_names = STATE_NAMES
    input_names = INPUT_NAMES

    def __init__(self, params: SimParams | None = None, *, objects: dict | None = None,
                 noise_mm: float | None = None, occlusion_rate: float | None = None,
                 mean_burst_samples: float | None = None):
        """Creates a simulator (models are compiled lazily per plate and object).

        Args:
          params: all physical parameters; defaults to :class:`SimParams` ().
          objects: object id -> :class:`ObjectSpec`, merged over the default six.
          noise_mm, occlusion_rate, mean_burst_samples: shortcuts overriding ``params.mocap``.
        """
        params = params or SimParams()
        mocap = params.mocap._replace(**{k: v for k, v in dict(
            noise_mm=noise_mm, occlusion_rate=occlusion_rate, mean_burst_samples=mean_burst_samples).items()
            if v is not None})
        self.params = params._replace(mocap=mocap)
        self.objects = dict(OBJECTS)
        self.objects.update(objects or {})
        self.sample_time = float(self.params.sample_time_s)
        self._steps_per_sample = int(round(self.sample_time / self.params.timestep_s))
        if abs(self._steps_per_sample * self.params.timestep_s - self.sample_time) > 1e-9:
            raise ConfigError(f"sample_time_s {self.sample_time} is not a multiple of timestep_s "
                              f"{self.params.timestep_s}")
        self._models: dict = {}
        self._tau = [board_time_constants(self.params.pneumatic, len(board_fingers(b))) for b in (0, 1)]
        self.model = self.data = None
        self.stopped = True
        self._arm_move: _ArmMove | None = None

    # ----------------------------------------------------------------- model bookkeeping

    def _model(self, plate: str, object_id: int | None):
        key = (plate, object_id)
        if key not in self._models:
            if plate not in PLATES:
                raise ConfigError(f"unknown plate {plate!r}; choose one of {sorted(PLATES)}")
            if object_id is not None and object_id not in self.objects:
                raise ConfigError(f"unknown object_id {object_id!r}; choose one of {sorted(self.objects)} or None")
            obj = self.objects[object_id] if object_id is not None else None
            model = mujoco.MjModel.from_xml_string(build_mjcf(self.params, PLATES[plate], obj))
            ids = {
                "tips": [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"f{i}_tip") for i in (1, 2, 3)],
                "plate": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "plate"),
                "object": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object"),
                "object_geom": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object_geom"),
                "table": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table"),
                "finger_geoms": {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"f{i}_g{k}")
                                 for i in (1, 2, 3) for k in range(self.params.finger.n_links)},
            }
            self._models[key] = (model, ids)
        return self._models[key]

    def _require_reset(self):
        if self.data is None:
            raise ConfigError("GripperSim: call reset() before step(), observe() or lift_test()")

    # ----------------------------------------------------------------- the plant protocol

    def reset(self, *, object_id: int | None = None, plate: str = "symmetric", seed: int = 0,
              initial_pressure_kpa: Sequence[float] | None = None, descend: bool = True) -> Observation:
        """Starts a trial: arm above the object, descends to the grasp height, waits; t = 0.

        Args:
          object_id: 1..6 (see :data:`koopjax.plants.params.OBJECTS`), or None for no object.
          plate: ``"symmetric"`` or ``"asymmetric"``.
          seed: seeds object placement, mocap noise, occlusions and sensor noise.
          initial_pressure_kpa: ``(2,)`` board pressures held during the approach (e.g. an
            inflated start for depressurising sets); default atmospheric.
          descend: simulate the approach from ``approach_mm`` above; False starts at the grasp
            height directly (the settle wait still runs).

        Returns:
          The observation at t = 0 (duty zeros: pumps off).
        """
        self.model, self._ids = self._model(plate, object_id)
        self._arm_move = None  # a move left unfinished by the last trial ends with it
        self.plate, self.object_id = plate, object_id
        self.object_spec = self.objects[object_id] if object_id is not None else None
        m = self.model
        self.data = d = mujoco.MjData(m)
        streams = np.random.SeedSequence(int(seed)).spawn(4)
        self._noise_rng, occ_rng, self._sensor_rng = (np.random.default_rng(s) for s in streams[1:])
        mc = self.params.mocap
        self._occlusion = OcclusionProcess(3, mc.occlusion_rate, mc.mean_burst_samples, occ_rng)
        if object_id is not None:
            adr = m.jnt_qposadr[m.body_jntadr[self._ids["object"]]]
            xy, yaw = object_placement(seed, self.params)
            d.qpos[adr:adr + 2] = xy
            d.qpos[adr + 3:adr + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        p0 = np.zeros(2) if initial_pressure_kpa is None else np.asarray(initial_pressure_kpa, dtype=float)
        if p0.shape != (2,):
            raise ShapeError(f"initial_pressure_kpa must have shape (2,); got {p0.shape}")
        pmax = self.params.pneumatic.max_pressure_kpa
        p0 = np.clip(p0, -pmax, pmax)
        d.act[:2] = p0
        d.ctrl[:2] = p0  # target = current: pressure stays put during the approach
        arm = self.params.arm
        self._arm_target = arm.approach_mm / 1000.0 if descend else 0.0
        arm_adr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "arm")]
        self._arm_qadr = arm_adr
        d.qpos[arm_adr] = self._arm_target
        d.ctrl[ARM_ACTUATOR] = self._arm_target
        mujoco.mj_forward(m, d)
        self.modes = ["hold", "hold"]
        if descend:
            self._move_arm(0.0, arm.speed_mm_s)
        mujoco.mj_step(m, d, nstep=int(round(arm.settle_s / self.params.timestep_s)))
        self._t0 = d.time
        self.modes = ["pressurise", "pressurise"]
        self._duty = np.zeros(2)
        self.arm_phase = "grasp"
        self.stopped = False
        return self.observe()

    def set_mode(self, modes: str | Sequence[str]) -> None:
        """Sets the pump mode of both boards (one string) or of each board (two strings)."""
        modes = [modes, modes] if isinstance(modes, str) else list(modes)
        if len(modes) != 2 or any(md not in MODES for md in modes):
            raise ConfigError(f"modes must be one of {MODES} (or two of them); got {modes!r}")
        self.modes = modes

    def clamp_duty(self, duty) -> np.ndarray:
        """Clamps duties to ``params.duty_range``; NaN becomes the lower bound."""
        duty = np.asarray(duty, dtype=float).reshape(-1)
        if duty.shape != (2,):
            raise ShapeError(f"duty must have shape (2,) (u1 for board 1, u2 for board 2); got {np.shape(duty)}")
        lo, hi = self.params.duty_range
        return np.clip(np.where(np.isfinite(duty), duty, lo), lo, hi)

    def _apply_command(self, duty: np.ndarray) -> None:
        """Sets each board's target pressure and the time constant of the way it will move."""
        pn = self.params.pneumatic
        m, d = self.model, self.data
        for b in (0, 1):
            mode, p = self.modes[b], float(d.act[b])
            tau = self._tau[b]
            stall = float(pn.stall_pressure_kpa(duty[b]))
            if mode == "pressurise":
                target = stall
                rate = tau["inflate"] if p < target else tau["leak"]
            elif mode == "depressurise":
                target = -stall
                rate = tau["deflate"] if p > target else tau["leak"]
            elif mode == "hold":
                target, rate = 0.0, tau["hold"]
            else:  # vent
                target, rate = 0.0, tau["vent"]
            d.ctrl[b] = target
            m.actuator_dynprm[b, 0] = rate

    def _run(self, nstep: int) -> None:
        if nstep > 0:
            mujoco.mj_step(self.model, self.data, nstep=nstep)

    def advance(self, seconds: float, duty=None) -> None:
        """Runs the physics for ``seconds`` (rounded to 2 ms steps) with the current command.

        Args:
          seconds: simulated time to advance.
          duty: ``(2,)`` duties to apply (clamped); None keeps the last ones.

        For emulators that need finer time than one sample period; :meth:`step` is
        ``advance(sample_time, duty)`` followed by :meth:`observe`. An arm move started with
        :meth:`start_arm_move` runs on inside this time.
        """
        self._require_reset()
        if duty is not None:
            self._duty = self.clamp_duty(duty)
        self._apply_command(self._duty)
        self._run_moving(int(round(seconds / self.params.timestep_s)))

    def step(self, duty) -> Observation:
        """Applies ``duty`` (``(2,)`` fractions, clamped to the usable range) for one period.

        Returns:
          The observation at the end of the period.
        """
        self._require_reset()
        self._duty = self.clamp_duty(duty)
        self._apply_command(self._duty)
        self._run_moving(self._steps_per_sample)
        return self.observe()

    def observe(self) -> Observation:
        """Samples the mocap and the pressure sensors now (advances the noise streams)."""
        self._require_reset()
        truth = self.true_tips_mm()
        tips = truth + self._noise_rng.normal(0.0, self.params.mocap.noise_mm, size=truth.shape)
        hidden = self._occlusion.sample()
        tips = tips.reshape(3, 3)
        tips[hidden] = np.nan
        p_true = self.true_pressures_kpa()
        p_meas = p_true + self._sensor_rng.normal(0.0, self.params.pneumatic.sensor_noise_kpa, size=2)
        info = {
            "tips_true": truth,
            "pressures_true": p_true,
            "occluded": hidden,
            "modes": tuple(self.modes),
            "arm_phase": self.arm_phase,
            "arm_height_mm": self.plate_height_mm(),
            "object_pos_mm": self.object_position_mm(),
            "object_contacts": self.object_finger_contacts(),
            "sim_time_s": float(self.data.time),
        }
        return Observation(float(self.data.time - self._t0), tips.reshape(-1), p_meas, self._duty.copy(), info)

    # ----------------------------------------------------------------- truth accessors

    def true_tips_mm(self) -> np.ndarray:
        """Noise-free ``(9,)`` tip positions, mm, plate frame."""
        d = self.data
        pb = self._ids["plate"]
        origin, R = d.xpos[pb], d.xmat[pb].reshape(3, 3)
        return np.concatenate([(d.site_xpos[s] - origin) @ R for s in self._ids["tips"]]) * 1000.0

    def true_pressures_kpa(self) -> np.ndarray:
        """Noise-free ``(2,)`` chamber gauge pressures of boards 1 and 2, kPa."""
        return np.array(self.data.act[:2], dtype=float)

    def plate_height_mm(self) -> float:
        """Height of the plate's lower face above the table, mm."""
        return float(self.data.xpos[self._ids["plate"]][2] * 1000.0)

    def _object_z(self) -> float:
        ob = self._ids["object"]
        return float(self.data.xpos[ob][2]) if ob >= 0 else math.nan

    def object_position_mm(self) -> np.ndarray:
        """World position of the object's centre, mm (NaN when there is no object)."""
        ob = self._ids["object"]
        return self.data.xpos[ob] * 1000.0 if ob >= 0 else np.full(3, np.nan)

    def object_finger_contacts(self) -> int:
        """Number of active contacts between the object and the fingers."""
        og = self._ids["object_geom"]
        if og < 0:
            return 0
        fingers = self._ids["finger_geoms"]
        n = 0
        for c in self.data.contact[:self.data.ncon]:
            if (c.geom1 == og and c.geom2 in fingers) or (c.geom2 == og and c.geom1 in fingers):
                n += 1
        return n

    def _object_on_table(self) -> bool:
        og, tg = self._ids["object_geom"], self._ids["table"]
        for c in self.data.contact[:self.data.ncon]:
            if {c.geom1, c.geom2} == {og, tg}:
                return True
        return False

    # ----------------------------------------------------------------- arm and lift test

    def _require_arm_still(self, what: str) -> None:
        if self._arm_move is not None:
            raise ConfigError(f"GripperSim.{what}: an arm move started with start_arm_move() is under way; "
                              "advance() until arm_moving is False (or reset()) first")

    def _set_arm_target(self, target_m: float) -> None:
        self._arm_target = target_m
        self.data.ctrl[ARM_ACTUATOR] = target_m

    def _move_arm(self, target_m: float, speed_mm_s: float, monitor=None) -> bool:
        """Ramps the arm set point to ``target_m`` (joint coordinate, m) at ``speed_mm_s``, blocking."""
        for target in arm_ramp(self._arm_target, target_m, speed_mm_s, self.params.timestep_s):
            self._set_arm_target(target)
            self._run(_CHUNK_STEPS)
            if monitor is not None and not monitor():
                return False
        return True

    def start_arm_move(self, height_mm: float, *, speed_mm_s: float | None = None,
                       on_end: Callable[[], None] | None = None) -> float:
        """Starts a straight arm move by ``height_mm`` that later :meth:`advance` / :meth:`step` calls run.

        The set point follows the ramp of :meth:`lift_test` and :meth:`lower_arm` (one step per
        10 ms of physics), so the plate rises or sinks gradually over the following calls,
        under whatever duties and modes they apply. ``arm_phase`` is ``"lift"`` (up) or
        ``"lower"`` (down) during the move, and ``"hold"`` or ``"grasp"`` after it.

        Args:
          height_mm: the move, mm; positive up.
          speed_mm_s: arm speed, mm/s; default ``params.arm.speed_mm_s``.
          on_end: called (no arguments) inside the :meth:`advance` in which the move ends, at the
            instant its last set point has been held for its 10 ms and before the rest of that
            advance runs (to judge the state at the end of the move).

        Returns:
          The move's duration, s of simulated time (whole 10 ms chunks).

        Raises:
          ConfigError: no :meth:`reset` yet, a bad speed, or a move already under way.
        """
        self._require_reset()
        self._require_arm_still("start_arm_move")
        speed = self.params.arm.speed_mm_s if speed_mm_s is None else float(speed_mm_s)
        up = float(height_mm) >= 0.0
        points = arm_ramp(self._arm_target, self._arm_target + float(height_mm) / 1000.0, speed,
                          self.params.timestep_s)
        self._arm_move = _ArmMove(points, "hold" if up else "grasp", on_end)
        self.arm_phase = "lift" if up else "lower"
        return len(points) * _CHUNK_STEPS * self.params.timestep_s

    @property
    def arm_moving(self) -> bool:
        """True while a move started with :meth:`start_arm_move` has set points left to run."""
        return self._arm_move is not None

    def _run_moving(self, nstep: int) -> None:
        """Runs ``nstep`` physics steps, carrying on an arm move in progress (chunk by chunk)."""
        while self._arm_move is not None and nstep > 0:
            move = self._arm_move
            chunk, into = divmod(move.steps, _CHUNK_STEPS)
            if into == 0:  # a chunk begins: the arm takes its set point
                self._set_arm_target(move.set_points[chunk])
            k = min(nstep, _CHUNK_STEPS - into)
            self._run(k)
            move.steps += k
            nstep -= k
            if move.steps == move.total:
                self._arm_move = None
                self.arm_phase = move.end_phase
                if move.on_end is not None:
                    move.on_end()
        self._run(nstep)

    def lift_test(self, duty, hold_s: float = 3.0) -> GraspOutcome:
        """Lifts the arm by ``arm.lift_mm`` holding ``duty``, then holds for ``hold_s`` (§V-D).

        Success (judged from the contact state, never from object identity): at the end of
        the lift the object is off the table and has risen at least half the plate's rise
        (a grasp may tilt the object), and during the hold its height relative to the plate
        drifts less than 15 mm and it never touches the table again.

        Returns:
          :class:`GraspOutcome`; ``self.last_lift_trace`` holds ``(t_s, plate_mm, object_mm)``
          rows sampled every 10 ms for figures.
        """
        self._require_reset()
        self._require_arm_still("lift_test")
        if self.object_id is None:
            return GraspOutcome(False, 0.0, 0.0, "no object")
        self._duty = self.clamp_duty(duty)
        self.set_mode("pressurise")
        self._apply_command(self._duty)
        arm = self.params.arm
        tol = 0.015
        plate_z = lambda: float(self.data.xpos[self._ids["plate"]][2])  # noqa: E731
        start = self.lift_start_state()
        trace = []

        def record():
            trace.append((self.data.time - self._t0, self.plate_height_mm(), self._object_z() * 1000.0))
            return True

        self.arm_phase = "lift"
        self._move_arm(self._arm_target + arm.lift_mm / 1000.0, arm.speed_mm_s, monitor=record)
        self.arm_phase = "hold"
        lifted = self.lift_end_outcome(start)
        if not lifted.success:
            self.last_lift_trace = np.array(trace)
            return lifted
        lifted_mm = lifted.lifted_mm
        rel0 = self._object_z() - plate_z()
        dt_chunk = _CHUNK_STEPS * self.params.timestep_s
        for c in range(int(round(hold_s / dt_chunk))):
            self._run(_CHUNK_STEPS)
            record()
            if abs(self._object_z() - plate_z() - rel0) > tol or self._object_on_table():
                self.last_lift_trace = np.array(trace)
                held = c * dt_chunk
                return GraspOutcome(False, lifted_mm, held, f"dropped after {held:.2f} s of the hold")
        self.last_lift_trace = np.array(trace)
        return GraspOutcome(True, lifted_mm, float(hold_s), "held")

    def lift_start_state(self) -> LiftStart:
        """The state a lift is judged against (:func:`judge_lift`), taken now, before the arm rises."""
        self._require_reset()
        return LiftStart(self._object_z(), float(self.data.xpos[self._ids["plate"]][2]),
                         self.object_finger_contacts())

    def lift_end_outcome(self, start: LiftStart) -> GraspOutcome:
        """The lift's outcome now, at the end of a lift from ``start`` (:func:`judge_lift`; no hold).

        ``GraspOutcome(False, 0.0, 0.0, "no object")`` without an object, as :meth:`lift_test`.
        """
        self._require_reset()
        if self.object_id is None:
            return GraspOutcome(False, 0.0, 0.0, "no object")
        return judge_lift(start, self._object_z(), float(self.data.xpos[self._ids["plate"]][2]),
                          self._object_on_table())

    def lower_arm(self, height_mm: float) -> None:
        """Lowers the arm by ``height_mm`` at the arm speed, the boards holding their duty (after a
        lift test: the object is set back on the table before the gripper vents)."""
        self._require_reset()
        self._require_arm_still("lower_arm")
        self.arm_phase = "lower"
        self._move_arm(self._arm_target - float(height_mm) / 1000.0, self.params.arm.speed_mm_s)
        self.arm_phase = "grasp"

    def safe_stop(self) -> None:
        """Pumps off and vent both boards (idempotent)."""
        if self.data is not None and not self.stopped:
            self.set_mode("vent")
            self._duty = np.zeros(2)
            self._apply_command(self._duty)
        self.stopped = True

    def close(self) -> None:
        """Releases the MuJoCo data (the compiled models are dropped too)."""
        self.safe_stop()
        self.data = None
        self._arm_move = None
        self._models.clear()
