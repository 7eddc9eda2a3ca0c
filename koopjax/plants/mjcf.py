"""Generates the MuJoCo model (MJCF text) of the gripper, a plate, the positioner and one object.

Model layout (world frame: z up, table top at z = 0):

* ``arm`` slide joint (vertical) carrying the ``plate`` body, driven by the position servo
  ``arm_servo`` (the ReactorX 150 stand-in); the plate body's origin is the centre of its
  lower face, i.e. the plate frame of the observations.
* three fingers ``f1..f3`` hanging from the plate: each a chain of ``n_links`` capsules joined
  by hinges ``f<i>_j<k>`` with stiffness, damping and armature; a site ``f<i>_tip`` at the
  tip (the mocap marker).
* two fixed tendons ``board1`` (all joints of fingers 1 and 3) and ``board2`` (finger 2) with a
  ``general`` actuator each: ``act`` is the chamber gauge pressure in kPa, with exact
  first-order dynamics toward ``ctrl`` (the pump's target pressure), and the tendon force
  ``torque_per_kpa * act`` appears as the same bending moment on every joint of the fingers
  the board feeds.
* one free ``object`` on the table, its geom with ``priority=1`` so that its friction (the
  silicone-on-material coefficient) governs every contact it makes.

Not jittable: builds strings for MuJoCo.
"""

from __future__ import annotations

import numpy as np

from koopjax.plants.params import BOARD_OF_FINGER, ObjectSpec, PlateSpec, SimParams

ARM_ACTUATOR = 2  # actuator index of the arm servo (0, 1: boards)


def grasp_height_mm(params: SimParams, obj: ObjectSpec | None) -> float:
    """Plate height above the table at the grasp pose, mm.

    Straight fingertips hang ``tip_clearance_mm`` above the table, unless the object is so
    tall that the plate must stay ``top_clearance_mm`` above its top.
    """
    base = params.finger.length_mm + params.arm.tip_clearance_mm
    if obj is None:
        return base
    return max(base, obj.height_mm + params.arm.top_clearance_mm)


def _v(*xs) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


def _object_xml(obj: ObjectSpec) -> str:
    m = obj.mass_g / 1000.0
    common = f'name="object_geom" mass="{m:.6g}" friction="{obj.friction:.4g} 0.005 0.0001" priority="1" ' \
             f'condim="4" rgba="0.95 0.55 0.1 1"'
    if obj.soft:
        # Compliant surface: slower, wider contact impedance lets the fingers sink a few mm;
        # the flattened contact patch (~10 mm) resists rolling (condim 6, rolling friction in m).
        common = common.replace('condim="4"', 'condim="6"').replace(" 0.0001\"", " 0.005\"")
        common += ' solref="0.03 1" solimp="0.5 0.95 0.01 0.5 2"'
    if obj.shape == "sphere":
        r = obj.size_mm[0] / 2000.0
        return f'<body name="object" pos="0 0 {r:.6g}"><freejoint name="object_free"/>' \
               f'<geom type="sphere" size="{r:.6g}" {common}/></body>'
    if obj.shape == "box":
        hx, hy, hz = (s / 2000.0 for s in obj.size_mm)
        return f'<body name="object" pos="0 0 {hz:.6g}"><freejoint name="object_free"/>' \
               f'<geom type="box" size="{_v(hx, hy, hz)}" {common}/></body>'
    if obj.shape == "cylinder":
        r, hz = obj.size_mm[0] / 2000.0, obj.size_mm[1] / 2000.0
        return f'<body name="object" pos="0 0 {hz:.6g}"><freejoint name="object_free"/>' \
               f'<geom type="cylinder" size="{_v(r, hz)}" {common}/></body>'
    raise ValueError(f"unknown object shape {obj.shape!r}")


def _finger_xml(i: int, mount_mm, bend_dir, params: SimParams) -> str:
    f = params.finger
    link = f.link_length_mm / 1000.0
    radius = f.radius_mm / 1000.0
    mass = f.mass_g / 1000.0 / f.n_links
    e_in = np.array([bend_dir[0], bend_dir[1], 0.0])
    e_in /= np.linalg.norm(e_in)
    e_down = np.array([0.0, 0.0, -1.0])
    axis = np.cross(e_down, e_in)  # positive rotation moves the tip toward e_in
    limit = f.joint_range_deg
    out, close = [], []
    for k in range(f.n_links):
        pos = (mount_mm[0] / 1000.0, mount_mm[1] / 1000.0, 0.0) if k == 0 else tuple(link * e_down)
        out.append(f'<body name="f{i}_l{k}" pos="{_v(*pos)}">')
        out.append(f'<joint name="f{i}_j{k}" type="hinge" axis="{_v(*axis)}" stiffness="{f.joint_stiffness:.6g}" '
                   f'damping="{f.joint_damping:.6g}" armature="{f.armature_kgm2:.6g}" '
                   f'range="{-limit} {limit}" limited="true"/>')
        out.append(f'<geom name="f{i}_g{k}" type="capsule" fromto="0 0 0 {_v(*(link * e_down))}" '
                   f'size="{radius:.6g}" mass="{mass:.6g}" friction="{f.friction:.4g} 0.005 0.0001" '
                   f'rgba="0.85 0.85 0.8 1"/>')
        if k == f.n_links - 1:
            out.append(f'<site name="f{i}_tip" pos="{_v(*(link * e_down))}" size="0.003"/>')
        close.append("</body>")
    return "".join(out) + "".join(close)


