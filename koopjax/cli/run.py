"""``koopjax run``: a controller on the simulator, the emulated rig or the real rig.

    koopjax run --plant emulated --config configs/emulated.py --config.steps=10
    koopjax run --plant hardware --config configs/rig.py --config.object_id=2

Without ``--config`` the config follows the plant (:data:`DEFAULT_CONFIGS`): ``configs/rig.py``
for ``hardware``, ``configs/emulated.py`` for ``emulated`` and ``sim`` (and with neither flag).
Before anything is compiled or opened, the run refuses a rig run with a config written for
the emulated rig or its simulated arm (:func:`check_hardware_config`), and a constant duty,
MPC box or PWM schedule outside the plant's duty window (:func:`check_duties`).

Controllers (``controller.name``): ``hold`` (a constant duty), ``mpc`` (Alg. 1, built by
:func:`koopjax.control.make_controller`) and ``schedule`` (the reference's PWM schedule played
open loop; at the end of a run without an object it prints the logged tips' path as the
``--config.controller.reference.kind=waypoints`` overrides that make it the MPC's desired
trajectory, and writes them to ``reference_waypoints.txt``).

Every trial is written (flushed per sample) to ``<out_dir>/run_<UTC time>/`` in the dataset
format, with a per-step shell log beside it; the directory is printed first. Any fault,
SIGINT or SIGTERM stops the pumps and vents before the command exits non-zero; ``run.json``
gets its end fields (exit code, what ended the run) on every way out. A Ctrl-C while the
controller is built and compiled is held until the build returns (a second one ends the
process at once): no device is open then, and leaving mid-compile could crash the interpreter.
"""

from __future__ import annotations

import argparse

from koopjax.cli.interrupts import HeldInterrupt

ACCEPTS_OVERRIDES = True
PLANTS = ("sim", "emulated", "hardware")
# The config a plant runs without --config; None (neither --plant nor --config): the emulated rig.
DEFAULT_CONFIGS = {"hardware": "configs/rig.py", "emulated": "configs/emulated.py", "sim": "configs/emulated.py",
                   None: "configs/emulated.py"}
CONTROLLERS = ("hold", "mpc", "schedule")
WAYPOINTS_FILE = "reference_waypoints.txt"
_DUTY_TOL = 1e-6   # duties compared with the window this loosely (a schedule is float32)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plant", choices=PLANTS, default=None,
                        help="where to run (default: the config's 'plant')")
    parser.add_argument("--config", default=None,
                        help="config file with get_config() (default: follows --plant: configs/rig.py for "
                             "hardware, configs/emulated.py for emulated and sim, and without --plant)")


def default_config_file(plant: str | None) -> str:
    """The config ``koopjax run --plant PLANT`` loads without ``--config`` (:data:`DEFAULT_CONFIGS`)."""
    return DEFAULT_CONFIGS[plant]


def check_hardware_config(config, overrides, config_file) -> None:
    """Refuses a rig run with settings meant for the emulated rig, unless asked for on the command line.

    The rule: on the rig, the config's ``plant`` must be ``'hardware'`` and ``arm.backend`` must
    not be ``'simulated'``. Either is accepted only when the command line sets that key itself
    (``--config.plant=hardware``: this config is meant for the rig; ``--config.arm.backend=simulated``:
    run the boards and the mocap without moving the arm), never by a config file's value alone.

    Args:
      config: the run config, overrides applied.
      overrides: the command line's ``--config.KEY=VALUE`` words.
      config_file: where the config came from (for the message).

    Raises:
      ConfigError: naming the key, its value and the command that fixes it.
    """
    from koopjax.config import override_keys
    from koopjax.errors import ConfigError

    keys = override_keys(overrides)
    if config.get("plant", None) != "hardware":   # --config.plant=hardware makes it so
        arm, hw = config.get("arm", {}), config.get("hardware", {})
        raise ConfigError(
            f"--plant hardware with config {config_file}, whose plant is {config.get('plant', None)!r} "
            f"(arm.backend {arm.get('backend', None)!r}, hardware.boot_timeout {hw.get('boot_timeout', None)} s, "
            f"out_dir {config.get('out_dir', None)!r}): on the rig use --config configs/rig.py (or your copy of it), "
            "or leave --config out (--plant hardware then loads configs/rig.py). To run this config on the rig "
            "anyway, say so on the command line: --config.plant=hardware")
    if "arm" in config and config.arm.get("backend", None) == "simulated" and "arm.backend" not in keys:
        raise ConfigError(
            f"arm.backend='simulated' in {config_file} on --plant hardware: no arm would move (no lift, no "
            "lowering) while the boards and the mocap are real. Set arm.backend='interbotix' for the ReactorX; to run "
            "the rig without its arm on purpose, ask for it on the command line: --config.arm.backend=simulated")


