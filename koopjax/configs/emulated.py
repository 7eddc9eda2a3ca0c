"""The emulated rig: firmware and NatNet emulators fed by the MuJoCo simulator.

    koopjax run --plant emulated --config configs/emulated.py --config.steps=10

Same keys as ``configs/rig.py``; the driver, mocap client and run loop are the real ones. The
emulators bring their own serial ports, board ids, marker ids, rigid bodies and a simulated arm,
so these keys are *not* exercised here: ``hardware.ports / board_ids / input_map / baudrate /
retries``, ``mocap`` (all but ``max_occluded_steps``, ``max_plate_lost_steps`` and
``frame_timeout_s``) and the ``arm`` block's moves (all but ``settle_s``). Used:
``hardware.duty_min / duty_max / reply_timeout / watchdog_ms``, ``mocap.max_occluded_steps /
max_plate_lost_steps / frame_timeout_s``, ``arm.settle_s``,
``emulator.*`` and the run keys (controller, steps, trials, lift, hold_s, object_id, plate,
seed). The simulated physics is seeded once per command, so repeated trials repeat. On the rig,
the mocap ids are checked against the stream before any pump starts (``RigPlant`` pre-flight).
"""

from koopjax.configs import rig as _rig


def get_config():
    c = _rig.get_config()
    c.plant = "emulated"
    c.arm.backend = "simulated"
    c.arm.settle_s = 0.0
    c.hardware.boot_timeout = 0.5
    c.controller.duty = (0.32, 0.32)
    c.out_dir = "runs/emulated"
    # firmware back end: "python" (koopjax.hardware.emulators.firmware) or "avr" (the ATmega328P
    # build of firmware/koopjax_pa run in simavr: the binary that is flashed; needs the Debian
    # packages of firmware/ci_setup.sh). firmware_dir: the checkout's firmware/ folder.
    c.emulator.firmware = "python"
    c.emulator.firmware_dir = "firmware"
    # the emulators' threads (firmware, NatNet, physics) share the process: leave all cores
    c.runtime.low_latency = False
    return c
