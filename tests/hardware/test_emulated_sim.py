"""End to end: the real driver, NatNet client and run loop grasp a simulated object.

The MuJoCo ``GripperSim`` feeds the firmware emulators (pressures) and the NatNet emulator
(tips, plate, object); the run loop only sees the wire protocols. The rig runs on a simulated
clock, so the physics between two samples is the same on a loaded machine as on an idle one.
"""

import math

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


def _lift_on_the_rig(rig, plant, sim, duty, steps):
    """Grasps for ``steps`` samples at ``duty``, then runs the plant's lift test, recording the plate
    height the mocap stream shows at every sample (mm, world z)."""
    plant.reset(object_id=1)
    for _ in range(steps):
        plant.step([duty, duty])
    rows = []

    def plate_mm():
        T = plant.tracker.world_T_plate(plant.mocap.latest())
        return float(T[2, 3] * 1000.0)

    def record(phase, obs):
        rows.append((phase, obs.t, plate_mm(), obs.info["object_height_mm"], len(rig.boards[0].core.set_log)))

    before = ("before", plant.ticker.k * plant.sample_time, plate_mm(),
              plant.tracker.object_height(plant.mocap.latest()), len(rig.boards[0].core.set_log))
    outcome = plant.lift_test(np.array([duty, duty]), hold_s=0.5, record=record)
    return outcome, [before] + rows


def test_the_emulated_arm_lifts_over_several_samples_and_the_cameras_see_the_plate_rise(sim_rig):
    rig, plant, sim = sim_rig
    arm = sim.params.arm
    outcome, rows = _lift_on_the_rig(rig, plant, sim, 0.32, 14)
    phases = [r[0] for r in rows]
    # 80 mm at 40 mm/s is 2 s of emulated time: 4 samples of 0.5 s, each with a duty on the wire
    n_lift = math.ceil(arm.lift_mm / arm.speed_mm_s / sim.sample_time - 1e-9)
    assert n_lift == 4 and phases.count("lift") == n_lift and phases.count("lower") == n_lift
    lift = rows[:n_lift + 2]                                  # before, the lift samples, the settle
    assert [r[0] for r in lift] == ["before"] + ["lift"] * n_lift + ["settle"]
    assert np.diff([r[4] for r in lift]).tolist() == [1] * (n_lift + 1)   # one SET per sample
    assert np.allclose(np.diff([r[1] for r in lift]), plant.sample_time)  # emulated time passed
    # the plate rises step by step (about 20 mm a sample), never in one jump
    plate = np.array([r[2] for r in lift])
    rises = np.diff(plate)
    assert np.all(rises > 0) and rises.max() < 1.5 * arm.speed_mm_s * sim.sample_time
    assert plate[-1] - plate[0] == pytest.approx(arm.lift_mm, abs=3.0)
    # ... and the held object with it; both judgements say held
    obj = np.array([r[3] for r in lift])
    assert np.all(np.diff(obj) > 0) and obj[-1] - obj[0] > 0.5 * arm.lift_mm
    assert outcome.success and rig.physics.outcome.success, (outcome, rig.physics.outcome)
    # the lowering comes down the same way and sets the object on the table
    lower = np.array([r[2] for r in rows if r[0] in ("hold", "lower")][-n_lift - 1:])
    assert np.all(np.diff(lower) < 0) and lower[0] - lower[-1] == pytest.approx(arm.lift_mm, abs=3.0)
    assert rig.arm.moves[-2:] == ["lifted", "lowered"] and not sim.arm_moving


def test_a_non_grasp_still_fails_while_the_plate_rises_without_the_object(sim_rig):
    rig, plant, sim = sim_rig
    outcome, rows = _lift_on_the_rig(rig, plant, sim, 0.20, 2)
    lift = [r for r in rows if r[0] in ("before", "lift", "settle")]
    assert len(lift) == 6 and np.all(np.diff([r[2] for r in lift]) > 0)
    assert abs(lift[-1][3] - lift[0][3]) < 5.0              # the object stayed on the table
    assert not outcome.success and "slipped" in outcome.reason
    assert rig.physics.outcome is not None and not rig.physics.outcome.success


def test_the_shell_log_says_the_arm_is_lifting_and_lowering_while_it_moves(sim_rig, tmp_path):
    import json

    rig, plant, sim = sim_rig
    run_trial(plant, constant_controller((0.32, 0.32)), steps=3, log_dir=tmp_path, trial="t0", object_id=1,
              lift=True, hold_s=0.5)
    records = [json.loads(line) for line in (tmp_path / "shell" / "t0.jsonl").read_text().splitlines()]
    assert {r["plant"]["arm"] for r in records if "k" in r} == {"pre_grasp"}
    arm = [(r["lift"], r["plant"]["arm"]) for r in records if "lift" in r]
    # every sample of the moves is logged as taken during them (the arm's own phase changes on arrival)
    assert {phase for phase, _ in arm} == {"lift", "settle", "hold", "lower"}
    assert all(where == {"lift": "lifting", "settle": "lifted", "hold": "lifted", "lower": "lowering"}[phase]
               for phase, where in arm), arm
    assert plant.arm_phase == "lowered" == rig.arm.phase
