"""Physical parameters of the simulated gripper, with their sources or calibration targets.

Everything the simulator uses is here, as small NamedTuples with SI-flavoured units named in
the field names (``_mm``, ``_g``, ``_kpa``, ``_s``). ``koopjax/plants/PARAMETERS.md`` explains
each value: where it comes from, what it was calibrated against, and how sure we are. Every
number is a physical estimate for a ~10 cm Dragon Skin 30 PneuNet finger and a
Programmable-Air board; none was chosen to reproduce a result of the paper.

Pure Python/NumPy (no MuJoCo import): the helpers at the bottom (steady pressure, time
constants, free-bending angle) are usable by controllers and tests as independent oracles.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

ATMOSPHERE_KPA = 101.325


class FingerParams(NamedTuple):
    """One PneuNet finger as a pseudo-rigid-body chain of ``n_links`` hinged capsules."""

    length_mm: float = 100.0          # paper §III: ~10 cm actuators
    n_links: int = 5                  # pseudo-rigid-body chain, >= 4 links
    radius_mm: float = 8.0            # half the 16 mm finger width (collision capsule)
    mass_g: float = 22.0              # Dragon Skin 30 (1.08 g/cm^3) x ~20 cm^3 of silicone
    # Pressure moment per joint: M = p * A_chamber * e (A = 16 x 14 mm internal chamber
    # section, e = 9 mm from the chamber centroid to the strain-limiting layer).
    chamber_area_mm2: float = 224.0
    chamber_eccentricity_mm: float = 9.0
    # Calibration target for the joint stiffness: free-bending tip angle (sum of joint angles,
    # no gravity, no contact) at the calibration pressure.
    calib_tip_angle_deg: float = 90.0
    calib_pressure_kpa: float = 40.0
    # Mechanical settling of the silicone (viscoelastic) after a pressure step, seconds; much
    # faster than the pneumatics, as in PneuNet step responses.
    mech_time_constant_s: float = 0.04
    # Numerical armature per joint (kg m^2): keeps the distal joints stable at the 2 ms step;
    # it does not change steady bending and barely changes the pressure-dominated dynamics.
    armature_kgm2: float = 2.0e-6
    joint_range_deg: float = 60.0     # per joint, both directions (never reached in use)
    friction: float = 0.9             # Dragon Skin on most surfaces (object friction wins, see objects)

    @property
    def link_length_mm(self) -> float:
        return self.length_mm / self.n_links

    @property
    def torque_per_kpa(self) -> float:
        """Bending moment per joint per kPa of gauge pressure, N m/kPa."""
        return 1e3 * self.chamber_area_mm2 * 1e-6 * self.chamber_eccentricity_mm * 1e-3

    @property
    def joint_stiffness(self) -> float:
        """Per-joint stiffness, N m/rad, from the free-bending calibration target."""
        per_joint = math.radians(self.calib_tip_angle_deg) / self.n_links
        return self.torque_per_kpa * self.calib_pressure_kpa / per_joint

    @property
    def joint_damping(self) -> float:
        """Per-joint damping, N m s/rad: stiffness x mechanical time constant."""
        return self.joint_stiffness * self.mech_time_constant_s


class PneumaticParams(NamedTuple):
    """Programmable-Air board: PWM-driven diaphragm pumps, valves, a pressure sensor."""

    max_pressure_kpa: float = 50.0    # board limit, paper §III (+-50 kPa)
    pump_flow_l_min: float = 2.0      # board pump free flow at full duty, paper §III
    duty_deadband: float = 0.15       # below this the pump motor does not turn (assumption)
    duty_full_pressure: float = 0.45  # duty at which the stall pressure reaches the limit
    # Chamber compliance per finger, mL(atm)/kPa: air (10 mL incl. tubing / 101 kPa) plus wall
    # ballooning on inflation (~0.16 mL/kPa) or wall collapse under vacuum (~0.05 mL/kPa).
    compliance_inflate_ml_kpa: float = 10.0 / ATMOSPHERE_KPA + 0.16
    compliance_deflate_ml_kpa: float = 10.0 / ATMOSPHERE_KPA + 0.05
    leak_time_constant_s: float = 4.0  # per finger, back-leak through pump check valve/fittings
    vent_time_constant_s: float = 0.15  # per finger, solenoid valve open to atmosphere
    hold_time_constant_s: float = 60.0  # per finger, valves closed, pump off
    sensor_noise_kpa: float = 0.2     # board pressure sensor (10-bit ADC step ~0.2 kPa)

    def stall_pressure_kpa(self, duty):
        """Pump stall pressure at ``duty`` (fraction), kPa: the deadband then linear, capped."""
        duty = np.asarray(duty, dtype=float)
        s = (duty - self.duty_deadband) / (self.duty_full_pressure - self.duty_deadband)
        return self.max_pressure_kpa * np.clip(s, 0.0, 1.0)

    def free_flow_ml_s(self, duty):
        """Pump free flow at ``duty``, mL/s (motor speed linear in duty above the deadband)."""
        duty = np.asarray(duty, dtype=float)
        s = (duty - self.duty_deadband) / (1.0 - self.duty_deadband)
        return self.pump_flow_l_min * 1000.0 / 60.0 * np.clip(s, 0.0, 1.0)

    def pump_time_constant_s(self, n_fingers: int, inflate: bool = True) -> float:
        """Time constant of the chamber behind one pump, seconds.

        With a linear pump curve ``Q = Q_free(d) (1 - p / p_stall(d))`` and compliance ``C``,
        ``C dp/dt = Q`` is first order with ``tau = C p_stall(d) / Q_free(d)``; both scale
        linearly with duty above the deadband, so ``tau`` does not depend on duty. One pump
        feeding two fingers sees twice the compliance, hence twice the time constant.
        """
        c = self.compliance_inflate_ml_kpa if inflate else self.compliance_deflate_ml_kpa
        ratio = self.max_pressure_kpa / (self.duty_full_pressure - self.duty_deadband)
        flow_slope = self.pump_flow_l_min * 1000.0 / 60.0 / (1.0 - self.duty_deadband)
        return n_fingers * c * ratio / flow_slope


class MocapParams(NamedTuple):
    """Motion capture of the tip markers (OptiTrack Prime13 in the paper)."""

    noise_mm: float = 0.2             # Prime13 marker jitter, order 0.1-0.3 mm
    occlusion_rate: float = 0.0       # long-run fraction of samples a marker is hidden
    mean_burst_samples: float = 3.0   # mean length of an occlusion burst, samples


class ArmParams(NamedTuple):
    """The positioner standing in for the ReactorX 150 (vertical axis only)."""

    approach_mm: float = 40.0         # start this far above the grasp height, then descend
    speed_mm_s: float = 40.0          # descent/lift speed
    lift_mm: float = 80.0             # lift height of the lift test
    tip_clearance_mm: float = 10.0    # straight fingertips this far above the table at grasp height
    top_clearance_mm: float = 15.0    # plate at least this far above a tall object's top
    servo_kp: float = 4000.0          # N/m, joint servo stiffness (arm much stiffer than the grasp)
    servo_kv: float = 120.0           # N s/m, critically damped with the 0.9 kg moving mass
    moving_mass_kg: float = 0.9       # plate + wrist
    settle_s: float = 0.5             # wait after the descent before t = 0


class ObjectSpec(NamedTuple):
    """One graspable object; ``size_mm`` is (x, y, z) for boxes, (diameter, height) for
    cylinders, (diameter,) for spheres."""

    name: str
    shape: str                        # "sphere" | "box" | "cylinder"
    size_mm: tuple
    mass_g: float
    friction: float                   # silicone-on-surface sliding friction coefficient
    soft: bool = False                # compliant surface (plush)
    note: str = ""

    @property
    def height_mm(self) -> float:
        return float(self.size_mm[0] if self.shape == "sphere" else self.size_mm[-1])


# Objects 1-3 follow the paper's descriptions (sizes and masses are estimates); 4-6 are this
# project's choice, spanning hard to impossible through mass and friction. The masses of 4 and
# 5 were set from a constant-duty lift sweep of this simulator so that they are held only near
# the top of the duty range (PARAMETERS.md); nothing was set from the paper's success table.
OBJECTS: dict[int, ObjectSpec] = {
    1: ObjectSpec("plush orange", "sphere", (75.0,), 45.0, 1.0, soft=True,
                  note="plush toy, fabric on silicone grips well; compliant surface"),
    2: ObjectSpec("small rectangular box", "box", (60.0, 40.0, 45.0), 35.0, 0.6,
                  note="empty cardboard box; silicone on cardboard ~0.5-0.7"),
    3: ObjectSpec("larger square box", "box", (65.0, 65.0, 65.0), 80.0, 0.6,
                  note="cardboard box with light contents"),
    4: ObjectSpec("weighted small box", "box", (60.0, 40.0, 45.0), 60.0, 0.6,
                  note="object 2 with sand inside: same shape, 1.7x the mass; held only near the "
                       "top of the duty range"),
    5: ObjectSpec("glossy cylinder", "cylinder", (60.0, 90.0), 40.0, 0.3,
                  note="smooth plastic bottle, taller than the fingers reach; low "
                       "silicone-on-glossy-plastic friction"),
    6: ObjectSpec("heavy can", "cylinder", (66.0, 80.0), 450.0, 0.5,
                  note="full food can: weight far beyond what three fingers squeeze-hold"),
}


class PlateSpec(NamedTuple):
    """Finger layout on a plate: mount points (mm, plate frame) and unit bending directions.

    The plate frame has its origin at the centre of the plate's mounting (lower) face, z along
    the plate normal pointing *up* (away from the object), so hanging fingertips have
    negative z; x, y in the plate plane.
    """

    name: str
    mounts_mm: tuple                  # 3 x (x, y): where each finger leaves the plate
    bend_dirs: tuple                  # 3 x (x, y): direction the tip moves when pressurised
    outline_mm: tuple                 # ("disc", radius) or ("box", half_x, half_y)


def _polar(r, deg):
    a = math.radians(deg)
    return (r * math.cos(a), r * math.sin(a))


PLATES: dict[str, PlateSpec] = {
    # 120 degrees apart, every finger bending toward the centre.
    "symmetric": PlateSpec(
        "symmetric",
        tuple(_polar(60.0, a) for a in (90.0, 210.0, 330.0)),
        tuple(_polar(1.0, a + 180.0) for a in (90.0, 210.0, 330.0)),
        ("disc", 75.0)),
    # Fingers 1 and 3 side by side (50 mm apart) facing finger 2, like two fingers and a
    # thumb; all bend along y toward the plate's mid-line.
    "asymmetric": PlateSpec(
        "asymmetric",
        ((-25.0, 60.0), (0.0, -60.0), (25.0, 60.0)),
        ((0.0, -1.0), (0.0, 1.0), (0.0, -1.0)),
        ("box", 55.0, 75.0)),
}

BOARD_OF_FINGER: tuple[int, ...] = (0, 1, 0)   # finger 1 -> board 1, 2 -> board 2, 3 -> board 1


class SimParams(NamedTuple):
    """Everything the simulator needs; override fields with ``_replace``."""

    timestep_s: float = 0.002         # physics step (issue: keep 2 ms)
    sample_time_s: float = 0.5        # 2 Hz sampling, paper §V
    duty_range: tuple = (0.20, 0.35)  # usable PWM window, paper §V-A
    table_friction: float = 0.5
    impratio: float = 10.0            # stiff friction for grasping (MuJoCo's advice)
    object_jitter_mm: float = 2.0     # object placement noise (std), per axis
    object_yaw_jitter_deg: float = 8.0
    finger: FingerParams = FingerParams()
    pneumatic: PneumaticParams = PneumaticParams()
    mocap: MocapParams = MocapParams()
    arm: ArmParams = ArmParams()


def board_fingers(board: int) -> tuple[int, ...]:
    """Zero-based finger indices driven by zero-based ``board``."""
    return tuple(i for i, b in enumerate(BOARD_OF_FINGER) if b == board)


def board_time_constants(params: PneumaticParams, n_fingers: int) -> dict:
    """Time constants (s) of one board's chamber for each way the pressure can move.

    Keys: ``inflate`` (pump pressurising, p below target), ``deflate`` (pump evacuating, p
    above target), ``leak`` (p drifting back toward a lower target through the pump),
    ``vent``, ``hold``. Compliance, hence every time constant, scales with the fingers fed.
    """
    return {
        "inflate": params.pump_time_constant_s(n_fingers, inflate=True),
        "deflate": params.pump_time_constant_s(n_fingers, inflate=False),
        "leak": n_fingers * params.leak_time_constant_s,
        "vent": n_fingers * params.vent_time_constant_s,
        "hold": n_fingers * params.hold_time_constant_s,
    }


def free_tip_angle_deg(finger: FingerParams, pressure_kpa) -> np.ndarray:
    """Free-bending tip angle (deg) at a steady gauge pressure, ignoring gravity."""
    return np.asarray(pressure_kpa, dtype=float) * finger.torque_per_kpa / finger.joint_stiffness \
        * finger.n_links * 180.0 / math.pi
