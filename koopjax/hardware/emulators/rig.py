"""The emulated rig: two firmware emulators and a NatNet stream, driven by a physics model.

Not jittable: threads, sockets, a pty, and a physics engine stepping in wall-clock time.

A physics thread advances the physics by one of its periods every ``period / time_scale``
wall seconds, with the pump duties the firmware emulators are *actually* applying (0 when a
board is stopped, vented or disarmed), and publishes the result: tip positions and the object
to the NatNet emulator, chamber pressures to the firmware emulators. The real host driver,
NatNet client and run loop then talk to it exactly as to the rig (:meth:`EmulatedRig.make_plant`).

Physics is anything with :class:`Physics`'s two methods; :class:`PlantPhysics` adapts a
:class:`koopjax.plants.interface.Plant` such as the MuJoCo ``GripperSim``.
"""

from __future__ import annotations

import threading
import time
from typing import NamedTuple, Protocol

import numpy as np

from koopjax.hardware.arm import SimulatedArm
from koopjax.hardware.emulators.firmware import FirmwareEmulator
from koopjax.hardware.emulators.natnet_server import (OBJECT_BODY_ID, PLATE_BODY_ID, NatNetEmulator, Scene,
                                                      default_tip_ids)

PLATE_HOME_M = np.array([0.0, 0.0, 0.30])  # plate origin in the world at pre-grasp, metres
OBJECT_REST_M = np.array([0.0, 0.0, 0.20])  # object position at rest, metres


class PhysicsSample(NamedTuple):
    """One physics output: ``tips_mm (9,)`` plate frame, ``pressures_kpa (2,)``, ``object_lift_mm``
    (object height above its rest position, NaN when there is no object)."""

    tips_mm: np.ndarray
    pressures_kpa: np.ndarray
    object_lift_mm: float


class Physics(Protocol):
    sample_time: float  # simulated seconds per advance

    def advance(self, duty: np.ndarray, vented: np.ndarray) -> PhysicsSample: ...

    def arm_moved(self, phase: str, lift_mm: float) -> None: ...


class PlantPhysics:
    """Physics from a :class:`~koopjax.plants.interface.Plant` (the MuJoCo simulator).

    A stopped board maps to the plant's own ``safe_stop`` (a plant clamps every duty into
    its working window, so "pump off" can only be expressed that way); the arm's lift becomes
    the plant's ``lift_test`` with the duty in force, and its outcome moves the object.

    Args:
      plant: the plant; ``reset`` is called with ``reset_kwargs``.
    """

    def __init__(self, plant, **reset_kwargs):
        self.plant = plant
        self.sample_time = float(plant.sample_time)
        self._reset_kwargs = reset_kwargs
        self._obs = plant.reset(**reset_kwargs)
        self._stopped = True
        self._duty = np.zeros(len(plant.input_names))
        self._lift = 0.0
        self.outcome = None

    def _sample(self) -> PhysicsSample:
        p = np.asarray(self._obs.pressures, dtype=float).reshape(-1)
        p = np.resize(p, 2) if p.size else np.full(2, np.nan)
        return PhysicsSample(np.asarray(self._obs.tips, dtype=float), p, self._lift)

    def advance(self, duty, vented) -> PhysicsSample:
        duty = np.asarray(duty, dtype=float)
        if np.all(duty == 0.0):
            if not self._stopped:
                self.plant.safe_stop()
                self._stopped = True
            return self._sample()
        # A plant cannot run one board and stop the other; an idle board holds the window floor.
        self._stopped = False
        self._duty = duty
        self._obs = self.plant.step(duty)
        return self._sample()

    def arm_moved(self, phase: str, lift_mm: float) -> None:
        if phase == "pre_grasp":
            self._obs = self.plant.reset(**self._reset_kwargs)
            self._lift = 0.0 if self._reset_kwargs.get("object_id") is not None else float("nan")
        elif phase == "lifted" and lift_mm > 0:
            self.outcome = self.plant.lift_test(self._duty, hold_s=0.0)
            self._lift = float(self.outcome.lifted_mm) if self.outcome.success else 0.0


