"""`koopjax run`'s checks before anything is compiled or opened, its end record, Ctrl-C during
the build, and the open-loop ``schedule`` controller that measures the rig's desired trajectory.

The emulated runs use the simulated clock and a few steps, as in ``test_cli_run.py``.
"""

import json
import os
import signal

import numpy as np
import pytest

from hw_fakes import REPLY_TIMEOUT
from koopjax.cli.main import main
from koopjax.config import load_config
from koopjax.errors import ConfigError

pytest.importorskip("koopjax.plants.sim")

NO_PORTS = "--config.hardware.ports=('/nonexistent/kjpa1', '/nonexistent/kjpa2')"
FAST = ["--config.emulator.clock=simulated", "--config.emulator.time_scale=10",
        f"--config.hardware.reply_timeout={REPLY_TIMEOUT}"]


def _run_json(tmp_path) -> dict:
    return json.loads((next(tmp_path.glob("run_*")) / "run.json").read_text())


# ------------------------------------------------------------------ the config follows the plant


def test_the_default_config_follows_the_plant():
    from koopjax.cli.run import default_config_file

    assert default_config_file("hardware") == "configs/rig.py"
    assert default_config_file("emulated") == default_config_file("sim") == default_config_file(None) \
        == "configs/emulated.py"


def test_a_hardware_run_without_config_loads_the_rig_config(tmp_path, capsys):
    """Before: configs/emulated.py (simulated arm, a 0.5 s boot timeout, runs/emulated)."""
    code = main(["run", "--plant", "hardware", NO_PORTS, "--config.runtime.low_latency=false",
                 f"--config.out_dir={tmp_path}"])
    out, err = capsys.readouterr()
    assert code == 1 and "cannot open serial port '/nonexistent/kjpa1'" in err
    assert "plant=hardware, config configs/rig.py" in out
    run = _run_json(tmp_path)
    assert run["config_file"] == "configs/rig.py"
    assert run["config"]["arm"]["backend"] == "interbotix" and run["config"]["hardware"]["boot_timeout"] == 2.5


