"""`koopjax run` end to end on the emulated rig and on the simulator (tiny configs).

The emulated rig runs on its simulated clock here (``emulator.clock=simulated``), so the result
does not depend on machine load; ``test_realtime.py`` runs the same command on the wall clock.
"""

import json

import pytest

from hw_fakes import REPLY_TIMEOUT
from koopjax.cli.main import main
from koopjax.data.dataset import read_dataset

pytest.importorskip("koopjax.plants.sim")


@pytest.mark.parametrize("plant", ["emulated", "sim"])
def test_run_writes_a_dataset_and_reports(plant, tmp_path, capsys):
    code = main(["run", "--plant", plant, "--config", "configs/emulated.py", "--config.steps=4",
                 "--config.emulator.time_scale=10", "--config.emulator.clock=simulated",
                 f"--config.hardware.reply_timeout={REPLY_TIMEOUT}",
                 f"--config.out_dir={tmp_path}", "--config.hold_s=1.0"])
    out = capsys.readouterr().out
    assert code == 0, out
    run_dir = next(tmp_path.glob("run_*"))
    trial = read_dataset(run_dir).trial("trial_00")
    assert trial.num_samples == 5 and trial.metadata["plant"] == plant
    assert "4 steps" in out and "deadline misses" in out and "lift:" in out
    # the run folder says what produced it: the resolved config, the command and the code
    run = json.loads((run_dir / "run.json").read_text())
    assert run["plant"] == plant and run["config"]["steps"] == 4 and "--config.steps=4" in run["overrides"]
    assert set(run["provenance"]) >= {"koopjax", "commit", "jax", "numpy"}
    # ... and how it ended: the exit code and each trial's rows and lift outcome
    assert run["exit_code"] == 0 and run["ended_by"] is None and run["controller_compile_s"] > 0
    assert run["status"] == "ended"   # "running" while the run goes (and if it is killed outright)
    assert [t["trial"] for t in run["trials"]] == ["trial_00"] and run["trials"][0]["rows"] == 5
    assert "success" in run["trials"][0]["lift"]


def test_run_rejects_unknown_controller(tmp_path, capsys):
    code = main(["run", "--plant", "sim", "--config", "configs/emulated.py", "--config.controller.name=pid",
                 f"--config.out_dir={tmp_path}"])
    assert code == 1 and "controller.name 'pid'" in capsys.readouterr().err


def test_run_rejects_unknown_emulator_clock(tmp_path, capsys):
    code = main(["run", "--plant", "emulated", "--config", "configs/emulated.py", "--config.emulator.clock=fast",
                 f"--config.out_dir={tmp_path}"])
    assert code == 1 and "emulator.clock 'fast'" in capsys.readouterr().err