def _check_simulated_plant(config, kind: str) -> None:
    """Refuses rig keys the emulated rig and the simulator cannot honour (they sample and lift as the simulator does).

    Raises:
      ConfigError: ``sample_time`` or ``arm.lift_mm`` differ from the simulator's.
    """
    from koopjax.errors import ConfigError
    from koopjax.plants.params import SimParams

    p = SimParams()
    what = "the emulated rig" if kind == "emulated" else "the simulator plant"
    if "sample_time" in config and abs(float(config.sample_time) - p.sample_time_s) > 1e-9:
        raise ConfigError(f"sample_time={config.sample_time}: {what} samples at its simulator's period, "
                          f"{p.sample_time_s} s (the key sets the real rig's); leave it at {p.sample_time_s} here")
    if "arm" in config and abs(float(config.arm.get("lift_mm", p.arm.lift_mm)) - p.arm.lift_mm) > 1e-9:
        raise ConfigError(f"arm.lift_mm={config.arm.lift_mm}: {what} lifts by its simulator's "
                          f"{p.arm.lift_mm} mm (the key sets the real arm's); leave it at {p.arm.lift_mm} here")


def duty_window(kind: str, config) -> tuple[float, float, str]:
    """The duties the plant ``kind`` applies unchanged: ``(lo, hi, what)``, fractions, and a phrase naming them.

    ``hardware``: the boards' ``[hardware.duty_min, hardware.duty_max]``; ``emulated``: the same
    keys, within the simulator's ``duty_range`` that the emulated physics clamps to as well;
    ``sim``: the simulator's ``duty_range`` (``koopjax/plants/params.py``).

    Raises:
      SafetyError: a hardware window the firmware cannot take (outside ``[0, 0.6]``, or empty).
      ConfigError: an emulated window outside the simulator's.
    """
    from koopjax.errors import ConfigError
    from koopjax.hardware.protocol import permille_window
    from koopjax.plants.params import SimParams

    s_lo, s_hi = (float(v) for v in SimParams().duty_range)
    if kind == "sim":
        return s_lo, s_hi, f"the simulator's duty window [{s_lo}, {s_hi}] (its duty_range)"
    lo, hi = float(config.hardware.duty_min), float(config.hardware.duty_max)
    permille_window(lo, hi)
    if kind == "hardware":
        return lo, hi, f"the boards' duty window [hardware.duty_min, hardware.duty_max] = [{lo}, {hi}]"
    e_lo, e_hi = max(lo, s_lo), min(hi, s_hi)
    if e_lo > e_hi:
        raise ConfigError(f"hardware.duty_min/duty_max [{lo}, {hi}] do not overlap the emulated rig's simulator "
                          f"window [{s_lo}, {s_hi}]")
    return e_lo, e_hi, (f"the emulated boards' duty window [hardware.duty_min, hardware.duty_max] = [{lo}, {hi}]"
                        + ("" if (e_lo, e_hi) == (lo, hi) else
                           f" within its simulator's [{s_lo}, {s_hi}], so [{e_lo}, {e_hi}]"))


