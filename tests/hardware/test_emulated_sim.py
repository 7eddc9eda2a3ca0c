"""End to end: the real driver, NatNet client and run loop grasp a simulated object.

The MuJoCo ``GripperSim`` feeds the firmware emulators (pressures) and the NatNet emulator
(tips, plate, object); the run loop only sees the wire protocols. The rig runs on a simulated
clock, so the physics between two samples is the same on a loaded machine as on an idle one.
"""

import numpy as np
import pytest

from hw_fakes import REPLY_TIMEOUT, constant_controller
from koopjax.data.dataset import read_dataset
from koopjax.hardware.clock import SimulatedClock
from koopjax.hardware.emulators.rig import EmulatedRig, SimPhysics
from koopjax.hardware.runloop import run_trial

sim_module = pytest.importorskip("koopjax.plants.sim")


@pytest.fixture
def sim_rig():
    sim = sim_module.GripperSim(occlusion_rate=0.0)
    rig = EmulatedRig(SimPhysics(sim, object_id=1, seed=3), time_scale=5.0, natnet_rate=60.0,
                      clock=SimulatedClock())
    plant = rig.make_plant(watchdog_ms=600, reply_timeout=REPLY_TIMEOUT)
    yield rig, plant, sim
    plant.close()
    rig.close()


def test_grasp_and_lift_a_simulated_object_over_the_wire(sim_rig, tmp_path):
    rig, plant, sim = sim_rig
    res = run_trial(plant, constant_controller((0.32, 0.32)), steps=14, log_dir=tmp_path, trial="grasp",
                    object_id=1, lift=True, hold_s=0.5)
    assert rig.error is None and res.fault is None
    tr = read_dataset(tmp_path).trial("grasp")
    assert tr.num_samples == 15 and tr.metadata["object"] == 1
    # mocap tips over the wire agree with the simulator's truth at the end (noise ~ mm)
    truth = sim.true_tips_mm()
    assert np.nanmax(np.abs(tr.X[-1] - truth)) < 15.0
    # the fingers closed under pressure: tips moved inward (radial distance dropped)
    r = lambda X: np.linalg.norm(X.reshape(3, 3)[:, :2], axis=1)  # noqa: E731
    assert np.all(r(tr.X[-1]) < r(tr.X[0]) - 2.0)
    # board sensors over the wire report the sim's chamber pressure
    assert rig.boards[0].core.pressure_kpa > 5.0
    # the mocap-based judgement agrees with the simulator's own lift check
    assert rig.physics.outcome is not None
    assert res.outcome.success and rig.physics.outcome.success, (res.outcome, rig.physics.outcome)
    # ... and the lift measured through the mocap stream is the simulator's true rise
    true_rise = rig.physics.object_z_before_lower_mm - rig.physics.object_z_before_lift_mm
    assert res.outcome.lifted_mm == pytest.approx(true_rise, abs=2.0)
    # then the arm came back down to the grasp height with the boards fed: the object ends within
    # the grasp's slack of where it stood (measured 11 mm: it slid up in the fingers during the
    # lift) instead of falling the whole lift when the gripper vents
    assert rig.arm.phase == "lowered" and rig.arm.lift_mm == 0.0
    assert sim.object_position_mm()[2] - rig.physics.object_z_before_lift_mm < 15.0 < true_rise
    assert rig.arm.moves[-2:] == ["lifted", "lowered"]
    assert rig.all_safe
