"""``koopjax run``: a controller on the simulator, the emulated rig or the real rig.

    koopjax run --plant emulated --config configs/emulated.py --config.steps=10
    koopjax run --plant hardware --config configs/rig.py --config.object_id=2

Every trial is written (flushed per sample) to ``<out_dir>/run_<UTC time>/`` in the dataset
format, with a per-step shell log beside it; the directory is printed first. Any fault,
SIGINT or SIGTERM stops the pumps and vents before the command exits non-zero.
"""

from __future__ import annotations

import argparse

ACCEPTS_OVERRIDES = True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plant", choices=("sim", "emulated", "hardware"), default=None,
                        help="where to run (default: the config's 'plant')")
    parser.add_argument("--config", default="configs/emulated.py",
                        help="config file with get_config() (default: configs/emulated.py)")


def build_controller(config, state_dim: int, input_dim: int):
    """The controller named by ``config.controller.name``.

    Raises:
      ConfigError: unknown name, or ``mpc`` while ``koopjax.control`` offers no factory yet.
    """
    from koopjax.errors import ConfigError
    from koopjax.hardware.runloop import hold_duty_controller

    name = config.controller.name
    if name == "hold":
        duty = tuple(config.controller.duty)
        if len(duty) != input_dim:
            raise ConfigError(f"controller.duty has {len(duty)} entries, the plant takes {input_dim}")
        return hold_duty_controller(duty)
    if name == "mpc":
        try:
            from koopjax.control import make_controller
        except ImportError as err:
            raise ConfigError("controller.name='mpc' needs koopjax.control.make_controller, not in this "
                              "build; use controller.name='hold'") from err
        # The plate the run grasps with: a simulator-derived reference (and its ``plates`` entry)
        # is that plate's, not the default's.
        return make_controller(config.controller, state_dim=state_dim, input_dim=input_dim,
                               plate=str(config.get("plate", "symmetric")))
    raise ConfigError(f"controller.name {name!r}: choose 'hold' or 'mpc'")


def _check_emulated(config) -> None:
    """Refuses rig keys the emulated rig cannot honour (it samples and lifts as its simulator does).

    Raises:
      ConfigError: ``sample_time`` or ``arm.lift_mm`` differ from the simulator's.
    """
    from koopjax.errors import ConfigError
    from koopjax.plants.params import SimParams

    p = SimParams()
    if "sample_time" in config and abs(float(config.sample_time) - p.sample_time_s) > 1e-9:
        raise ConfigError(f"sample_time={config.sample_time}: the emulated rig samples at its simulator's period, "
                          f"{p.sample_time_s} s (the key sets the real rig's); leave it at {p.sample_time_s} here")
    if "arm" in config and abs(float(config.arm.get("lift_mm", p.arm.lift_mm)) - p.arm.lift_mm) > 1e-9:
        raise ConfigError(f"arm.lift_mm={config.arm.lift_mm}: the emulated rig lifts by its simulator's "
                          f"{p.arm.lift_mm} mm (the key sets the real arm's); leave it at {p.arm.lift_mm} here")


def _open_plant(kind: str, config):
    """Returns ``(plant, cleanup)``."""
    if kind == "sim":
        from koopjax.plants.sim import GripperSim

        sim = GripperSim(occlusion_rate=config.emulator.occlusion_rate)
        return sim, lambda: None
    if kind == "emulated":
        from koopjax.errors import ConfigError
        from koopjax.hardware.clock import SimulatedClock
        from koopjax.hardware.emulators.rig import EmulatedRig, SimPhysics
        from koopjax.plants.sim import GripperSim

        clock = config.emulator.get("clock", "wall")
        if clock not in ("wall", "simulated"):
            raise ConfigError(f"emulator.clock {clock!r}: choose 'wall' (real time) or 'simulated'")
        sim = GripperSim(occlusion_rate=config.emulator.occlusion_rate)
        rig = EmulatedRig(SimPhysics(sim, object_id=config.object_id, plate=config.plate, seed=config.seed),
                          time_scale=config.emulator.time_scale, transport=config.emulator.transport,
                          natnet_rate=config.emulator.natnet_rate, seed=config.seed,
                          firmware=config.emulator.get("firmware", "python"),
                          firmware_dir=config.emulator.get("firmware_dir", None),
                          clock=SimulatedClock() if clock == "simulated" else None)
        hw = config.hardware
        try:
            plant = rig.make_plant(duty_min=hw.duty_min, duty_max=hw.duty_max, reply_timeout=hw.reply_timeout,
                                   watchdog_ms=hw.watchdog_ms, max_occluded_steps=config.mocap.max_occluded_steps,
                                   max_plate_lost_steps=config.mocap.get("max_plate_lost_steps", 1))
        except BaseException:
            rig.close()
            raise
        return plant, rig.close
    from koopjax.hardware.rig_plant import build_rig_plant

    return build_rig_plant(config), lambda: None