def _inside(values, lo: float, hi: float) -> bool:
    """Whether every duty of ``values`` is finite and in ``[lo, hi]`` (fractions, within :data:`_DUTY_TOL`)."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    return bool(np.all(np.isfinite(v)) and np.all(v >= lo - _DUTY_TOL) and np.all(v <= hi + _DUTY_TOL))


def _percent(values) -> bool:
    """Whether duties look like percentages (any above 1)."""
    import numpy as np

    return bool(np.any(np.abs(np.asarray(values, dtype=float)) > 1.0))


def _duty_hint(values, lo: float, hi: float, key: str) -> str:
    """The fix for duties ``values`` outside ``[lo, hi]``: percentages read as fractions, else the clamped duties."""
    import numpy as np

    v = np.asarray(values, dtype=float).reshape(-1)
    percent = _percent(v)
    if percent and _inside(v / 100.0, lo, hi):
        v, why = v / 100.0, "duties are fractions of full PWM, 0.25 for 25 %"
    else:
        v, why = np.clip(v, lo, hi), "what the plant would apply"
        why += "; duties are fractions of full PWM, 0.25 for 25 %" if percent else ""
    return f"--config.{key}=({','.join(f'{x:g}' for x in v)}) ({why})"


def _controller_method(config) -> str:
    """``controller.method`` (the MPC's; the ``schedule`` controller plays that method's reference)."""
    return str(config.controller.get("method", "online_acd_edmd"))


def check_duties(config, kind: str) -> None:
    """Refuses, before the controller is built, inputs the plant would clamp for the whole run.

    * ``hold``: ``controller.duty`` inside the plant's window (:func:`duty_window`);
    * ``mpc``: the MPC's box (``controller.mpc.u_min/u_max``; for ``adaptive_acd_edmd`` with
      ``controller.adaptive.mpc`` over it, :func:`koopjax.control.factory.mpc_block`) inside the
      window: the boards would clamp what the MPC plans, and the refit learn from duties never
      applied;
    * ``schedule``: the PWM schedule's waypoint duties (the method's and plate's
      ``reference_block``; linear in between, so these bound every duty played) inside it.

    Pure (reads the config only; nothing is compiled).

    Raises:
      ConfigError: naming the key, the window's keys and the override that fixes it.
    """
    from koopjax.errors import ConfigError

    lo, hi, what = duty_window(kind, config)
    name = config.controller.name
    if name == "hold":
        duty = tuple(config.controller.duty)
        if not _inside(duty, lo, hi):
            raise ConfigError(f"controller.duty={duty} is outside {what}: the plant would clamp it for the whole set. "
                              f"Hold duties in the window, e.g. {_duty_hint(duty, lo, hi, 'controller.duty')}")
        return
    if name not in ("mpc", "schedule"):
        return   # build_controller names the choices
    from koopjax.control.factory import merged_config, mpc_block, reference_block

    method = _controller_method(config)
    merged = merged_config(config.controller)
    if name == "mpc":
        m = mpc_block(merged, method)
        over = "adaptive" in merged and method == "adaptive_acd_edmd"
        bad = []
        for key, value, ok, fix in (("u_min", float(m.u_min), float(m.u_min) >= lo - _DUTY_TOL, lo),
                                    ("u_max", float(m.u_max), float(m.u_max) <= hi + _DUTY_TOL, hi)):
            if not ok:
                block = "adaptive.mpc" if over and key in (merged.adaptive.get("mpc", None) or {}) else "mpc"
                bad.append((f"controller.{block}.{key}", value, fix))
        if bad:
            keys = " and ".join(f"{k}={v}" for k, v, _ in bad)
            fixes = " ".join(f"--config.{k}={f}" for k, _, f in bad)
            raise ConfigError(f"the MPC's box [{float(m.u_min)}, {float(m.u_max)}] ({keys}, method {method}) is not "
                              f"inside {what}: the boards would clamp what the MPC plans, and the refit would learn "
                              f"from duties never applied. Narrow the box to the window: {fixes}")
        return
    plate = str(config.get("plate", "symmetric"))
    r = reference_block(merged, method, plate)
    if not _inside(r.schedule_duties, lo, hi):
        where = "adaptive.reference" if method == "adaptive_acd_edmd" and "adaptive" in merged else "reference"
        if "schedule_duties" in (reference_block(merged, method).get("plates", None) or {}).get(plate, {}):
            where += f".plates.{plate}"
        raise ConfigError(f"controller.{where}.schedule_duties={tuple(r.schedule_duties)} (method {method}, plate "
                          f"{plate}) is outside {what}: the plant would clamp the schedule. Set "
                          f"--config.controller.{where}.schedule_duties inside [{lo}, {hi}]"
                          + (" (duties are fractions of full PWM, 0.25 for 25 %)"
                             if _percent(r.schedule_duties) else ""))


def schedule_duties(config):
    """The PWM schedule ``(steps, 2)`` (duty fractions) the ``schedule`` controller plays, row ``k`` at step ``k``.

    ``controller.reference.schedule_times_s / schedule_duties`` (with ``controller.adaptive.reference``
    over them when ``controller.method`` is ``adaptive_acd_edmd``, then the block's ``plates`` entry
    for ``config.plate``), sampled every ``sample_time`` seconds for the run's ``steps``: the
    schedule that the grasp experiment's ``open_loop`` method plays and that its
    ``free_space_schedule`` reference is recorded from (:func:`koopjax.control.grasp_reference.schedule`).

    Raises:
      ConfigError: unknown keys, mismatched waypoints, or duties outside the MPC box.
    """
    import numpy as np

    from koopjax.control.factory import merged_config
    from koopjax.control.grasp_reference import schedule

    merged = merged_config(config.controller)
    merged.steps = int(config.steps)
    merged.sim.sample_time_s = float(config.get("sample_time", merged.sim.sample_time_s))
    return np.asarray(schedule(merged, _controller_method(config), str(config.get("plate", "symmetric"))), float)


def unknown_controller(name):
    """The ``ConfigError`` for a ``controller.name`` outside :data:`CONTROLLERS`, naming the choices."""
    from koopjax.errors import ConfigError

    *rest, last = (repr(c) for c in CONTROLLERS)
    return ConfigError(f"controller.name {name!r}: choose {', '.join(rest)} or {last}")


def build_controller(config, state_dim: int, input_dim: int):
    """The controller named by ``config.controller.name`` (:data:`CONTROLLERS`).

    Raises:
      ConfigError: unknown name, a ``hold`` duty of the wrong length, or ``mpc`` while
        ``koopjax.control`` offers no factory yet.
    """
    from koopjax.errors import ConfigError
    from koopjax.hardware.runloop import hold_duty_controller

    name = config.controller.name
    if name == "hold":
        duty = tuple(config.controller.duty)
        if len(duty) != input_dim:
            raise ConfigError(f"controller.duty has {len(duty)} entries, the plant takes {input_dim}")
        return hold_duty_controller(duty)
    if name == "schedule":
        from koopjax.control.open_loop import schedule_controller

        return schedule_controller(schedule_duties(config))
    if name == "mpc":
        try:
            from koopjax.control import make_controller
        except ImportError as err:
            raise ConfigError("controller.name='mpc' needs koopjax.control.make_controller, not in this "
                              "build; use controller.name='hold'") from err
        # The plate the run grasps with: a simulator-derived reference (and its ``plates`` entry)
        # is that plate's, not the default's.
        # The run's steps and period: the desired trajectory covers the whole trial, at its rate.
        return make_controller(config.controller, state_dim=state_dim, input_dim=input_dim,
                               plate=str(config.get("plate", "symmetric")), steps=int(config.steps),
                               sample_time=config.get("sample_time", None))
    raise unknown_controller(name)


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
                                   max_plate_lost_steps=config.mocap.get("max_plate_lost_steps", 1),
                                   settle_s=config.arm.get("settle_s", 0.0),
                                   frame_timeout_s=config.mocap.get("frame_timeout_s", 1.0))
        except BaseException:
            rig.close()
            raise
        return plant, rig.close
    from koopjax.hardware.rig_plant import build_rig_plant

    return build_rig_plant(config), lambda: None


def end_fields(code: int, error: BaseException | None) -> dict:
    """``run.json``'s end fields: ``exit_code`` (the command's) and ``ended_by`` (None, or the error).

    ``code`` is the run's own exit code when it ended without an exception; an exception on
    its way out ends the command with 130 (KeyboardInterrupt) or 1 (any other).
    """
    if error is None:
        return {"exit_code": code, "ended_by": None}
    text = str(error)
    return {"exit_code": 130 if isinstance(error, KeyboardInterrupt) else 1,
            "ended_by": f"{type(error).__name__}: {text}" if text else type(error).__name__}


def _report_waypoints(out, trials: list, object_id) -> None:
    """After a ``schedule`` run: the logged tips' path as waypoint overrides, printed and in :data:`WAYPOINTS_FILE`."""
    if not trials:
        print("koopjax run: no trial of the schedule ran to its end; no waypoints written")
        return
    if object_id is not None:
        print(f"koopjax run: the schedule was played with object {object_id}; the desired trajectory is the path "
              "without an object, so no waypoints were written (run it with --config.object_id=None "
              "--config.lift=false)")
        return
    from koopjax.control.grasp_reference import logged_waypoints, waypoint_overrides

    words = waypoint_overrides(*logged_waypoints(out, trials))
    (out / WAYPOINTS_FILE).write_text(" ".join(words) + "\n")
    print(f"koopjax run: the tips' path ({'mean of ' if len(trials) > 1 else ''}{', '.join(trials)}) as the MPC's "
          f"desired trajectory, in {out / WAYPOINTS_FILE}; add to the mpc run:\n  {' '.join(words)}")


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

    config_file = args.config if args.config is not None else default_config_file(args.plant)
    config = load_config(config_file)
    require_config_kind(config, ("controller", "plant", "steps"), "koopjax run", config_file)
    apply_overrides(config, args.overrides, source=str(config_file))
    kind = args.plant or config.plant
    if kind not in PLANTS:
        raise ConfigError(f"plant {kind!r} in {config_file}: choose one of {', '.join(PLANTS)} (or pass --plant)")
    if args.config is None:
        print(f"koopjax run: plant={kind}, config {config_file} (--config chooses another)", flush=True)
    if kind == "hardware":
        check_hardware_config(config, args.overrides, config_file)
    else:
        _check_simulated_plant(config, kind)
    if config.controller.name not in CONTROLLERS:
        raise unknown_controller(config.controller.name)
    check_duties(config, kind)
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
    # the controller is built and compiled once, for every trial, before any device is touched;
    # a Ctrl-C meanwhile is held until the build returns (see HeldInterrupt)
    with HeldInterrupt("koopjax run: Ctrl-C: stopping once the controller is built (no device is opened; "
                       "Ctrl-C again quits at once)") as interrupt:
        import jax

        from koopjax.hardware.runloop import warm_up

        controller = warm_up(build_controller(config, len(STATE_NAMES), len(INPUT_NAMES)),
                             jax.random.PRNGKey(config.seed), len(STATE_NAMES))
    if interrupt.received:
        print("\nkoopjax run: interrupted while the controller was built; no device was opened")
        return 130
    out.mkdir(parents=True, exist_ok=True)
    run_info = {"plant": kind, "config_file": str(config_file), "overrides": list(args.overrides),
                "config": config.to_dict(), "provenance": provenance(), "controller_compile_s": controller.warmup_s}
    outcomes: list = []   # one summary per trial, for run.json after each trial and at the end

    def record(status: str, **end) -> None:
        write_json(out / "run.json", dict(run_info, trials=outcomes, status=status, **end))

    # "running" until the end record replaces it: a run killed outright (SIGKILL, power loss)
    # keeps it, so its last trial reads as unfinished (koopjax.data.dataset.run_faults)
    record("running")
    # from here on, every way out writes run.json's end fields (the finally below)
    plant = cleanup = error = None
    code = 0
    try:
        print(f"koopjax run: plant={kind}, writing to {out}", flush=True)
        plant, cleanup = _open_plant(kind, config)
        hold_s = config.hold_s / (config.emulator.time_scale if kind == "emulated" else 1.0)
        interactive = is_terminal(sys.stdout)
        cr = "\r" if interactive else ""
        finished = []   # trials that ran to their end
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
                                          "method": (_controller_method(config)
                                                     if config.controller.name in ("mpc", "schedule") else None),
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
            finished.append(trial)
            outcomes.append({"trial": trial, "rows": res.rows, "deadline_misses": res.deadline_misses,
                             "lift": None if res.outcome is None else dict(res.outcome._asdict())})
            record("running")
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
        if config.controller.name == "schedule":
            _report_waypoints(out, finished, config.object_id)
    except BaseException as err:
        error = err
        raise
    finally:
        try:
            if plant is not None:
                with SignalShield() as shield:   # a Ctrl-C now would skip closing the ports, the mocap and the arm
                    try:
                        plant.close()
                    finally:
                        cleanup()
                if shield.held:
                    print(f"koopjax run: {' and '.join(shield.held)} held off while the rig was closed")
        except BaseException as err:
            error = error or err
            raise
        finally:
            # run.json says how the run ended too (written at the start, before any device opened)
            record("ended", **end_fields(code, error))
    print(f"koopjax run: dataset in {out}")
    return code
