"""The real rig: two Programmable-Air boards, OptiTrack Motive (NatNet 3.1), ReactorX 150.

    koopjax run --plant hardware --config configs/rig.py --config.object_id=1

Edit ``hardware.ports`` (udev names are best: the two boards look identical over USB and are
told apart by the id in their EEPROM, see firmware/README.md), ``mocap.*`` (Motive's address,
marker ids, the plate calibration) and ``arm.pre_grasp`` for your set-up.
"""

import ml_collections

from koopjax.configs import grasp as _grasp


def get_config():
    c = ml_collections.ConfigDict()
    c.plant = "hardware"          # sim | emulated | hardware (the --plant flag wins)
    c.steps = 26                  # inputs per trial (paper: 26 points per loaded set)
    c.trials = 1
    c.out_dir = "runs"
    c.trial_prefix = "trial"
    c.object_id = 1               # logged only on the rig: the operator places the object
    c.plate = "symmetric"
    c.seed = 0
    c.lift = True
    c.hold_s = 3.0                # seconds the object must stay held after the lift
    c.prompt_between_trials = True  # hardware, trials > 1: wait for Enter while the operator re-places the object
    c.sample_time = 0.5           # seconds (2 Hz)

    # JAX runtime of the control process (koopjax.runtime.low_latency): pinned to one core,
    # synchronous dispatch; halved the controller step's latency on a 2-core PC
    # (experiments/bench_mpc.py). cpu None: the lowest core this process may use.
    c.runtime = ml_collections.ConfigDict()
    c.runtime.low_latency = True
    c.runtime.cpu = ml_collections.FieldReference(None, field_type=int)

    c.controller = ml_collections.ConfigDict()
    c.controller.name = "hold"    # hold | mpc | schedule (the reference's PWM schedule, open loop: README step 5)
    c.controller.duty = (0.27, 0.27)
    c.controller.method = "online_acd_edmd"  # mpc: online_acd_edmd | online_sindy | offline_acd_edmd | adaptive_acd_edmd
    # mpc with method offline_acd_edmd / adaptive_acd_edmd: a logged dataset of unloaded
    # constant-duty sets recorded on this rig (e.g. by runs of the hold controller) to fit
    # the offline model on. Set with --config.controller.prior_data=DIR.
    c.controller.prior_data = ""
    # a constant-duty set there that a Ctrl-C cut short: "keep" (its early response) or "drop"
    c.controller.prior_interrupted = "keep"
    # The controller's settings: configs/grasp.py's blocks (mpc, adaptive, reference, edmd, sindy,
    # offline), laid over that config when the controller is built; any of them can be set here, e.g.
    # --config.controller.adaptive.mpc.initial_duty=None (Alg. 1's random first inputs).
    for name, block in _grasp.controller_blocks().items():
        c.controller[name] = block

    c.hardware = ml_collections.ConfigDict()
    c.hardware.ports = ("/dev/ttyUSB0", "/dev/ttyUSB1")  # any serial_for_url URL
    c.hardware.board_ids = (1, 2)         # board 1: fingers 1 and 3; board 2: finger 2
    c.hardware.input_map = (0, 1)         # board i takes u[input_map[i]]
    c.hardware.duty_min = 0.20            # usable PWM window (paper: 20 %-35 %)
    c.hardware.duty_max = 0.35
    c.hardware.baudrate = 115200
    c.hardware.reply_timeout = 0.2        # s per reply
    c.hardware.retries = 2
    c.hardware.boot_timeout = 2.5         # s: the Nano resets when the port opens
    c.hardware.watchdog_ms = 1500         # firmware stops the pumps after this silence

    c.mocap = ml_collections.ConfigDict()
    c.mocap.server_host = "127.0.0.1"     # the Motive PC (set yours)
    c.mocap.command_port = 1510
    c.mocap.local_host = "127.0.0.1"      # this PC's interface towards Motive
    c.mocap.stall_timeout = 0.25          # s without a frame = fault
    c.mocap.tip_ids = (65537, 65538, 65539)  # labeled markers (model 1, markers 1..3), or "set:index"
    c.mocap.plate_body_id = 1             # rigid body on the plate (None: fixed plate frame)
    c.mocap.object_body_id = 2            # rigid body on the object (None: no lift judgement)
    c.mocap.calibration = (1.0, 0.0, 0.0, 0.0,  0.0, 1.0, 0.0, 0.0,  0.0, 0.0, 1.0, 0.0,  0.0, 0.0, 0.0, 1.0)
    c.mocap.length_scale = 1000.0         # Motive metres -> mm
    c.mocap.max_occluded_steps = 6
    c.mocap.max_plate_lost_steps = 1  # the plate body (every tip's frame) may vanish for this many samples
    c.mocap.frame_timeout_s = 1.0         # s a reset waits for a frame newer than the pre-grasp move

    c.arm = ml_collections.ConfigDict()
    c.arm.backend = "interbotix"          # interbotix | simulated
    c.arm.robot_model = "rx150"
    c.arm.moving_time = 2.0
    c.arm.pre_grasp = (0.25, 0.0, 0.12, 1.2)  # x, y, z (m, arm base frame), pitch (rad)
    c.arm.lift_mm = 80.0
    c.arm.lift_tolerance_mm = 20.0
    c.arm.settle_s = 1.0

    c.emulator = ml_collections.ConfigDict()  # used by --plant emulated only
    c.emulator.time_scale = 1.0           # simulated seconds per wall second
    c.emulator.transport = "socket"       # socket | pty
    c.emulator.natnet_rate = 120.0
    c.emulator.occlusion_rate = 0.0       # the simulator's mocap occlusion rate
    c.emulator.clock = "wall"             # wall | simulated (as fast as the CPU allows, load-independent)
    return c