def test_a_hardware_run_refuses_the_emulated_config_and_says_how_to_insist(tmp_path, capsys):
    code = main(["run", "--plant", "hardware", "--config", "configs/emulated.py", NO_PORTS,
                 f"--config.out_dir={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 1 and "whose plant is 'emulated'" in err and "arm.backend 'simulated'" in err
    assert "--config configs/rig.py" in err and "--config.plant=hardware" in err
    # saying it is for the rig is not enough while its arm is the simulated one
    code = main(["run", "--plant", "hardware", "--config", "configs/emulated.py", "--config.plant=hardware",
                 NO_PORTS, f"--config.out_dir={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 1 and "arm.backend='simulated'" in err and "--config.arm.backend=simulated" in err
    assert not list(tmp_path.glob("run_*"))   # refused before anything was written


@pytest.mark.parametrize("config, extra", [
    ("configs/rig.py", ["--config.arm.backend=simulated"]),
    ("configs/rig.py", ["--config.arm.backend", "simulated"]),
    ("configs/emulated.py", ["--config.plant=hardware", "--config.arm.backend=simulated"])])
def test_a_simulated_arm_on_the_rig_is_run_when_the_command_line_asks_for_it(config, extra, tmp_path, capsys):
    code = main(["run", "--plant", "hardware", "--config", config, *extra, NO_PORTS,
                 "--config.runtime.low_latency=false", f"--config.out_dir={tmp_path}"])
    assert code == 1 and "cannot open serial port '/nonexistent/kjpa1'" in capsys.readouterr().err


def test_a_simulated_arm_set_in_a_config_file_is_refused_on_the_rig():
    from koopjax.cli.run import check_hardware_config

    config = load_config("rig")
    config.arm.backend = "simulated"        # a user's copy of configs/rig.py
    with pytest.raises(ConfigError, match=r"arm.backend='simulated' in my_rig.py .* --config.arm.backend=simulated"):
        check_hardware_config(config, [], "my_rig.py")
    check_hardware_config(config, ["--config.arm.backend=simulated"], "my_rig.py")


def test_the_simulator_plant_refuses_rig_keys_it_cannot_honour(tmp_path, capsys):
    code = main(["run", "--plant", "sim", "--config.sample_time=1.0", f"--config.out_dir={tmp_path}"])
    assert code == 1 and "sample_time=1.0: the simulator plant samples at" in capsys.readouterr().err


# ------------------------------------------------------------------ duties inside the plant's window


@pytest.mark.parametrize("plant, duty, says", [
    ("emulated", "(0.5,0.1)", "[hardware.duty_min, hardware.duty_max] = [0.2, 0.35]"),
    ("emulated", "(25,30)", "--config.controller.duty=(0.25,0.3) (duties are fractions of full PWM"),
    ("hardware", "(0.5,0.1)", "the boards' duty window [hardware.duty_min, hardware.duty_max] = [0.2, 0.35]"),
    ("sim", "(0.4,0.3)", "the simulator's duty window [0.2, 0.35]")])
def test_a_hold_duty_outside_the_window_is_refused_before_the_run(plant, duty, says, tmp_path, capsys):
    """Before: the whole set ran with clamped duties, noticed only at the end."""
    code = main(["run", "--plant", plant, f"--config.controller.duty={duty}", "--config.steps=2", *FAST, NO_PORTS,
                 f"--config.out_dir={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 1 and f"controller.duty={tuple(eval(duty))} is outside" in err and says in err, err
    assert not list(tmp_path.glob("run_*"))


def test_a_narrowed_board_window_refuses_the_emulated_config_s_hold_duty(tmp_path, capsys):
    code = main(["run", "--plant", "emulated", "--config.hardware.duty_max=0.30", "--config.steps=2", *FAST,
                 f"--config.out_dir={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 1 and "controller.duty=(0.32, 0.32)" in err and "= [0.2, 0.3]" in err


def test_an_mpc_box_wider_than_the_board_window_is_refused_naming_both_keys(tmp_path, capsys):
    """Before: the boards clamped what the MPC planned, and the refit learned from duties never applied."""
    code = main(["run", "--plant", "emulated", "--config.controller.name=mpc", "--config.hardware.duty_max=0.30",
                 "--config.steps=2", *FAST, f"--config.out_dir={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 1 and "controller.mpc.u_max=0.35" in err and "hardware.duty_max" in err
    assert "--config.controller.mpc.u_max=0.3" in err and not list(tmp_path.glob("run_*"))


def test_the_adaptive_method_s_box_is_the_one_checked(monkeypatch):
    import koopjax.control.factory as factory
    from koopjax.cli.run import check_duties

    config = load_config("emulated", ["--config.controller.name=mpc", "--config.hardware.duty_max=0.30",
                                      "--config.controller.mpc.u_max=0.30"])
    check_duties(config, "emulated")   # the narrowed box fits
    config.controller.method = "adaptive_acd_edmd"
    check_duties(config, "emulated")   # adaptive.mpc sets no u_max: controller.mpc's is the method's
    # a grasp config whose adaptive.mpc has its own box, and a run config that sets it
    grasp = factory.default_config
    monkeypatch.setattr(factory, "default_config", lambda: _with_adaptive_box(grasp()))
    config.controller.adaptive.mpc.u_max = 0.34
    with pytest.raises(ConfigError,
                       match=r"controller.adaptive.mpc.u_max=0.34.*--config.controller.adaptive.mpc.u_max=0.3"):
        check_duties(config, "emulated")
    config.controller.method = "online_acd_edmd"   # another method does not read adaptive.mpc
    check_duties(config, "emulated")
    config.hardware.duty_min = 0.25
    with pytest.raises(ConfigError, match=r"controller.mpc.u_min=0.2, .*--config.controller.mpc.u_min=0.25"):
        check_duties(config, "hardware")


def _with_adaptive_box(grasp):
    grasp.adaptive.mpc.u_min, grasp.adaptive.mpc.u_max = 0.20, 0.35
    return grasp


# ------------------------------------------------------------------ run.json on every way out


def test_a_failed_device_open_still_ends_run_json(tmp_path, capsys):
    """Before: run.json lacked exit_code, ended_by and trials when _open_plant raised."""
    code = main(["run", "--plant", "hardware", "--config", "configs/rig.py", NO_PORTS,
                 "--config.runtime.low_latency=false", f"--config.out_dir={tmp_path}"])
    assert code == 1
    run = _run_json(tmp_path)
    assert run["exit_code"] == 1 and run["trials"] == []
    assert run["ended_by"].startswith("HardwareError: ")
    assert "cannot open serial port '/nonexistent/kjpa1'" in run["ended_by"]


@pytest.mark.parametrize("raised, exit_code", [(KeyboardInterrupt, 130), (RuntimeError, 1)])
def test_any_exception_while_the_plant_opens_ends_run_json(raised, exit_code, tmp_path, capsys, monkeypatch):
    import koopjax.cli.run as run_cli

    def open_plant(kind, config):
        raise raised("while opening")

    monkeypatch.setattr(run_cli, "_open_plant", open_plant)
    argv = ["run", "--plant", "emulated", "--config.steps=2", *FAST, f"--config.out_dir={tmp_path}"]
    if raised is KeyboardInterrupt:
        assert main(argv) == 130
    else:
        with pytest.raises(RuntimeError):
            main(argv)
    run = _run_json(tmp_path)
    assert run["exit_code"] == exit_code and run["ended_by"] == f"{raised.__name__}: while opening"


def test_end_fields():
    from koopjax.cli.run import end_fields

    assert end_fields(0, None) == {"exit_code": 0, "ended_by": None}
    assert end_fields(130, None) == {"exit_code": 130, "ended_by": None}
    assert end_fields(0, KeyboardInterrupt()) == {"exit_code": 130, "ended_by": "KeyboardInterrupt"}
    assert end_fields(0, ConfigError("bad")) == {"exit_code": 1, "ended_by": "ConfigError: bad"}


def test_the_emulated_plant_takes_the_arm_settle_and_frame_timeout_keys():
    """Before: ``arm.settle_s`` reached only the rig's plant, and the fresh-frame wait of a reset
    was fixed at 1 s on both."""
    from koopjax.cli.run import _open_plant

    config = load_config("configs/emulated.py", ["--config.emulator.clock=simulated", "--config.arm.settle_s=0.25",
                                                 "--config.mocap.frame_timeout_s=0.4"])
    plant, close = _open_plant("emulated", config)
    try:
        assert plant.settle_s == 0.25 and plant.frame_timeout_s == 0.4
    finally:
        plant.close()
        close()


def test_the_rig_plant_takes_the_frame_timeout_key(monkeypatch):
    import koopjax.hardware.programmable_air as pa
    import koopjax.hardware.rig_plant as rig_plant

    class Fake:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    for module, name in ((pa, "ProgrammableAirBoard"), (rig_plant, "PneumaticBank"), (rig_plant, "NatNetClient"),
                         (rig_plant, "TipTracker"), (rig_plant, "RigPlant")):
        monkeypatch.setattr(module, name, Fake)
    config = load_config("configs/rig.py", ["--config.arm.backend=simulated", "--config.mocap.frame_timeout_s=2.5"])
    plant = rig_plant.build_rig_plant(config)
    assert plant.kwargs["frame_timeout_s"] == 2.5 and plant.kwargs["settle_s"] == config.arm.settle_s


# ------------------------------------------------------------------ Ctrl-C while the controller is built


def test_a_ctrl_c_during_the_build_is_held_until_the_build_returns(tmp_path, capsys, monkeypatch):
    """Before: the KeyboardInterrupt was raised inside the build (in a compile, or swallowed by
    JAX's gc callback so that the run went on), and an exit with XLA threads still compiling
    could end in a segmentation fault."""
    import koopjax.cli.run as run_cli
    from koopjax.hardware.runloop import hold_duty_controller

    done = []

    def build(config, state_dim, input_dim):
        os.kill(os.getpid(), signal.SIGINT)   # what Ctrl-C sends; Python runs the handler right after
        sum(range(10000))                     # the build goes on ...
        done.append(True)                     # ... to its end
        return hold_duty_controller((0.3, 0.3))

    before = signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(run_cli, "build_controller", build)
    code = main(["run", "--plant", "emulated", "--config.steps=2", *FAST, f"--config.out_dir={tmp_path}"])
    out = capsys.readouterr().out
    assert code == 130 and done == [True]
    assert "interrupted while the controller was built; no device was opened" in out
    assert not list(tmp_path.glob("run_*")) and signal.getsignal(signal.SIGINT) is before


# ------------------------------------------------------------------ the open-loop schedule and its waypoints


def test_the_schedule_is_the_reference_s_with_the_method_s_and_plate_s_entries():
    from koopjax.cli.run import schedule_duties

    config = load_config("rig")
    u = schedule_duties(config)
    assert u.shape == (26, 2)
    np.testing.assert_allclose(u[:6], 0.22, atol=1e-6)          # 0-2.5 s at 0.22
    np.testing.assert_allclose(u[12:], 0.32, atol=1e-6)         # from 6 s on, the last waypoint's
    config.plate = "asymmetric"
    np.testing.assert_allclose(schedule_duties(config)[-1], (0.32, 0.32), atol=1e-6)  # the shared block: no entry
    config.controller.method = "adaptive_acd_edmd"
    np.testing.assert_allclose(schedule_duties(config)[-1], (0.28, 0.29), atol=1e-6)  # adaptive.reference.plates
    config.plate = "symmetric"
    np.testing.assert_allclose(schedule_duties(config)[-1], (0.29, 0.29), atol=1e-6)


def test_waypoint_overrides_read_back_as_the_reference():
    from koopjax.control.grasp_reference import waypoint_overrides

    tips = np.arange(27.0).reshape(3, 9) - 13.04
    words = waypoint_overrides([0.0, 0.5, 1.0], tips)
    assert not any(" " in w for w in words) and "-0.0," not in words[2]
    r = load_config("rig", words).controller.reference
    assert r.kind == "waypoints" and r.waypoint_times_s == (0.0, 0.5, 1.0)
    np.testing.assert_allclose(np.asarray(r.waypoints_mm), np.round(tips, 1))
    one = load_config("rig", waypoint_overrides([0.0], tips[:1])).controller.reference
    assert np.asarray(one.waypoints_mm).shape == (1, 9) and one.waypoint_times_s == (0.0,)


def test_logged_waypoints_average_trials_and_skip_samples_no_trial_saw(tmp_path):
    from koopjax.control.grasp_reference import logged_waypoints
    from koopjax.data.dataset import TrialWriter
    from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES

    for name, offset, hidden in (("a", 0.0, {1, 2}), ("b", 2.0, {2})):
        with TrialWriter(tmp_path, name, state_names=STATE_NAMES, input_names=INPUT_NAMES, sample_time=0.5) as log:
            for k in range(4):
                x = np.full(9, 10.0 * k + offset)
                if k in hidden:
                    x[4] = np.nan
                log.append(100.0 + 0.5 * k, x, None if k == 3 else (0.3, 0.3))
    times, tips = logged_waypoints(tmp_path)
    np.testing.assert_allclose(times, [0.0, 0.5, 1.5])        # sample 2: tip 2 occluded in both trials
    np.testing.assert_allclose(tips[:, 0], [1.0, 11.0, 31.0])
    assert tips[1, 4] == 12.0                                 # seen in trial b only
    np.testing.assert_allclose(logged_waypoints(tmp_path, ["a"])[1][:, 0], [0.0, 30.0])


def test_the_schedule_controller_measures_the_desired_trajectory_on_the_emulated_rig(tmp_path, capsys):
    from koopjax.cli.run import WAYPOINTS_FILE, schedule_duties
    from koopjax.control import make_controller
    from koopjax.control.factory import merged_config
    from koopjax.control.grasp_reference import build_reference
    from koopjax.data.dataset import read_dataset
    from koopjax.plants.sim import GripperSim

    argv = ["--config.controller.name=schedule", "--config.steps=6", "--config.object_id=None",
            "--config.lift=false"]
    code = main(["run", "--plant", "emulated", *argv, *FAST, f"--config.out_dir={tmp_path}"])
    out = capsys.readouterr().out
    assert code == 0, out
    run_dir = next(tmp_path.glob("run_*"))
    trial = read_dataset(run_dir).trial("trial_00")
    config = load_config("emulated", argv)
    np.testing.assert_allclose(trial.U[:-1], schedule_duties(config), atol=1e-3)   # the schedule, open loop
    assert trial.metadata["controller"] == "schedule"
    words = (run_dir / WAYPOINTS_FILE).read_text().split()
    assert " ".join(words) in out and words[0] == "--config.controller.reference.kind=waypoints"
    # the logged path is the simulator's free-space path of the same schedule, within the mocap noise
    reference = load_config("emulated", argv + words).controller.reference
    merged = merged_config(config.controller)
    merged.steps = 6
    sim = GripperSim()
    try:
        free_space = build_reference(sim, "symmetric", merged)
    finally:
        sim.close()
    assert np.asarray(reference.waypoints_mm).shape == (7, 9)
    np.testing.assert_allclose(np.asarray(reference.waypoints_mm), free_space, atol=1.5)
    # ... and the MPC takes it as its desired trajectory
    mpc = load_config("emulated", ["--config.controller.name=mpc", *words]).controller
    make_controller(mpc)


def test_a_schedule_played_with_an_object_writes_no_waypoints(tmp_path, capsys):
    from koopjax.cli.run import WAYPOINTS_FILE

    code = main(["run", "--plant", "emulated", "--config.controller.name=schedule", "--config.steps=2",
                 "--config.lift=false", *FAST, f"--config.out_dir={tmp_path}"])
    out = capsys.readouterr().out
    assert code == 0 and "no waypoints were written" in out and "--config.object_id=None" in out
    assert not (next(tmp_path.glob("run_*")) / WAYPOINTS_FILE).exists()
