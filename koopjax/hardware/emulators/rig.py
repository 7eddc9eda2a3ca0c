"""The emulated rig: two firmware emulators and a NatNet stream, driven by a physics model.

Not jittable: threads, sockets, a pty, and a physics engine stepping in (wall or simulated) time.

The physics advances by one of its periods every ``period / time_scale`` seconds of the rig's
clock, with the pump duties the firmware emulators are *actually* applying (0 when a
board is stopped, vented or disarmed), and publishes the result: tip positions and the object
to the NatNet emulator, chamber pressures to the firmware emulators. The real host driver,
NatNet client and run loop then talk to it exactly as to the rig (:meth:`EmulatedRig.make_plant`).

Physics is anything with :class:`Physics`'s three methods (``advance``, ``arm_moved``,
``current``); :class:`SimPhysics` adapts the MuJoCo ``GripperSim``. The arm's lift and lowering
take time, as the ReactorX's do: a physics with ``start_arm_move`` and ``arm_moving``
(:class:`SimPhysics`) starts the move when the plant asks for it and carries the plate along a
little in every physics period, at the simulator's arm speed and under the duties the boards
apply meanwhile, so the mocap stream shows the plate (and a held object) rising frame by frame;
the arm reports the move finished once the physics has run it to the end (80 mm at 40 mm/s:
2 s of physics, four 0.5 s samples). A physics without them moves the arm instantaneously in
``arm_moved`` (the cameras see the result on the next frame, as on the rig; the plant's reset
waits for a frame newer than the pre-grasp move).

Time. ``time_scale`` physics seconds pass per second of the rig's clock. On the wall clock
(``clock=None``, what ``koopjax run --plant emulated`` uses) the physics and the mocap stream
run in threads against real time, so how much physics happens between two samples depends on
how busy the machine is. With a :class:`~koopjax.hardware.clock.SimulatedClock` the rig has no
physics thread: the physics step and the mocap frames are periodic jobs of that clock, the
boards' watchdogs, the NatNet client's stall limit and the plant's sample schedule all read it,
the client's poll waits for every frame already sent (``LockstepClient``), and a trial is the
same sequence of events however loaded the machine is (the wire protocols still run over real
sockets; only their reply timeouts are wall-clock).
"""

from __future__ import annotations

import threading
import time
from typing import NamedTuple, Protocol

import numpy as np

from koopjax.errors import HardwareError
from koopjax.hardware.arm import SimulatedArm
from koopjax.hardware.clock import WALL_CLOCK, SimulatedClock
from koopjax.hardware.emulators.firmware import FirmwareEmulator
from koopjax.hardware.emulators.natnet_server import (OBJECT_BODY_ID, PLATE_BODY_ID, LockstepClient, NatNetEmulator,
                                                      Scene, default_tip_ids)

PLATE_HOME_MM = 300.0  # plate height used when the physics has no arm, mm


class PhysicsSample(NamedTuple):
    """One physics output.

    Attributes:
      tips_mm: ``(9,)`` tip positions, plate frame, mm; NaN where the cameras cannot see.
      pressures_kpa: ``(2,)`` board sensor readings.
      plate_height_mm: plate height above the table (world z), mm.
      object_pos_mm: ``(3,)`` object centre in the world, mm, or ``None`` without an object.
    """

    tips_mm: np.ndarray
    pressures_kpa: np.ndarray
    plate_height_mm: float = PLATE_HOME_MM
    object_pos_mm: np.ndarray | None = None


class Physics(Protocol):
    sample_time: float  # simulated seconds per advance

    def advance(self, duty: np.ndarray, valves: tuple[str, ...]) -> PhysicsSample:
        """Runs ``sample_time`` with pump duties ``(2,)`` and valve modes (BLOW/HOLD/VENT/SUCK)."""
        ...

    def arm_moved(self, phase: str, lift_mm: float) -> None:
        """The arm has arrived at ``phase`` (``lift_mm`` above the pre-grasp pose, mm)."""
        ...

    # Optional, for an arm that moves over time (without them a move is instantaneous):
    #   start_arm_move(phase, from_mm, to_mm) -> None  starts moving the plate; later advances run it
    #   arm_moving() -> bool                           True until the physics has run the move to its end

    def current(self) -> PhysicsSample:
        """The present state, without advancing time."""
        ...


_MODE_OF_VALVE = {"BLOW": "pressurise", "HOLD": "hold", "VENT": "vent", "SUCK": "depressurise"}


