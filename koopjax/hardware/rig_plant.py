"""The real (or emulated) rig as a :class:`koopjax.plants.interface.Plant`.

Not jittable: serial, UDP and arm I/O, and it sleeps to hold the sample rate.

:class:`RigPlant` composes the pneumatic bank (two Programmable-Air boards), the NatNet client
with its :class:`~koopjax.hardware.natnet.TipTracker`, and an arm. It keeps the sample clock:
:meth:`RigPlant.step` sends the duty at once, sleeps until the next tick of a fixed schedule
(``t_k = t_0 + k T``, so controller time never accumulates as drift), then reads the newest
mocap frame. A step that starts after its tick has passed is a deadline miss; it is counted
and the schedule re-anchors instead of bursting to catch up. :meth:`RigPlant.reset` takes the
first sample from a frame newer than every frame received when the pre-grasp move and settle
ended (NatNet frame numbers only grow), so a trial never starts from the previous trial's
last frame.

The plant reads one :class:`~koopjax.hardware.clock.Clock` (the wall clock on the rig; the
emulated rig can hand it a :class:`~koopjax.hardware.clock.SimulatedClock`, which makes a trial
independent of machine load).
"""

from __future__ import annotations

import threading
import time
import warnings
from typing import Callable

import numpy as np

from koopjax.errors import HardwareError, SafetyError
from koopjax.hardware.clock import WALL_CLOCK, Clock
from koopjax.hardware.natnet import Frame, NatNetClient, TipTracker
from koopjax.hardware.programmable_air import PneumaticBank
from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES, GraspOutcome, Observation

# Fingers (1-based) each input drives (``koopjax.plants.interface``: u1 fingers 1 and 3, u2 finger 2).
INPUT_FINGERS: tuple[tuple[int, ...], ...] = ((1, 3), (2,))
# Clock seconds between two looks at the mocap stream while reset waits for a fresh frame.
FRAME_POLL_S = 0.002


def board_name(board_id: int, input_index: int, input_fingers=INPUT_FINGERS) -> str:
    """The label of a board in messages and driver counters: its id and the fingers it drives.

    Args:
      board_id: the id in the board's EEPROM.
      input_index: the index of the input it takes (``hardware.input_map``; 0 is ``u1``).
      input_fingers: the fingers each input drives, 1-based.

    Returns:
      ``"board 1 (fingers 1, 3)"``; ``"board 1 (u3)"`` for an input without known fingers.
    """
    j = int(input_index)
    fingers = tuple(input_fingers[j]) if 0 <= j < len(input_fingers) else ()
    if not fingers:
        return f"board {board_id} (u{j + 1})"
    return f"board {board_id} (finger{'s' if len(fingers) > 1 else ''} {', '.join(str(f) for f in fingers)})"