def test_run_on_hardware_without_devices_is_a_clear_error(tmp_path, capsys):
    code = main(["run", "--plant", "hardware", "--config", "configs/rig.py",
                 "--config.hardware.ports=('/nonexistent/kjpa1', '/nonexistent/kjpa2')", f"--config.out_dir={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 1 and "cannot open serial port '/nonexistent/kjpa1'" in err


def test_the_mpc_controller_is_built_for_the_run_s_plate(monkeypatch):
    import koopjax.control
    from koopjax.cli.run import build_controller
    from koopjax.config import load_config

    seen = {}
    monkeypatch.setattr(koopjax.control, "make_controller", lambda *a, **kw: seen.update(kw) or "controller")
    config = load_config("emulated")
    config.controller.name, config.plate = "mpc", "asymmetric"
    assert build_controller(config, 9, 2) == "controller" and seen["plate"] == "asymmetric"


def test_ports_given_as_a_bare_list_are_refused_with_the_tuple_syntax():
    from koopjax.config import load_config
    from koopjax.errors import ConfigError
    from koopjax.hardware.rig_plant import build_rig_plant

    config = load_config("rig", ["--config.hardware.ports=A,B"])
    with pytest.raises(ConfigError, match=r"hardware.ports must be a tuple.*--config.hardware.ports=\("):
        build_rig_plant(config)


def test_a_calibration_that_is_not_4x4_is_refused_by_name_before_any_device_opens():
    from koopjax.config import load_config
    from koopjax.errors import ConfigError
    from koopjax.hardware.rig_plant import build_rig_plant

    config = load_config("rig")
    config.mocap.calibration = tuple(float(v) for v in range(15))
    with pytest.raises(ConfigError, match=r"mocap.calibration must be the 4x4 .* got 15 numbers"):
        build_rig_plant(config)


def test_the_rig_and_the_emulated_rig_name_the_boards_alike_by_the_fingers_they_drive(rig):
    """The driver counters of the shell log are keyed by these names: ``board 1 (u1)`` on the rig
    read ``board 1 (fingers 1, 3)`` on the emulated rig."""
    from koopjax.config import load_config
    from koopjax.hardware.rig_plant import build_rig_plant

    config = load_config("rig")
    config.hardware.ports = tuple(b.url for b in rig.boards)   # the rig's driver, on the emulated boards
    config.hardware.reply_timeout, config.hardware.boot_timeout = REPLY_TIMEOUT, 0.5
    config.mocap.server_host, config.mocap.command_port = rig.natnet.address
    config.arm.backend = "simulated"
    names = {}
    for input_map in ((0, 1), (1, 0)):
        config.hardware.input_map = input_map
        plant = build_rig_plant(config)
        try:
            names[input_map] = sorted(plant.driver_stats())
        finally:
            plant.close()
    emulated = rig.make_plant(reply_timeout=REPLY_TIMEOUT)
    try:
        assert names[(0, 1)] == sorted(emulated.driver_stats()) == ["board 1 (fingers 1, 3)", "board 2 (finger 2)"]
    finally:
        emulated.close()
    assert names[(1, 0)] == ["board 1 (finger 2)", "board 2 (fingers 1, 3)"]   # board 1 on u2 drives finger 2


def test_a_board_on_an_input_without_known_fingers_is_named_by_the_input():
    from koopjax.hardware.rig_plant import board_name

    assert board_name(3, 2) == "board 3 (u3)" and board_name(1, 0, ((2,), (1, 3))) == "board 1 (finger 2)"


def test_several_hardware_trials_without_a_terminal_are_refused_before_any_device_opens(tmp_path, capsys):
    """Between hardware trials the operator re-places the object (Enter); with stdin not a
    terminal (pytest's) that prompt could never be answered."""
    code = main(["run", "--plant", "hardware", "--config", "configs/rig.py", "--config.trials=2",
                 "--config.hardware.ports=('/nonexistent/kjpa1', '/nonexistent/kjpa2')", f"--config.out_dir={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 1 and "stdin is not a terminal" in err and "prompt_between_trials=false" in err
    assert "serial port" not in err and not list(tmp_path.glob("run_*"))


def test_several_trials_share_one_compilation_of_the_controller(tmp_path, capsys):
    code = main(["run", "--plant", "emulated", "--config", "configs/emulated.py", "--config.steps=3",
                 "--config.trials=2", "--config.emulator.time_scale=10", "--config.emulator.clock=simulated",
                 f"--config.hardware.reply_timeout={REPLY_TIMEOUT}", f"--config.out_dir={tmp_path}",
                 "--config.lift=false"])
    out = capsys.readouterr().out
    assert code == 0, out
    run_dir = next(tmp_path.glob("run_*"))
    ds = read_dataset(run_dir)
    traces, warmups = [], []
    for name in ("trial_00", "trial_01"):
        records = [json.loads(line) for line in (run_dir / "shell" / f"{name}.jsonl").read_text().splitlines()]
        traces.append([r["controller_traces"] for r in records if "controller_traces" in r])
        warmups.append(ds.trial(name).metadata["controller_warmup_s"])
    # One trace for the whole run (the counter spans the trials), and no warm-up in either trial:
    # the step was compiled before the plant was opened.
    assert traces == [[1], [1]], traces
    assert warmups == [0.0, 0.0]


def test_a_ctrl_c_mid_trial_exits_130_like_one_anywhere_else(tmp_path, capsys, monkeypatch):
    import koopjax.cli.run as run_cli

    real_open = run_cli._open_plant

    def open_plant(kind, config):
        plant, cleanup = real_open(kind, config)
        real_step, calls = plant.step, []

        def step(u):
            calls.append(1)
            if len(calls) == 3:
                raise KeyboardInterrupt("SIGINT")   # what the run loop's signal handler raises
            return real_step(u)

        plant.step = step
        return plant, cleanup

    monkeypatch.setattr(run_cli, "_open_plant", open_plant)
    code = main(["run", "--plant", "emulated", "--config", "configs/emulated.py", "--config.steps=6",
                 "--config.emulator.time_scale=10", "--config.emulator.clock=simulated",
                 f"--config.hardware.reply_timeout={REPLY_TIMEOUT}", f"--config.out_dir={tmp_path}"])
    out = capsys.readouterr().out
    assert code == 130, out
    assert "run stopped: interrupted (SIGINT) at step 2. pumps stopped and vented" in out
    run = json.loads((next(tmp_path.glob("run_*")) / "run.json").read_text())
    assert run["exit_code"] == 130 and run["trials"] == [
        {"trial": "trial_00", "rows": 3, "fault": "interrupted (SIGINT) at step 2", "unconfirmed_stops": []}]


@pytest.mark.parametrize("override, message", [("--config.sample_time=1.0", "sample_time=1.0: the emulated rig"),
                                               ("--config.arm.lift_mm=60", "arm.lift_mm=60.0: the emulated rig")])
def test_rig_keys_the_emulated_rig_cannot_honour_are_refused(override, message, tmp_path, capsys):
    code = main(["run", "--plant", "emulated", "--config", "configs/emulated.py", "--config.steps=2",
                 "--config.emulator.clock=simulated", f"--config.out_dir={tmp_path}", override])
    assert code == 1 and message in capsys.readouterr().err
    assert not list(tmp_path.glob("run_*"))  # refused before anything was written