def build_mjcf(params: SimParams, plate: PlateSpec, obj: ObjectSpec | None) -> str:
    """Returns the MJCF text of the whole scene.

    Args:
      params: simulator parameters.
      plate: finger layout.
      obj: the object on the table, or ``None`` (unloaded).

    Returns:
      An MJCF string for ``mujoco.MjModel.from_xml_string``.
    """
    f = params.finger
    arm = params.arm
    z0 = grasp_height_mm(params, obj) / 1000.0
    if plate.outline_mm[0] == "disc":
        plate_geom = f'<geom name="plate_geom" type="cylinder" size="{plate.outline_mm[1] / 1000:.6g} 0.003" ' \
                     f'pos="0 0 0.003" mass="0.1" rgba="0.3 0.3 0.35 1"/>'
    else:
        plate_geom = f'<geom name="plate_geom" type="box" size="{plate.outline_mm[1] / 1000:.6g} ' \
                     f'{plate.outline_mm[2] / 1000:.6g} 0.003" pos="0 0 0.003" mass="0.1" rgba="0.3 0.3 0.35 1"/>'
    wrist_mass = max(arm.moving_mass_kg - 0.1, 0.01)
    fingers = "".join(_finger_xml(i + 1, plate.mounts_mm[i], plate.bend_dirs[i], params) for i in range(3))
    joints = {b: [] for b in (0, 1)}
    for i in range(3):
        joints[BOARD_OF_FINGER[i]] += [f"f{i + 1}_j{k}" for k in range(f.n_links)]
    tendons = "".join(
        f'<fixed name="board{b + 1}">' + "".join(f'<joint joint="{j}" coef="1"/>' for j in joints[b]) + "</fixed>"
        for b in (0, 1))
    pmax = params.pneumatic.max_pressure_kpa
    actuators = "".join(
        f'<general name="pump{b + 1}" tendon="board{b + 1}" dyntype="filterexact" dynprm="1" gaintype="fixed" '
        f'gainprm="{f.torque_per_kpa:.6g}" biastype="none" ctrllimited="true" ctrlrange="{-pmax} {pmax}" '
        f'actlimited="true" actrange="{-pmax} {pmax}"/>' for b in (0, 1))
    actuators += f'<position name="arm_servo" joint="arm" kp="{arm.servo_kp:.6g}" kv="{arm.servo_kv:.6g}" ' \
                 f'ctrllimited="false"/>'
    world_obj = _object_xml(obj) if obj is not None else ""
    return f"""<mujoco model="koopjax_gripper">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="{params.timestep_s:.6g}" integrator="implicitfast" cone="elliptic"
          impratio="{params.impratio:.6g}" gravity="0 0 -9.81"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0 -0.3 0.6" dir="0 0.4 -1"/>
    <geom name="table" type="plane" size="0.4 0.4 0.01" friction="{params.table_friction:.4g} 0.005 0.0001"
          rgba="0.6 0.65 0.7 1"/>
    <body name="plate" pos="0 0 {z0:.6g}" gravcomp="1">
      <joint name="arm" type="slide" axis="0 0 1" damping="0" range="-0.2 0.4" limited="false"/>
      <geom name="wrist" type="box" size="0.015 0.015 0.03" pos="0 0 0.036" mass="{wrist_mass:.6g}"
            contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
      {plate_geom}
      {fingers}
    </body>
    {world_obj}
  </worldbody>
  <tendon>{tendons}</tendon>
  <actuator>{actuators}</actuator>
</mujoco>
"""


def plate_geometry_mm(params: SimParams, plate: PlateSpec) -> dict:
    """Finger mounts and straight-finger tips in the plate frame, mm (for figures, checks)."""
    mounts = np.array([[x, y, 0.0] for x, y in plate.mounts_mm])
    tips = mounts + np.array([0.0, 0.0, -params.finger.length_mm])
    return {"mounts": mounts, "rest_tips": tips, "bend_dirs": np.array([[x, y, 0.0] for x, y in plate.bend_dirs])}


def constant_curvature_tips_mm(params: SimParams, plate: PlateSpec, tip_angles_deg) -> np.ndarray:
    """Tips (``(9,)`` mm, plate frame) of fingers bent to ``tip_angles_deg`` (3,) along a
    polygonal arc; see :func:`koopjax.plants.kinematics.tips_from_angles_mm`."""
    from koopjax.plants.kinematics import tips_from_angles_mm

    return tips_from_angles_mm(tip_angles_deg, plate, params)
