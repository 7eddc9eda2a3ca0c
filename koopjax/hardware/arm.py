"""The ReactorX 150 arm behind a four-move interface, with an Interbotix and a simulated backend.

Not jittable: moves a robot (or pretends to).

The rig needs five moves (``DESIGN.md`` §3): ``home``, ``pre_grasp`` (plate lowered around the
object), ``lift`` (straight up by a given height), ``lower`` (straight back down by a height: a
lifted object is set down before the gripper vents) and ``sleep`` (folded, torque safe).
:class:`InterbotixArm` imports Interbotix's Python API only when constructed, so koopjax
installs and tests without ROS; :class:`SimulatedArm` stands in for it on the emulated rig.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Protocol, runtime_checkable

from koopjax.errors import ConfigError, HardwareError
from koopjax.hardware.clock import WALL_CLOCK, Clock


class Pose(NamedTuple):
    """End-effector pose target: position in metres (arm base frame), pitch in radians."""

    x: float
    y: float
    z: float
    pitch: float = 0.0


@runtime_checkable
class Arm(Protocol):
    """What the rig plant needs from the arm. Every move blocks until it is done."""

    def home(self) -> None: ...

    def pre_grasp(self) -> None: ...

    def lift(self, height_mm: float) -> None: ...

    def lower(self, height_mm: float) -> None: ...

    def sleep(self) -> None: ...

    def close(self) -> None: ...


class InterbotixArm:
    """ReactorX 150 through ``interbotix_xs_modules`` (ROS 1 or ROS 2 layout).

    Args:
      pre_grasp_pose: the pose that puts the plate around the object.
      robot_model: Interbotix model name (``"rx150"``).
      moving_time: seconds per move (slow and smooth: the plate carries a grasp).

    Raises:
      HardwareError: the Interbotix packages are not importable (not a ROS machine).
    """

    def __init__(self, pre_grasp_pose: Pose, *, robot_model: str = "rx150", moving_time: float = 2.0):
        self.pre_grasp_pose = Pose(*pre_grasp_pose)
        self.moving_time = float(moving_time)
        self._shutdown = None
        try:  # ROS 2 layout first, then ROS 1
            from interbotix_xs_modules.xs_robot.arm import InterbotixManipulatorXS
            from interbotix_common_modules.common_robot.robot import robot_shutdown, robot_startup
        except ImportError:
            robot_startup = robot_shutdown = None
            try:
                from interbotix_xs_modules.arm import InterbotixManipulatorXS
            except ImportError as err:
                raise HardwareError("the ReactorX 150 needs Interbotix's Python API (interbotix_xs_modules) "
                                    "and a running xs_sdk; install the Interbotix ROS packages, or use "
                                    "--plant emulated / arm.backend='simulated'") from err
        self._bot = InterbotixManipulatorXS(robot_model=robot_model, group_name="arm", gripper_name=None)
        if robot_startup is not None:
            robot_startup()
            self._shutdown = robot_shutdown

    def home(self) -> None:
        self._bot.arm.go_to_home_pose(moving_time=self.moving_time)

    def pre_grasp(self) -> None:
        p = self.pre_grasp_pose
        _, ok = self._bot.arm.set_ee_pose_components(x=p.x, y=p.y, z=p.z, pitch=p.pitch,
                                                     moving_time=self.moving_time)
        if not ok:
            raise HardwareError(f"arm: no inverse-kinematics solution for the pre-grasp pose {p}; "
                                "adjust arm.pre_grasp in the rig config")

    def lift(self, height_mm: float) -> None:
        ok = self._bot.arm.set_ee_cartesian_trajectory(z=height_mm / 1000.0, moving_time=self.moving_time)
        if ok is False:
            raise HardwareError(f"arm: the straight lift of {height_mm} mm is not reachable from here")

    def lower(self, height_mm: float) -> None:
        ok = self._bot.arm.set_ee_cartesian_trajectory(z=-height_mm / 1000.0, moving_time=self.moving_time)
        if ok is False:
            raise HardwareError(f"arm: the straight move {height_mm} mm down is not reachable from here")

    def sleep(self) -> None:
        self._bot.arm.go_to_sleep_pose(moving_time=self.moving_time)

    def close(self) -> None:
        if self._shutdown is not None:
            self._shutdown()
            self._shutdown = None


class SimulatedArm:
    """An arm that only keeps track of where it is, and tells a listener.

    A move takes ``moving_time`` on ``clock`` and, when ``moving`` is given, lasts until that
    also reports the motion over: the emulated rig's arm moves the simulated plate over time
    (``on_start`` starts the physics' move, ``moving`` says whether the physics still runs it),
    so the move ends when the plate has arrived, however long that takes on the clock.

    Args:
      on_move: called as ``on_move(phase, lift_mm)`` after every move (the emulated rig moves
        the plate in the mocap scene and the simulator accordingly).
      moving_time: seconds each move takes at least on ``clock`` (0 in tests).
      clock: the :class:`~koopjax.hardware.clock.Clock` moves take their time on (the
        emulated rig's clock; the wall clock by default).
      on_start: called as ``on_start(phase, from_mm, to_mm)`` when a move begins (``phase`` the
        one it will end in; heights above the pre-grasp pose, mm), before any time passes.
      moving: ``moving()`` is True while the motion that ``on_start`` began still runs; None:
        the move is over once ``moving_time`` has passed. It may raise to abort the move (the
        error reaches the caller of the move or of ``finished()``).
      poll_s: clock seconds a blocking move sleeps between two looks at ``moving``.

    Attributes:
      phase: ``"sleep"``, ``"home"``, ``"pre_grasp"``, ``"lifted"`` or ``"lowered"`` (back at the
        grasp height after a lift, the object set down). It changes when a move arrives: during
        a lift it still reads ``"pre_grasp"`` (the rig plant's ``arm_phase`` names the move).
      lift_mm: height above the pre-grasp pose, mm.
      moves: the history of phases.

    Raises:
      ConfigError: a negative ``moving_time`` or a ``poll_s`` that is not positive.
    """

    def __init__(self, on_move: Callable[[str, float], None] | None = None, moving_time: float = 0.0,
                 clock: Clock | None = None, *, on_start: Callable[[str, float, float], None] | None = None,
                 moving: Callable[[], bool] | None = None, poll_s: float = 0.01):
        self.on_move = on_move
        self.moving_time = float(moving_time)
        self.poll_s = float(poll_s)
        if not (self.moving_time >= 0.0 and self.poll_s > 0.0):
            raise ConfigError(f"SimulatedArm: moving_time ({moving_time} s) must be >= 0 and poll_s ({poll_s} s) > 0")
        self.clock = WALL_CLOCK if clock is None else clock
        self.on_start, self.moving = on_start, moving
        self.phase = "sleep"
        self.lift_mm = 0.0
        self.moves: list[str] = []

    def _arrive(self, phase: str, lift_mm: float) -> None:
        self.phase, self.lift_mm = phase, lift_mm
        self.moves.append(phase)
        if self.on_move is not None:
            self.on_move(phase, lift_mm)

    def _begin(self, phase: str, lift_mm: float) -> float:
        """Tells ``on_start`` and returns the earliest arrival time on the clock."""
        if self.on_start is not None:
            self.on_start(phase, self.lift_mm, lift_mm)
        return self.clock.now() + self.moving_time

    def _in_motion(self) -> bool:
        return self.moving is not None and bool(self.moving())

    def _move(self, phase: str, lift_mm: float) -> None:
        self._begin(phase, lift_mm)
        self.clock.sleep(self.moving_time)
        while self._in_motion():
            self.clock.sleep(self.poll_s)
        self._arrive(phase, lift_mm)

    def home(self) -> None:
        self._move("home", 0.0)

    def pre_grasp(self) -> None:
        self._move("pre_grasp", 0.0)

    def _lift_target(self, height_mm: float) -> float:
        if self.phase not in ("pre_grasp", "lifted"):
            raise HardwareError(f"arm: lift requested from phase {self.phase!r}; move to pre-grasp first")
        return self.lift_mm + float(height_mm)

    def lift(self, height_mm: float) -> None:
        self._move("lifted", self._lift_target(height_mm))

    def _lower_target(self, height_mm: float) -> float:
        if self.phase != "lifted":
            raise HardwareError(f"arm: lower requested from phase {self.phase!r}; only a lifted arm lowers")
        return max(0.0, self.lift_mm - float(height_mm))

    def lower(self, height_mm: float) -> None:
        self._move("lowered", self._lower_target(height_mm))

    def _start(self, phase: str, target: float) -> Callable[[], bool]:
        arrival = self._begin(phase, target)
        done = [False]

        def finished() -> bool:
            if not done[0] and self.clock.now() >= arrival and not self._in_motion():
                done[0] = True
                self._arrive(phase, target)
            return done[0]

        return finished

    def start_lift(self, height_mm: float) -> Callable[[], bool]:
        """Starts a lift without blocking; the caller keeps time moving (it runs the sample clock).

        Returns:
          ``finished()``: False until ``moving_time`` has passed on the arm's clock and
          ``moving()`` (if given) reports the motion over; the first call after that completes
          the move (``on_move`` runs in the caller's thread) and returns True, as does every
          later call.

        Raises:
          HardwareError: not at pre-grasp or already lifted.
        """
        return self._start("lifted", self._lift_target(height_mm))

    def start_lower(self, height_mm: float) -> Callable[[], bool]:
        """:meth:`lower` without blocking, as :meth:`start_lift`.

        Raises:
          HardwareError: the arm is not lifted.
        """
        return self._start("lowered", self._lower_target(height_mm))

    def sleep(self) -> None:
        self._move("sleep", 0.0)

    def close(self) -> None:
        pass