class SimPhysics:
    """The MuJoCo :class:`~koopjax.plants.sim.GripperSim` as the emulated rig's physics.

    The sim runs in sub-steps of ``sample_time / substeps`` with each board's pump mode taken
    from its firmware valve state (BLOW -> pressurise at the duty, HOLD -> hold, VENT -> vent,
    SUCK -> depressurise). Published tips are the sim's noise-free tips plus its mocap noise;
    markers the sim's occlusion process hides (advanced once per sample period, so bursts keep
    their length in samples) are hidden from the mocap stream for that period. The arm's
    pre-grasp move is ``sim.reset`` (approach and settle). Its lift and lowering are
    ``sim.start_arm_move`` ramps that the following :meth:`advance` calls run, at the sim's arm
    speed, with the boards' duties of each period; at the end of the lift the sim judges it by
    the rules of ``sim.lift_test`` with no hold (``outcome``; the rig plant judges the hold
    from the mocap stream).

    Args:
      sim: a ``GripperSim``.
      object_id, plate, seed: passed to ``sim.reset``.
      substeps: physics sub-steps per sample period.

    Attributes:
      outcome: the sim's :class:`~koopjax.plants.interface.GraspOutcome` at the end of the last
        lift (None before the first lift of a trial has ended).
      object_z_before_lift_mm, object_z_before_lower_mm: the true object height (world z, mm)
        when the last lift, and the last lowering, began (NaN without an object or before).
    """

    def __init__(self, sim, *, object_id: int | None = 1, plate: str = "symmetric", seed: int = 0,
                 substeps: int = 5):
        self.sim = sim
        self.substeps = int(substeps)
        self.sample_time = float(sim.sample_time) / self.substeps
        self.reset_kwargs = {"object_id": object_id, "plate": plate, "seed": seed}
        self.lift_mm = float(sim.params.arm.lift_mm)
        self._noise = np.random.default_rng(np.random.SeedSequence([int(seed), 7]))
        self.arm_moved("pre_grasp", 0.0)

    def current(self) -> PhysicsSample:
        sim = self.sim
        tips = sim.true_tips_mm() + self._noise.normal(0.0, sim.params.mocap.noise_mm, size=9)
        tips = tips.reshape(3, 3)
        tips[self._hidden] = np.nan
        obj = sim.object_position_mm() if sim.object_id is not None else None
        return PhysicsSample(tips.reshape(-1), sim.true_pressures_kpa(), sim.plate_height_mm(), obj)

    def advance(self, duty, valves) -> PhysicsSample:
        self.sim.set_mode([_MODE_OF_VALVE[v] for v in valves])
        duty = np.asarray(duty, dtype=float)
        # A stopped pump shows duty 0; the sim clamps duties into its window, so the mode
        # (hold/vent) is what stops the flow, not the number.
        self.sim.advance(self.sample_time, np.where(duty > 0, duty, self.sim.params.duty_range[0]))
        self._k += 1
        if self._k % self.substeps == 0:
            self._hidden = self.sim.observe().info["occluded"]
        return self.current()

    def _object_z_mm(self) -> float:
        return float(self.sim.object_position_mm()[2]) if self.sim.object_id is not None else float("nan")

    def start_arm_move(self, phase: str, from_mm: float, to_mm: float) -> None:
        """Starts the sim's arm ramp from ``from_mm`` to ``to_mm`` above the grasp height (a lift or
        a lowering; other moves are :meth:`arm_moved`'s)."""
        if phase not in ("lifted", "lowered") or to_mm == from_mm:
            return
        if phase == "lifted":
            self.object_z_before_lift_mm = self._object_z_mm()
            self.outcome = None
            start = self.sim.lift_start_state()

            def judge():  # at the instant the set point has arrived, as sim.lift_test judges
                self.outcome = self.sim.lift_end_outcome(start)

            self.sim.start_arm_move(to_mm - from_mm, on_end=judge)
        else:
            self.object_z_before_lower_mm = self._object_z_mm()  # the true height the hold ended at
            self.sim.start_arm_move(to_mm - from_mm)

    def arm_moving(self) -> bool:
        """True while the sim still runs the arm ramp."""
        return self.sim.arm_moving

    def arm_moved(self, phase: str, lift_mm: float) -> None:
        if phase == "pre_grasp":
            obs = self.sim.reset(**self.reset_kwargs)
            self._hidden = obs.info["occluded"]
            self._k = 0
            self.outcome = None
            self.object_z_before_lift_mm = self.object_z_before_lower_mm = float("nan")
        # a lift or lowering has already run in advance() (start_arm_move)


