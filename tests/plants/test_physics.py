"""Physics sanity of the simulated gripper (behaviour, not snapshots)."""

import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from koopjax.errors import ConfigError
from koopjax.plants.interface import GraspOutcome, Plant
from koopjax.plants.mjcf import constant_curvature_tips_mm
from koopjax.plants.params import OBJECTS, PLATES, SimParams, free_tip_angle_deg
from koopjax.plants.sim import GripperSim, LiftStart, arm_ramp, judge_lift



def _steady_tips(sim, duty, seconds=12.0, plate="symmetric"):
    sim.reset(object_id=None, plate=plate, seed=0, descend=False)
    sim.advance(seconds, duty)
    return sim.true_tips_mm().reshape(3, 3), sim.true_pressures_kpa()


def test_is_a_plant():
    assert isinstance(GripperSim(), Plant)


def test_rest_pose_hangs_from_the_mounts(sim):
    sim.reset(object_id=None, plate="asymmetric", seed=0, descend=False)
    tips = sim.true_tips_mm().reshape(3, 3)
    for i, (mx, my) in enumerate(PLATES["asymmetric"].mounts_mm):
        # only gravity sag, a fraction of a millimetre
        np.testing.assert_allclose(tips[i], [mx, my, -100.0], atol=1.0)


def _static_chain_tip(finger, pressure_kpa, g=9.81):
    """Float64 oracle: static equilibrium of the planar hinge chain under pressure and gravity.

    Returns the tip's (inward, down) offsets from the mount, mm. Joint ``j`` balances
    ``k theta_j = M_p - g sum_{k >= j} m_k r_k``, with ``r_k`` the inward offset of link
    ``k``'s centre of mass from joint ``j`` (gravity pulls a bent finger back straight).
    """
    n, L = finger.n_links, finger.link_length_mm / 1000.0
    m = finger.mass_g / 1000.0 / n
    torque = finger.torque_per_kpa * pressure_kpa

    def points(theta):
        phi = np.cumsum(theta)
        joints = np.vstack([[0.0, 0.0], np.cumsum(L * np.stack([np.sin(phi), np.cos(phi)], 1), axis=0)])
        coms = joints[:-1] + 0.5 * L * np.stack([np.sin(phi), np.cos(phi)], 1)
        return joints, coms

    def residual(theta):
        joints, coms = points(theta)
        grav = np.array([np.sum(m * (coms[j:, 0] - joints[j, 0])) for j in range(n)])
        return finger.joint_stiffness * theta - torque + g * grav

    theta = fsolve(residual, np.full(n, torque / finger.joint_stiffness), xtol=1e-13)
    return points(theta)[0][-1] * 1000.0


def test_deflection_grows_monotonically_with_pressure_and_matches_free_bending(wide_sim):
    """Finger 2 alone (board 1 below the deadband): tip travel vs steady pressure."""
    rest = _steady_tips(wide_sim, [0.0, 0.0], seconds=1.0, plate="asymmetric")[0][1]
    travel, pressures = [], []
    for duty in (0.20, 0.25, 0.30, 0.35, 0.40):
        tips, p = _steady_tips(wide_sim, [0.0, duty], seconds=8.0, plate="asymmetric")
        assert p[0] == 0.0
        travel.append(np.linalg.norm(tips[1] - rest))
        pressures.append(p[1])
        # independent oracle: static equilibrium of the chain with gravity, solved in float64
        inward, down = _static_chain_tip(wide_sim.params.finger, p[1])
        mount = PLATES["asymmetric"].mounts_mm[1]
        np.testing.assert_allclose(tips[1], [mount[0], mount[1] + inward, -down], atol=0.3)
    assert np.all(np.diff(pressures) > 0) and np.all(np.diff(travel) > 1.0)


def test_calibration_target_free_tip_angle():
    f = SimParams().finger
    assert free_tip_angle_deg(f, f.calib_pressure_kpa) == pytest.approx(f.calib_tip_angle_deg)
    # without gravity the chain oracle reproduces the polygonal arc of that angle
    inward, down = _static_chain_tip(f, f.calib_pressure_kpa, g=0.0)
    arc = constant_curvature_tips_mm(SimParams(), PLATES["asymmetric"], [0.0, f.calib_tip_angle_deg, 0.0])
    assert inward == pytest.approx(arc[4] - PLATES["asymmetric"].mounts_mm[1][1], abs=1e-6)
    assert -down == pytest.approx(arc[5], abs=1e-6)