class EmulatedRig:
    """Firmware emulators (board ids 1 and 2) + NatNet emulator + simulated arm over a physics.

    Args:
      physics: a :class:`Physics`.
      transport: ``"socket"`` or ``"pty"`` for the boards.
      time_scale: simulated seconds per wall second (tests run the 0.5 s period faster).
      natnet_rate: mocap frame rate, Hz.
      seed: packet-loss RNG seed.

    Attributes:
      boards: the two :class:`FirmwareEmulator` (index 0: board 1).
      natnet: the :class:`NatNetEmulator`.
      arm: the :class:`SimulatedArm` to give the plant.
      wall_period: seconds of wall clock per physics step.
    """

    def __init__(self, physics: Physics, *, transport: str = "socket", time_scale: float = 1.0,
                 natnet_rate: float = 60.0, seed: int = 0, boot_delay: float = 0.02):
        self.physics = physics
        self.wall_period = physics.sample_time / float(time_scale)
        self.boards = [FirmwareEmulator(1, transport=transport, boot_delay=boot_delay),
                       FirmwareEmulator(2, transport=transport, boot_delay=boot_delay)]
        self.natnet = NatNetEmulator(rate_hz=natnet_rate, seed=seed)
        self.arm = SimulatedArm(on_move=self._arm_moved)
        self.lift_mm = 0.0
        self.steps = 0
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._publish(physics.advance(np.zeros(2), np.ones(2, bool)))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulated-rig-physics", daemon=True)
        self._thread.start()

    def _arm_moved(self, phase: str, lift_mm: float) -> None:
        with self._lock:
            self.physics.arm_moved(phase, lift_mm)
            self.lift_mm = lift_mm

    def _publish(self, sample: PhysicsSample) -> None:
        for board, p in zip(self.boards, sample.pressures_kpa):
            board.core.pressure_kpa = float(p) if np.isfinite(p) else 0.0
        plate = PLATE_HOME_M + np.array([0.0, 0.0, self.lift_mm / 1000.0])
        obj = None
        if np.isfinite(sample.object_lift_mm):
            obj = OBJECT_REST_M + np.array([0.0, 0.0, sample.object_lift_mm / 1000.0])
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
            duty = np.array([b.core.duty for b in self.boards])
            vented = np.array([b.core.valve == "VENT" for b in self.boards])
            try:
                with self._lock:
                    sample = self.physics.advance(duty, vented)
                self._publish(sample)
                self.steps += 1
            except Exception as err:  # noqa: BLE001 - surfaced by tests through .error
                self.error = err
                return

    @property
    def all_safe(self) -> bool:
        """Every board has its pumps off and is vented (checked on the firmware side)."""
        return all(b.core.is_safe for b in self.boards)

    def tip_ids(self) -> list[int]:
        return default_tip_ids(len(self.natnet.tip_ids))

    def make_plant(self, *, duty_min: float = 0.20, duty_max: float = 0.35, reply_timeout: float = 0.2,
                   watchdog_ms: int = 1000, stall_timeout: float | None = None, max_occluded_steps: int = 6,
                   lift_mm: float = 100.0, swap_ports: bool = False):
        """A :class:`~koopjax.hardware.rig_plant.RigPlant` over the real driver and client.

        ``swap_ports`` connects the port of board 2 where board 1 is expected (the wrong-identity
        fault).
        """
        from koopjax.hardware.natnet import NatNetClient, TipTracker
        from koopjax.hardware.programmable_air import PneumaticBank, ProgrammableAirBoard
        from koopjax.hardware.rig_plant import RigPlant

        urls = [b.url for b in self.boards]
        if swap_ports:
            urls = urls[::-1]
        boards = []
        try:
            for i, (url, name) in enumerate(zip(urls, ("board 1 (fingers 1, 3)", "board 2 (finger 2)"))):
                boards.append(ProgrammableAirBoard(url, i + 1, duty_min=duty_min, duty_max=duty_max,
                                                   reply_timeout=reply_timeout, boot_timeout=0.5,
                                                   watchdog_ms=watchdog_ms, name=name))
        except Exception:
            for b in boards:
                b.close()
            raise
        bank = PneumaticBank(boards, (0, 1), duty_min, duty_max)
        stall = stall_timeout if stall_timeout is not None else max(0.25, 0.5 * self.wall_period)
        client = NatNetClient(self.natnet.address, stall_timeout=stall)
        tracker = TipTracker(self.tip_ids(), plate_body_id=PLATE_BODY_ID, object_body_id=OBJECT_BODY_ID)
        return RigPlant(bank, client, tracker, self.arm, sample_time=self.wall_period,
                        max_occluded_steps=max_occluded_steps, lift_mm=lift_mm)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for b in self.boards:
            b.close()
        self.natnet.close()
