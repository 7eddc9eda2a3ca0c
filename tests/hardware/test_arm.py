"""The arm interface: lazy Interbotix import, the call mapping, and the simulated backend."""

import sys
import types

import pytest

from koopjax.errors import HardwareError
from koopjax.hardware.arm import Arm, InterbotixArm, Pose, SimulatedArm


def test_without_ros_the_interbotix_backend_says_what_to_install(monkeypatch):
    for name in ("interbotix_xs_modules", "interbotix_xs_modules.arm", "interbotix_xs_modules.xs_robot.arm"):
        monkeypatch.setitem(sys.modules, name, None)  # importing it raises ImportError
    with pytest.raises(HardwareError, match="interbotix_xs_modules.*--plant emulated"):
        InterbotixArm(Pose(0.25, 0.0, 0.12))


def test_interbotix_calls_and_units(monkeypatch):
    calls = []

    class FakeArmGroup:  # records the Interbotix ROS 1 arm-group API calls
        def go_to_home_pose(self, moving_time):
            calls.append(("home", moving_time))

        def go_to_sleep_pose(self, moving_time):
            calls.append(("sleep", moving_time))

        def set_ee_pose_components(self, x, y, z, pitch, moving_time):
            calls.append(("pose", x, y, z, pitch))
            return None, True

        def set_ee_cartesian_trajectory(self, z, moving_time):
            calls.append(("cartesian z", z))
            return True

    class FakeBot:
        def __init__(self, robot_model, group_name, gripper_name):
            calls.append(("init", robot_model, group_name, gripper_name))
            self.arm = FakeArmGroup()

    ros1 = types.ModuleType("interbotix_xs_modules.arm")
    ros1.InterbotixManipulatorXS = FakeBot
    monkeypatch.setitem(sys.modules, "interbotix_xs_modules.xs_robot.arm", None)
    monkeypatch.setitem(sys.modules, "interbotix_xs_modules", types.ModuleType("interbotix_xs_modules"))
    monkeypatch.setitem(sys.modules, "interbotix_xs_modules.arm", ros1)
    arm = InterbotixArm(Pose(0.25, 0.0, 0.12, 1.2), moving_time=1.5)
    assert isinstance(arm, Arm)
    arm.home()
    arm.pre_grasp()
    arm.lift(80.0)
    arm.lower(80.0)
    arm.sleep()
    arm.close()
    assert calls == [("init", "rx150", "arm", None), ("home", 1.5), ("pose", 0.25, 0.0, 0.12, 1.2),
                     ("cartesian z", pytest.approx(0.08)), ("cartesian z", pytest.approx(-0.08)), ("sleep", 1.5)]


def test_simulated_arm_phases_and_listener():
    seen = []
    arm = SimulatedArm(on_move=lambda phase, mm: seen.append((phase, mm)))
    with pytest.raises(HardwareError, match="pre-grasp first"):
        arm.lift(10.0)
    arm.home()
    arm.pre_grasp()
    with pytest.raises(HardwareError, match="only a lifted arm lowers"):
        arm.lower(10.0)
    arm.lift(50.0)
    arm.lift(30.0)
    arm.lower(80.0)
    arm.sleep()
    assert seen == [("home", 0.0), ("pre_grasp", 0.0), ("lifted", 50.0), ("lifted", 80.0), ("lowered", 0.0),
                    ("sleep", 0.0)]