def test_board1_moves_fingers_1_and_3_together(wide_sim):
    rest, _ = _steady_tips(wide_sim, [0.0, 0.0], seconds=1.0)
    tips, _ = _steady_tips(wide_sim, [0.30, 0.0])
    move = np.linalg.norm(tips - rest, axis=1)
    assert move[0] > 20.0 and move[2] > 20.0 and move[1] < 0.5
    assert move[0] == pytest.approx(move[2], abs=0.2)  # same pressure, mirror-symmetric mounts
    tips, _ = _steady_tips(wide_sim, [0.0, 0.30])
    move = np.linalg.norm(tips - rest, axis=1)
    assert move[1] > 20.0 and move[0] < 0.5 and move[2] < 0.5


def _min_holding_duty(sim, object_id, duties, plate="symmetric", seed=0):
    results = []
    for duty in duties:
        sim.reset(object_id=object_id, plate=plate, seed=seed)
        sim.advance(8.0, [duty, duty])
        results.append(sim.lift_test([duty, duty], hold_s=1.0).success)
    ok = [d for d, s in zip(duties, results) if s]
    return (min(ok) if ok else np.inf), results


def test_heavier_object_of_same_shape_needs_at_least_as_much_pressure():
    light = OBJECTS[2]
    heavy = light._replace(name="heavy box", mass_g=3 * light.mass_g)
    sim = GripperSim(objects={20: light, 21: heavy}, noise_mm=0.0)
    duties = (0.26, 0.30, 0.35)
    d_light, ok_light = _min_holding_duty(sim, 20, duties)
    d_heavy, ok_heavy = _min_holding_duty(sim, 21, duties)
    assert np.isfinite(d_light), "the light box must be holdable somewhere in the range for the check to mean anything"
    assert d_heavy >= d_light
    assert all(l or not h for l, h in zip(ok_light, ok_heavy))  # heavy held => light held


def test_grasp_needs_friction():
    box = OBJECTS[3]
    sim = GripperSim(objects={30: box, 31: box._replace(friction=0.05)}, noise_mm=0.0)
    outcomes = []
    for oid in (30, 31):
        sim.reset(object_id=oid, seed=0)
        sim.advance(8.0, [0.35, 0.35])
        outcomes.append(sim.lift_test([0.35, 0.35], hold_s=1.0))
    assert outcomes[0].success and outcomes[0].lifted_mm > 40.0
    assert not outcomes[1].success and outcomes[1].lifted_mm < 10.0


def test_lift_moves_the_plate_by_the_lift_height(sim):
    sim.reset(object_id=None, seed=0)
    assert sim.lift_test([0.3, 0.3]).reason == "no object"
    sim.reset(object_id=6, seed=0)
    z0 = sim.plate_height_mm()
    sim.lift_test([0.2, 0.2], hold_s=0.5)
    assert sim.plate_height_mm() - z0 == pytest.approx(sim.params.arm.lift_mm, abs=3.0)


def test_arm_ramp_is_linear_in_whole_chunks_and_ends_on_the_target():
    points = arm_ramp(0.01, 0.09, 40.0, 0.002)          # 80 mm at 40 mm/s: 2 s of 10 ms chunks
    assert len(points) == 200 and points[-1] == pytest.approx(0.09, abs=1e-15)
    assert np.allclose(np.diff((0.01,) + points), 0.08 / 200)
    assert arm_ramp(0.09, 0.01, 40.0, 0.002)[-1] == pytest.approx(0.01, abs=1e-15)
    assert len(arm_ramp(0.0, 0.0, 40.0, 0.002)) == 1          # no distance still takes one chunk
    assert len(arm_ramp(0.0, 0.0101, 40.0, 0.002)) == 26     # 0.2525 s, rounded up to whole chunks
    with pytest.raises(ConfigError, match="must be positive"):
        arm_ramp(0.0, 0.08, 0.0, 0.002)