def run(args) -> int:
    import datetime
    import pathlib
    import sys

    from koopjax.progress import is_terminal
    from koopjax.config import apply_overrides, load_config, require_config_kind
    from koopjax.errors import ConfigError
    from koopjax.evaluation.report import write_json
    from koopjax.hardware.runloop import RunAborted, SignalShield, run_trial
    from koopjax.provenance import provenance

    config = load_config(args.config)
    require_config_kind(config, ("controller", "plant", "steps"), "koopjax run", args.config)
    apply_overrides(config, args.overrides, source=str(args.config))
    kind = args.plant or config.plant
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%d-%H%M%S")
    out = pathlib.Path(config.out_dir) / f"run_{stamp}"
    from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES

    runtime = config.get("runtime", None)
    if runtime is not None and runtime.get("low_latency", False):
        from koopjax.runtime import low_latency

        # before the controller is built: the runtime must be set before JAX starts
        print(f"koopjax run: {low_latency(runtime.get('cpu', None), strict=False).note}", flush=True)
    prompt = kind == "hardware" and config.trials > 1 and bool(config.get("prompt_between_trials", True))
    if prompt and not is_terminal(sys.stdin):
        raise ConfigError("koopjax run: several hardware trials wait for the operator between trials (Enter), "
                          "but stdin is not a terminal: run it interactively, or pass "
                          "--config.prompt_between_trials=false to run them back to back")
    if kind == "emulated":
        _check_emulated(config)
    # the controller is built and compiled once, for every trial, before any device is touched
    try:
        import jax

        from koopjax.hardware.runloop import warm_up

        controller = warm_up(build_controller(config, len(STATE_NAMES), len(INPUT_NAMES)),
                             jax.random.PRNGKey(config.seed), len(STATE_NAMES))
    except KeyboardInterrupt:
        print("\nkoopjax run: interrupted while the controller was built; no device was opened")
        return 130
    out.mkdir(parents=True, exist_ok=True)
    run_info = {"plant": kind, "config_file": str(args.config), "overrides": list(args.overrides),
                "config": config.to_dict(), "provenance": provenance(), "controller_compile_s": controller.warmup_s}
    write_json(out / "run.json", run_info)
    print(f"koopjax run: plant={kind}, writing to {out}", flush=True)
    plant, cleanup = _open_plant(kind, config)
    code = 0
    outcomes: list = []   # one summary per trial, for run.json at the end
    try:
        hold_s = config.hold_s / (config.emulator.time_scale if kind == "emulated" else 1.0)
        interactive = is_terminal(sys.stdout)
        cr = "\r" if interactive else ""
        for i in range(config.trials):
            trial = f"{config.trial_prefix}_{i:02d}"
            if prompt and i > 0:
                input(f"  {trial}: place the object (id {config.object_id}) for the next trial, then press "
                      "Enter (Ctrl-C stops) ")

            def progress(k, obs):
                if interactive:  # one rewritten line; a log gets the trial's summary only
                    print(f"\r  {trial}: step {k + 1}/{config.steps}", end="", flush=True)

            try:
                res = run_trial(plant, controller, steps=config.steps, log_dir=out, trial=trial,
                                object_id=config.object_id, plate=config.plate, seed=config.seed + i,
                                lift=config.lift, hold_s=hold_s, progress=progress,
                                metadata={"plant": kind, "controller": config.controller.name,
                                          "method": (config.controller.get("method", None)
                                                     if config.controller.name == "mpc" else None),
                                          "controller_compile_s": controller.warmup_s})
            except RunAborted as err:
                print(f"\nkoopjax run: {err}")
                outcomes.append({"trial": trial, "rows": err.result.rows, "fault": err.result.fault,
                                 "unconfirmed_stops": err.result.unconfirmed_stops})
                fault = err.result.fault or ""
                code = 130 if fault.startswith("interrupted") else 1   # as a Ctrl-C anywhere else
                break
            except KeyboardInterrupt:   # before run_trial armed the plant (its reset): nothing was armed yet
                print(f"\nkoopjax run: interrupted before {trial} armed any board; pumps were not started")
                code = 130
                break
            outcomes.append({"trial": trial, "rows": res.rows, "deadline_misses": res.deadline_misses,
                             "lift": None if res.outcome is None else dict(res.outcome._asdict())})
            grasp = ""
            if res.outcome is not None:
                o = res.outcome
                grasp = f", lift: {'held' if o.success else 'FAILED'} ({o.reason}, {o.lifted_mm:.1f} mm)"
            print(f"{cr}  {trial}: {res.steps} steps, {res.deadline_misses} deadline misses, controller "
                  f"{res.controller_ms[0]:.2f} ms (max {res.controller_ms[1]:.2f}), shell "
                  f"{res.shell_ms[0]:.2f} ms (max {res.shell_ms[1]:.2f}){grasp}")
            if res.clamped_steps:
                print(f"  {trial}: the controller's input was clamped into the duty box at {res.clamped_steps} "
                      "of the steps (u_controller beside duty in the shell log)")
    finally:
        with SignalShield() as shield:   # a Ctrl-C now would skip closing the ports, the mocap and the arm
            try:
                plant.close()
            finally:
                cleanup()
        if shield.held:
            print(f"koopjax run: {' and '.join(shield.held)} held off while the rig was closed")
        # run.json says how the run ended too (written at the start, before any device opened)
        raised = sys.exc_info()[0]   # an exception on its way out (the exit code is then not ours)
        summary = dict(run_info, trials=outcomes, exit_code=code if raised is None else None,
                       ended_by=None if raised is None else raised.__name__)
        write_json(out / "run.json", summary)
    print(f"koopjax run: dataset in {out}")
    return code