def _make_boards(firmware: str, transport: str, boot_delay: float, firmware_dir: str | None, now) -> list:
    """Boards 1 and 2: Python emulators on the clock ``now``, or the AVR firmware in simavr (always on a pty)."""
    if firmware == "python":
        return [FirmwareEmulator(i, transport=transport, boot_delay=boot_delay, clock=now) for i in (1, 2)]
    if firmware == "avr":
        from koopjax.hardware.emulators.avr import AvrBoard, build_firmware

        build = build_firmware(firmware_dir)
        boards = [AvrBoard(1, build=build)]
        try:
            boards.append(AvrBoard(2, build=build))
        except BaseException:
            boards[0].close()
            raise
        return boards
    from koopjax.errors import ConfigError

    raise ConfigError(f"emulator.firmware {firmware!r}: choose 'python' (the Python emulator) or 'avr' "
                      "(the ATmega328P build in simavr)")


class EmulatedRig:
    """Firmware emulators (board ids 1 and 2) + NatNet emulator + simulated arm over a physics.

    Args:
      physics: a :class:`Physics`.
      transport: ``"socket"`` or ``"pty"`` for the Python firmware emulators.
      firmware: ``"python"`` (:class:`FirmwareEmulator`) or ``"avr"`` (the flashed binary on a
        simulated ATmega328P, :class:`~koopjax.hardware.emulators.avr.AvrBoard`; pty only).
      firmware_dir: the checkout's ``firmware/`` for ``"avr"`` (default ``./firmware``).
      time_scale: simulated seconds per wall second (tests run the 0.5 s period faster).
      natnet_rate: mocap frame rate, Hz.
      seed: packet-loss RNG seed.
      boot_delay: wall seconds between a board connection and its ``BOOT`` event.
      clock: ``None`` for the wall clock, or a :class:`~koopjax.hardware.clock.SimulatedClock`
        (see the module docstring); :meth:`make_plant` gives the plant the same clock.

    Attributes:
      boards: the two :class:`FirmwareEmulator` (index 0: board 1).
      natnet: the :class:`NatNetEmulator`.
      arm: the :class:`SimulatedArm` to give the plant; its lift and lowering last until the
        physics has run them (see the module docstring).
      wall_period: seconds of the rig's clock per physics advance.
      sample_period: the control sample period in clock seconds (plant's ``sample_time``).
      clock: the rig's :class:`~koopjax.hardware.clock.Clock`.
    """

    def __init__(self, physics: Physics, *, transport: str = "socket", time_scale: float = 1.0,
                 natnet_rate: float = 60.0, seed: int = 0, boot_delay: float = 0.02,
                 clock: SimulatedClock | None = None, firmware: str = "python", firmware_dir: str | None = None):
        self.physics = physics
        self.clock = WALL_CLOCK if clock is None else clock
        self.wall_period = physics.sample_time / float(time_scale)
        # the rig's sample period in clock seconds (a SimPhysics sub-steps each period)
        self.sample_period = getattr(physics, "substeps", 1) * self.wall_period
        if firmware == "avr" and clock is not None:
            from koopjax.errors import ConfigError

            raise ConfigError("emulator.firmware 'avr' runs the MCU in simavr paced to wall time; it cannot "
                              "run on a simulated clock (use emulator.clock='wall')")
        self.boards = _make_boards(firmware, transport, boot_delay, firmware_dir, self.clock.now)
        self.lift_mm = 0.0
        self.steps = 0
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._timer = self._thread = None
        if clock is not None:
            # registered before the mocap stream's job: a frame due at the same instant as a
            # physics step shows the state after that step
            self._timer = clock.every(self.wall_period, self._advance)
        self.natnet = NatNetEmulator(rate_hz=natnet_rate, seed=seed, clock=clock)
        self.arm = SimulatedArm(on_move=self._arm_moved, clock=self.clock, on_start=self._arm_started,
                                moving=self._arm_moving, poll_s=self.wall_period)
        self._publish(physics.advance(np.zeros(2), ("VENT", "VENT")))
        if clock is None:
            self._thread = threading.Thread(target=self._run, name="emulated-rig-physics", daemon=True)
            self._thread.start()

    def _arm_started(self, phase: str, from_mm: float, to_mm: float) -> None:
        start = getattr(self.physics, "start_arm_move", None)
        if start is not None:
            with self._lock:
                start(phase, from_mm, to_mm)

    def _arm_moving(self) -> bool:
        """Whether the physics still moves the arm.

        Raises:
          HardwareError: the physics has failed (it stopped, so the move would never end).
        """
        if self.error is not None:
            raise HardwareError(f"emulated rig: the physics failed during the arm move "
                                f"({self.error!r})") from self.error
        moving = getattr(self.physics, "arm_moving", None)
        if moving is None:
            return False
        with self._lock:
            return bool(moving())

    def _arm_moved(self, phase: str, lift_mm: float) -> None:
        with self._lock:
            self.physics.arm_moved(phase, lift_mm)
            self.lift_mm = lift_mm
            self._publish(self.physics.current())  # the next frame shows an instantaneous move

    def _publish(self, sample: PhysicsSample) -> None:
        for board, p in zip(self.boards, sample.pressures_kpa):
            board.core.pressure_kpa = float(p) if np.isfinite(p) else 0.0
        plate = np.array([0.0, 0.0, sample.plate_height_mm / 1000.0])
        obj = None if sample.object_pos_mm is None else np.asarray(sample.object_pos_mm, float) / 1000.0
        self.natnet.scene = Scene(np.asarray(sample.tips_mm, float).reshape(-1, 3), plate,
                                  np.array([0.0, 0.0, 0.0, 1.0]), obj)

    def _run(self) -> None:
        next_t = time.monotonic() + self.wall_period
        while not self._stop.is_set():
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
                continue
            next_t += self.wall_period
            if not self._advance():
                return

    def _advance(self) -> bool:
        """One physics period with the duties the boards apply now; False (and ``error``) on failure."""
        duty = np.array([b.core.duty for b in self.boards])
        valves = tuple(b.core.valve for b in self.boards)
        try:
            with self._lock:
                sample = self.physics.advance(duty, valves)
            self._publish(sample)
            self.steps += 1
            return True
        except Exception as err:  # noqa: BLE001 - surfaced by tests through .error
            self.error = err
            if self._timer is not None:
                self._timer.cancel()
            return False

    @property
    def all_safe(self) -> bool:
        """Every board has its pumps off and is vented (checked on the firmware side)."""
        return all(b.core.is_safe for b in self.boards)

    def tip_ids(self) -> list[int]:
        return default_tip_ids(len(self.natnet.tip_ids))

    def make_plant(self, *, duty_min: float = 0.20, duty_max: float = 0.35, reply_timeout: float = 0.2,
                   watchdog_ms: int = 1000, stall_timeout: float | None = None, max_occluded_steps: int = 6,
                   max_plate_lost_steps: int = 1,
                   lift_mm: float | None = None, swap_ports: bool = False, settle_s: float = 0.0,
                   frame_timeout_s: float = 1.0):
        """A :class:`~koopjax.hardware.rig_plant.RigPlant` over the real driver and client.

        ``swap_ports`` connects the port of board 2 where board 1 is expected (the wrong-identity
        fault). ``settle_s`` is the plant's wait after the pre-grasp move (clock seconds; the
        simulator's reset already settles, so 0 by default); ``frame_timeout_s`` is how long its
        reset waits for a fresh mocap frame (clock seconds). Board ``i`` takes ``u[i]`` and is
        named as :func:`~koopjax.hardware.rig_plant.build_rig_plant` names it on the rig.
        """
        from koopjax.hardware.natnet import NatNetClient, TipTracker
        from koopjax.hardware.programmable_air import PneumaticBank, ProgrammableAirBoard
        from koopjax.hardware.rig_plant import RigPlant, board_name

        urls = [b.url for b in self.boards]
        if swap_ports:
            urls = urls[::-1]
        input_map = (0, 1)
        boards = []
        try:
            for i, (url, j) in enumerate(zip(urls, input_map)):
                boards.append(ProgrammableAirBoard(url, i + 1, duty_min=duty_min, duty_max=duty_max,
                                                   reply_timeout=reply_timeout, boot_timeout=0.5,
                                                   watchdog_ms=watchdog_ms, name=board_name(i + 1, j)))
        except Exception:
            for b in boards:
                b.close()
            raise
        bank = PneumaticBank(boards, input_map, duty_min, duty_max)
        stall = stall_timeout if stall_timeout is not None else max(0.25, 0.5 * self.wall_period)
        if self._timer is None:
            client = NatNetClient(self.natnet.address, stall_timeout=stall)
        else:
            client = LockstepClient(self.natnet, stall_timeout=stall, clock=self.clock.now)
            self.natnet.send_frame()  # the client is subscribed: it has a frame before time moves
        tracker = TipTracker(self.tip_ids(), plate_body_id=PLATE_BODY_ID, object_body_id=OBJECT_BODY_ID)
        if lift_mm is None:
            lift_mm = getattr(self.physics, "lift_mm", 80.0)
        return RigPlant(bank, client, tracker, self.arm, sample_time=self.sample_period,
                        max_occluded_steps=max_occluded_steps, max_plate_lost_steps=max_plate_lost_steps,
                        lift_mm=lift_mm, settle_s=settle_s, frame_timeout_s=frame_timeout_s, clock=self.clock)

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for b in self.boards:
            b.close()
        self.natnet.close()