def _grasped(seed=0, duty=0.30):
    s = GripperSim(noise_mm=0.0, occlusion_rate=0.0)
    s.reset(object_id=1, seed=seed)
    for _ in range(12):
        s.step([duty, duty])
    return s


@pytest.mark.parametrize("piece_s", [None, 0.1, 0.014])
def test_a_started_arm_move_runs_lift_test_s_ramp_over_later_advances(piece_s):
    """start_arm_move + advance() in pieces (0.014 s splits the 10 ms chunks) lifts as lift_test does."""
    ref, sim = _grasped(), _grasped()
    expected = ref.lift_test([0.30, 0.30], hold_s=0.0)
    start, ended, heights = sim.lift_start_state(), [], [sim.plate_height_mm()]
    duration = sim.start_arm_move(sim.params.arm.lift_mm, on_end=lambda: ended.append(sim.lift_end_outcome(start)))
    assert duration == pytest.approx(sim.params.arm.lift_mm / sim.params.arm.speed_mm_s)
    assert sim.arm_moving and sim.arm_phase == "lift"
    if piece_s is None:
        sim.advance(duration, [0.30, 0.30])
    else:
        while sim.arm_moving:
            sim.advance(piece_s, [0.30, 0.30])
            heights.append(sim.plate_height_mm())
        assert len(heights) - 1 == math.ceil(duration / piece_s - 1e-9)
        assert np.all(np.diff(heights) > 0) and np.max(np.diff(heights)) < 0.2 * sim.params.arm.lift_mm
    assert not sim.arm_moving and sim.arm_phase == "hold" and len(ended) == 1
    assert ended[0].success == expected.success and ended[0].reason == expected.reason
    assert ended[0].lifted_mm == pytest.approx(expected.lifted_mm, abs=1e-9)
    if piece_s != 0.014:   # ended on the move's last step: the same state as lift_test's, to the bit
        assert ended[0] == expected and np.array_equal(sim.data.qpos, ref.data.qpos)
    # lowering back by the lift runs the same way, and lift_test / lower_arm refuse to cut into a move
    sim.start_arm_move(-sim.params.arm.lift_mm)
    assert sim.arm_phase == "lower"
    with pytest.raises(ConfigError, match="arm move started with start_arm_move"):
        sim.lift_test([0.3, 0.3])
    with pytest.raises(ConfigError, match="arm move started with start_arm_move"):
        sim.start_arm_move(10.0)
    sim.step([0.3, 0.3])                                  # 0.5 s of the 2 s move
    assert sim.arm_moving and sim.plate_height_mm() < heights[0] + sim.params.arm.lift_mm - 10.0
    sim.reset(object_id=1, seed=0)                        # a new trial drops a move left unfinished
    assert not sim.arm_moving and sim.arm_phase == "grasp"


def test_the_lift_judgement_is_pure():
    start = LiftStart(object_z_m=0.05, plate_z_m=0.11, touching=3)
    assert judge_lift(start, 0.13, 0.19, False) == GraspOutcome(True, pytest.approx(80.0), 0.0, "held")
    assert judge_lift(start, 0.08, 0.19, False).reason == "slipped during lift"        # rose < half the plate
    assert not judge_lift(start, 0.13, 0.19, True).success                            # still on the table
    assert judge_lift(start._replace(touching=0), 0.05, 0.19, False).reason.startswith("no finger touched")


@pytest.mark.parametrize("duty", [(0.25, 0.30), (0.30, 0.22)])
def test_kinematics_helper_predicts_steady_free_tips(wide_sim, duty):
    """The pure-NumPy steady-tip helper agrees with the simulated fingers (gravity: mm)."""
    from koopjax.plants.kinematics import rest_tips_mm, steady_tips_mm

    tips, _ = _steady_tips(wide_sim, list(duty), seconds=14.0, plate="asymmetric")
    np.testing.assert_allclose(tips.reshape(-1), steady_tips_mm(duty, "asymmetric"), atol=3.5)
    moved = np.linalg.norm((steady_tips_mm(duty, "asymmetric") - rest_tips_mm("asymmetric")).reshape(3, 3), axis=1)
    assert np.all(moved > 20.0)