class Ticker:
    """A fixed-rate schedule with deadline-miss accounting.

    Args:
      period: seconds between ticks.
      clock, sleep: injectable for tests (``time.monotonic``, ``time.sleep``).

    Attributes:
      misses: ticks whose time had already passed when :meth:`wait` was called.
      worst_late: the largest such lateness, seconds.
    """

    def __init__(self, period: float, *, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        self.period = float(period)
        self.clock, self._sleep = clock, sleep
        self.start()

    def start(self) -> None:
        self.t0 = self.t_start = self.clock()
        self.k = 0
        self.misses = 0
        self.worst_late = 0.0

    def wait(self) -> tuple[float, bool]:
        """Sleeps until the next tick.

        Returns:
          ``(t, missed)``: the time of this sample since :meth:`start` as measured (seconds;
          after a miss it is later than the nominal ``k * period``), and whether it was late.
        """
        self.k += 1
        target = self.t0 + self.k * self.period
        now = self.clock()
        if now > target:
            self.misses += 1
            self.worst_late = max(self.worst_late, now - target)
            self.t0 = now - self.k * self.period  # re-anchor: the next tick is one period from now
            return now - self.t_start, True
        self._sleep(target - now)
        return max(self.clock(), target) - self.t_start, False


class RigPlant:
    """Boards + mocap + arm as a plant.

    Every observation's ``info`` holds ``deadline_missed``, ``frame`` (the NatNet frame number
    of the sample), ``frames_lost`` (the client's count so far), ``object_height_mm`` (NaN
    without an object body) and ``arm`` (:attr:`arm_phase` when the sample was taken).

    Args:
      bank: the pneumatic bank (already opened and identified).
      mocap: a connected NatNet client.
      tracker: frame -> tips mapping.
      arm: anything with the :class:`~koopjax.hardware.arm.Arm` moves.
      sample_time: seconds (0.5 on the rig).
      max_occluded_steps: a tip missing for more consecutive samples than this is a fault.
      max_plate_lost_steps: the plate rigid body (which every tip is located from) missing
        for more consecutive samples than this is a fault (default 1: the second sample).
      lift_mm: lift height of the lift test, mm.
      lift_tolerance_mm: how far below the arm's rise the object may end and still be held.
      settle_s: wait after the pre-grasp move before the first sample.
      frame_timeout_s: seconds of ``clock`` that :meth:`reset` waits, after the pre-grasp move
        and settle, for a mocap frame newer than those already received.
      clock: the :class:`~koopjax.hardware.clock.Clock` of the sample schedule, the settle wait
        and the lift (the wall clock unless the whole rig is simulated).

    Attributes:
      io_time: seconds spent in board and mocap I/O during the last :meth:`step` (no sleep).
      ticker: the sample clock.
      arm_phase: where the arm is, as this plant moved it: ``""`` before the first reset, then
        ``"pre_grasp"``, ``"lifting"``, ``"lifted"``, ``"lowering"`` or ``"lowered"`` (during a
        move, the move's ``-ing``; after it, where it ended). Every observation's
        ``info["arm"]``.
    """

    state_names = STATE_NAMES
    input_names = INPUT_NAMES

    def __init__(self, bank: PneumaticBank, mocap: NatNetClient, tracker: TipTracker, arm, *,
                 sample_time: float = 0.5, max_occluded_steps: int = 6, max_plate_lost_steps: int = 1,
                 lift_mm: float = 100.0,
                 lift_tolerance_mm: float = 20.0, settle_s: float = 0.0, frame_timeout_s: float = 1.0,
                 on_close: Callable[[], None] | None = None, clock: Clock = WALL_CLOCK):
        self.clock = clock
        self.bank, self.mocap, self.tracker, self.arm = bank, mocap, tracker, arm
        self.sample_time = float(sample_time)
        self.max_occluded_steps = int(max_occluded_steps)
        self.max_plate_lost_steps = int(max_plate_lost_steps)
        self._plate_lost_run = 0
        self.lift_mm, self.lift_tolerance_mm = float(lift_mm), float(lift_tolerance_mm)
        self.settle_s = float(settle_s)
        self.frame_timeout_s = float(frame_timeout_s)
        self.arm_phase = ""
        self.ticker = Ticker(self.sample_time, clock=clock.now, sleep=clock.sleep)
        self.io_time = 0.0
        self._armed = False
        self._occluded_run = np.zeros(len(tracker.tip_ids), dtype=int)
        self._on_close = on_close
        self._closed = False

    # -- helpers ----------------------------------------------------------------------------
    def _observe(self, t: float, duty: np.ndarray, pressures: np.ndarray, missed: bool,
                 frame: Frame | None = None) -> Observation:
        frame = self.mocap.latest() if frame is None else frame
        if self.tracker.plate_body_id is not None and self.tracker.world_T_plate(frame) is None:
            # Every tip is expressed in the plate's frame: without the plate nothing is observed,
            # and the controller would hold its last input blind.
            self._plate_lost_run += 1
            if self._plate_lost_run > self.max_plate_lost_steps:
                raise SafetyError(f"mocap: the plate rigid body (id {self.tracker.plate_body_id}) is not "
                                  f"tracked for {self._plate_lost_run} consecutive samples (limit "
                                  f"{self.max_plate_lost_steps}); no tip can be located without it: check "
                                  "the plate's markers and Motive's rigid-body tracking")
        else:
            self._plate_lost_run = 0
        tips = self.tracker.tips(frame)
        hidden = np.isnan(tips.reshape(-1, 3)).any(axis=1)
        self._occluded_run = np.where(hidden, self._occluded_run + 1, 0)
        worst = int(self._occluded_run.argmax())
        if self._occluded_run[worst] > self.max_occluded_steps:
            raise SafetyError(f"mocap: tip {worst + 1} occluded for {self._occluded_run[worst]} consecutive "
                              f"samples (limit {self.max_occluded_steps}); check the markers and camera view")
        stats = self.mocap.stats
        info = {"deadline_missed": missed, "frame": frame.frame_number, "frames_lost": stats.lost,
                "object_height_mm": self.tracker.object_height(frame),
                "arm": self.arm_phase}
        return Observation(t, tips, pressures, duty, info)

    def _preflight(self, frames: int = 5, *, with_object: bool = True) -> None:
        """Before any pump is armed: the stream must carry every configured tip and body.

        Waits for up to ``frames`` sample periods for a frame with everything in it (a marker
        may flicker); a plate or tip that never appears is a wrong id in the config, reported
        now instead of as an occlusion after the pumps have run for seconds. A configured
        object body that is absent only warns: the lift is then judged by eye (and is not
        looked for at all when ``with_object`` is False: a run without an object, such as the
        unloaded constant-duty sets).

        Raises:
          HardwareError: a tip or the plate body is not in the stream.
        """
        problems = []
        for attempt in range(frames):
            problems = self.tracker.missing(self.mocap.latest())
            if not with_object:
                problems = [p for p in problems if not p.startswith("object")]
            if not problems:
                return
            self.clock.sleep(self.sample_time)
        fatal = [p for p in problems if not p.startswith("object")]
        if fatal:
            raise HardwareError("mocap pre-flight (no pump started): " + "; ".join(problems)
                                + ". Check mocap.tip_ids and mocap.plate_body_id in the rig config against Motive")
        warnings.warn(f"mocap pre-flight: {problems[0]}; the lift cannot be judged from mocap (check "
                      "mocap.object_body_id)", RuntimeWarning, stacklevel=3)

    def _frame_after_move(self) -> Frame:
        """The first mocap frame newer than every frame received by now (the end of the pre-grasp
        move and settle), polled every :data:`FRAME_POLL_S` seconds of ``clock``.

        A frame received by then may have been taken before the move ended (the newest one in
        the socket can be a frame period old: on the emulated rig, older than the simulator's
        reset, so it showed the previous trial's last sample), and the first sample of a trial
        must show the gripper at pre-grasp.

        Raises:
          HardwareError: no newer frame within ``frame_timeout_s``, or the stream stalled
            (the client's ``stall_timeout``) while waiting.
        """
        try:
            seen = self.mocap.latest().frame_number
        except SafetyError as err:
            raise HardwareError(f"mocap: the stream stalled during the pre-grasp move or settle, before the "
                                f"trial's first sample: {err}") from err
        t_end = self.clock.now()
        where = (f"mocap: no frame after the pre-grasp move, before the trial's first sample (the newest, frame "
                 f"{seen}, came before the move and settle ended)")
        while True:
            try:
                frame = self.mocap.latest()
            except SafetyError as err:  # the client's stall limit, reached while waiting
                raise HardwareError(f"{where}: {err}") from err
            if frame.frame_number > seen:
                return frame
            waited = self.clock.now() - t_end
            if waited >= self.frame_timeout_s:
                raise HardwareError(f"{where}: none in {waited:.3f} s (limit frame_timeout_s = "
                                    f"{self.frame_timeout_s} s); the stream stalled: check that Motive streams "
                                    "frames (unicast) to this machine")
            self.clock.sleep(FRAME_POLL_S)

    def driver_stats(self) -> dict:
        """The boards' link counters (commands, retries, garbage, stale replies, timeouts)."""
        return {board.name: dict(board.stats) for board in self.bank.boards}

    def clamp_duty(self, duty) -> np.ndarray:
        """The duties that :meth:`step` would put on the wire for ``duty`` (clamped, rounded)."""
        return self.bank.clamp(duty)

    # -- Plant ------------------------------------------------------------------------------
    def reset(self, *, object_id: int | None = None, plate: str = "symmetric", seed: int = 0) -> Observation:
        """Vents, puts the arm at pre-grasp, starts the sample clock and reads the first sample.

        The first sample is the first mocap frame newer than every frame received when the
        pre-grasp move and ``settle_s`` ended (see :meth:`_frame_after_move`); the sample clock
        starts when it has arrived. ``object_id``/``plate``/``seed`` are for the log only: on the
        rig the operator places the object and mounts the plate.

        Raises:
          HardwareError: the pre-flight failed, the arm did not move, or no mocap frame came
            after the move within ``frame_timeout_s`` (the stream stalled).
        """
        self.bank.safe_stop()
        self._armed = False
        self._preflight(with_object=object_id is not None)
        self.arm_phase = ""
        self.arm.pre_grasp()
        self.arm_phase = "pre_grasp"
        if self.settle_s:
            self.clock.sleep(self.settle_s)
        frame = self._frame_after_move()
        pressures = np.array([b.read_pressure() for b in self.bank.boards])
        self._occluded_run[:] = 0
        self._plate_lost_run = 0
        self.ticker.start()
        self.meta = {"object": object_id, "plate": plate, "seed": seed}
        return self._observe(0.0, np.zeros(self.bank.input_dim), pressures, False, frame)

    def step(self, duty) -> Observation:
        """Applies ``duty (2,)`` (clamped) now, waits for the next tick, returns that sample.

        Raises:
          SafetyError / HardwareError: non-finite duty, a board fault, watchdog expiry, a
            stalled stream or a long occlusion (the caller must :meth:`safe_stop`).
        """
        t_start = time.perf_counter()
        if not self._armed:
            self.bank.arm()
            self._armed = True
        applied, pressures = self.bank.apply(duty)
        t_sent = time.perf_counter()
        t, missed = self.ticker.wait()
        t_woke = time.perf_counter()
        obs = self._observe(t, applied, pressures, missed)
        self.io_time = (t_sent - t_start) + (time.perf_counter() - t_woke)
        return obs

    def lift_test(self, duty, hold_s: float = 3.0, record=None) -> GraspOutcome:
        """Lifts by ``lift_mm`` while holding ``duty`` (boards fed every period), holds, then lowers.

        Success: one settling period after the move, the object's tracked height has risen
        with the arm (within ``lift_tolerance_mm``) and stays there for every sample of the hold.
        Without an object rigid body in the tracker the outcome cannot be judged and ``success``
        is False with that reason. Whatever the outcome, the arm then moves back down by
        ``lift_mm`` with the boards still fed, so a held object is set on the table, not dropped
        when the caller vents (a fault during the test leaves that to the caller's safe stop:
        the pumps stop first and a held object falls).

        An arm with ``start_lift`` / ``start_lower`` (the simulated one) moves in this plant's
        clock and the plant steps until it reports the move done; any other arm's blocking
        ``lift`` / ``lower`` runs in a thread while the plant keeps stepping.

        Args:
          duty: ``(m,)`` duties held through the lift, the hold and the lowering, fractions.
          hold_s: hold time after the move, seconds.
          record: optional ``record(phase, observation)`` called with every sample taken
            (``phase``: ``"lift"``, ``"settle"``, ``"hold"`` or ``"lower"``), e.g. to log it as it comes.
        """
        def step(phase):
            obs = self.step(duty)
            if record is not None:
                record(phase, obs)
            return obs

        h0 = self.tracker.object_height(self.mocap.latest())
        self._move_arm("lift", self.lift_mm, lambda: step("lift"))  # raises HardwareError when it cannot lift
        outcome = self._judge_hold(h0, hold_s, step)
        self._move_arm("lower", self.lift_mm, lambda: step("lower"))
        return outcome

    def _judge_hold(self, h0: float, hold_s: float, step) -> GraspOutcome:
        """The outcome of the hold after a lift from object height ``h0`` (mm; NaN: not tracked)."""
        step("settle")  # one period for the object to settle (and the mocap to show the move)
        held, lifted = 0.0, float("nan")
        need = self.lift_mm - self.lift_tolerance_mm
        if not np.isfinite(h0):  # hold anyway, so the operator can judge it
            while held < hold_s:
                step("hold")
                held += self.sample_time
            return GraspOutcome(False, float("nan"), held, "object not tracked (no object rigid body "
                                                            "configured or visible): judge by eye")
        while True:
            obs = step("hold")
            lifted = obs.info["object_height_mm"] - h0
            if not np.isfinite(lifted):   # lost by the cameras, not necessarily by the fingers
                return GraspOutcome(False, float("nan"), held, f"object rigid body lost after {held:.1f} s of "
                                                                "hold: judge by eye")
            if lifted < need:
                reason = "slipped during lift" if held == 0.0 else f"slipped after {held:.1f} s of hold"
                return GraspOutcome(False, float(lifted), held, reason)
            if held >= hold_s:
                return GraspOutcome(True, float(lifted), held, "held")
            held += self.sample_time

    def _move_arm(self, move: str, height_mm: float, step) -> None:
        """``arm.lift`` or ``arm.lower`` by ``height_mm`` with ``step()`` (the boards fed) every period.

        An arm with ``start_<move>`` (the simulated one) moves in this plant's clock; any other
        arm's blocking move runs in a thread while this one keeps stepping. :attr:`arm_phase`
        reads ``"lifting"`` / ``"lowering"`` while it moves (every sample taken meanwhile) and
        ``"lifted"`` / ``"lowered"`` once it has arrived.
        """
        moving, arrived = {"lift": ("lifting", "lifted"), "lower": ("lowering", "lowered")}[move]
        start = getattr(self.arm, f"start_{move}", None)
        if start is not None:
            finished = start(height_mm)
            self.arm_phase = moving
            while not finished():
                step()
            self.arm_phase = arrived
            return
        done = threading.Event()
        failure: list[BaseException] = []

        def run():
            try:
                getattr(self.arm, move)(height_mm)
            except BaseException as err:  # noqa: BLE001 - reported below
                failure.append(err)
            finally:
                done.set()

        mover = threading.Thread(target=run, name=f"arm-{move}", daemon=True)
        self.arm_phase = moving
        mover.start()
        while not done.is_set():  # keep the pumps commanded (and the watchdog fed) during the move
            step()
        mover.join()
        if failure:
            raise HardwareError(f"arm: {move} failed ({failure[0]})") from failure[0]
        self.arm_phase = arrived

    def safe_stop(self) -> list[str]:
        """Pumps off and vent on every board; never raises. Returns unconfirmed-stop messages."""
        self._armed = False
        return self.bank.safe_stop()

    def close(self) -> None:
        """Stops the boards, then releases serial ports, the mocap socket and the arm."""
        if self._closed:
            return
        self._closed = True
        self.safe_stop()
        self.bank.close()
        self.mocap.close()
        self.arm.close()
        if self._on_close is not None:
            self._on_close()


def build_rig_plant(config) -> RigPlant:
    """Opens the real rig from a config (``configs/rig.py``): boards, mocap, arm.

    Args:
      config: the run config; uses ``sample_time`` and the ``hardware``, ``mocap`` and ``arm``
        sections.

    Returns:
      A :class:`RigPlant` with every board identified and the mocap stream connected.

    Raises:
      HardwareError / ConfigError: a device cannot be reached or misidentifies itself (what
        was already opened is closed again first).

    Not jittable: opens serial ports, a UDP socket and the arm.
    """
    from koopjax.errors import ConfigError
    from koopjax.hardware.arm import InterbotixArm, Pose, SimulatedArm
    from koopjax.hardware.programmable_air import ProgrammableAirBoard

    hw, mc, ac = config.hardware, config.mocap, config.arm
    ports = hw.ports                      # --config.hardware.ports=A,B arrives as one string, "A,B"
    if isinstance(ports, str) or any("," in str(p) for p in ports):
        raise ConfigError(f"hardware.ports must be a tuple of port names, one per board; got {ports!r}. On the "
                          "command line: '--config.hardware.ports=(\"/dev/ttyUSB0\", \"/dev/ttyUSB1\")'")
    for key in ("board_ids", "input_map"):
        if isinstance(hw[key], str):
            raise ConfigError(f"hardware.{key} must be a tuple, one entry per board, e.g. (1, 2); got {hw[key]!r}")
    if len(hw.ports) != len(hw.board_ids) or len(hw.ports) != len(hw.input_map):
        raise ConfigError(f"hardware.ports, hardware.board_ids and hardware.input_map must have the same length "
                          f"(one entry per board); got {len(hw.ports)}, {len(hw.board_ids)} and {len(hw.input_map)}")
    calibration = np.asarray(mc.calibration, dtype=float)
    if calibration.size != 16:
        raise ConfigError(f"mocap.calibration must be the 4x4 homogeneous transform from Motive's frame to the "
                          f"plate frame (16 numbers, row by row); got {calibration.size} numbers")
    calibration = calibration.reshape(4, 4)
    opened, client = [], None
    try:
        for url, bid, j in zip(hw.ports, hw.board_ids, hw.input_map):
            opened.append(ProgrammableAirBoard(
                url, bid, duty_min=hw.duty_min, duty_max=hw.duty_max, baudrate=hw.baudrate,
                reply_timeout=hw.reply_timeout, retries=hw.retries, boot_timeout=hw.boot_timeout,
                watchdog_ms=hw.watchdog_ms, name=board_name(bid, j)))
        bank = PneumaticBank(opened, hw.input_map, hw.duty_min, hw.duty_max)
        client = NatNetClient((mc.server_host, mc.command_port), local=(mc.local_host, 0),
                              stall_timeout=mc.stall_timeout)
        tracker = TipTracker(list(mc.tip_ids), plate_body_id=mc.plate_body_id, calibration=calibration,
                             length_scale=mc.length_scale, object_body_id=mc.object_body_id)
        if ac.backend == "interbotix":
            arm = InterbotixArm(Pose(*ac.pre_grasp), robot_model=ac.robot_model, moving_time=ac.moving_time)
        elif ac.backend == "simulated":
            arm = SimulatedArm()
        else:
            raise ConfigError(f"arm.backend {ac.backend!r}: choose 'interbotix' or 'simulated'")
    except BaseException:
        if client is not None:
            client.close()
        for b in opened:
            try:
                b.stop()
            except Exception:  # noqa: BLE001
                pass
            b.close()
        raise
    return RigPlant(bank, client, tracker, arm, sample_time=config.sample_time,
                    max_occluded_steps=mc.max_occluded_steps,
                    max_plate_lost_steps=mc.get("max_plate_lost_steps", 1), lift_mm=ac.lift_mm,
                    lift_tolerance_mm=ac.lift_tolerance_mm, settle_s=ac.settle_s,
                    frame_timeout_s=mc.get("frame_timeout_s", 1.0))
