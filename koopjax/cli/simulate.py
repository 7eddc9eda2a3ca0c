"""``koopjax simulate``: run a data-collection protocol on the MuJoCo simulator.

Examples::

    koopjax simulate --config configs/unloaded_offline.py --out runs/unloaded --plot
    koopjax simulate --config loaded_offline --out runs/loaded --config.plate=asymmetric
    koopjax simulate --config online_trials --out runs/online --config.sim.occlusion_rate=0.05

Writes ``OUT/raw`` (and ``OUT/filtered`` when the protocol filters) in the logged-dataset
format, ``OUT/summary.json`` (trials, rows, grasp outcomes, timings), and with ``--plot``
``OUT/trial_<name>.png`` (tips, pressures, duties, lift) and ``OUT/scene.png``.
"""

from __future__ import annotations

import argparse

ACCEPTS_OVERRIDES = True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True,
                        help="protocol config: configs/unloaded_offline.py, loaded_offline.py or online_trials.py")
    parser.add_argument("--out", required=True, help="output directory (created)")
    parser.add_argument("--plot", action="store_true", help="also write PNG figures of the first trial and the scene")
    parser.add_argument("--threads", type=int, default=None, help="worker threads (default: the config's)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def _scene_figure(config, spec, out_dir):
    """Re-runs the first trial on one simulator, capturing the scene at reset, end and lift."""
    from koopjax.plants.figures import plot_scene, snapshot
    from koopjax.plants.protocols import sim_params_from_config
    from koopjax.plants.sim import GripperSim

    sim = GripperSim(sim_params_from_config(config))
    sim.reset(object_id=spec.object_id, plate=spec.plate, seed=spec.seed,
              initial_pressure_kpa=spec.initial_pressure_kpa)
    sim.set_mode(spec.modes)
    shots = [snapshot(sim, "t = 0 (after the approach)")]
    for u in spec.duties:
        sim.step(u)
    shots.append(snapshot(sim, f"t = {len(spec.duties) * sim.sample_time:g} s"))
    if spec.object_id is not None:
        outcome = sim.lift_test(spec.duties[-1], hold_s=spec.hold_s)
        shots.append(snapshot(sim, f"after lift + hold: {outcome.reason}"))
    sim.close()
    return plot_scene(shots, out_dir / "scene.png")


def run(args) -> int:
    import json
    import os
    import pathlib
    import time

    os.environ.setdefault("MUJOCO_GL", "egl")  # headless offscreen rendering where available

    from koopjax.progress import Progress
    from koopjax.config import apply_overrides, load_config, require_config_kind
    from koopjax.plants.batch import run_trial
    from koopjax.plants.protocols import build_specs, run_protocol

    config = load_config(args.config)
    require_config_kind(config, ("protocol", "sim"), "koopjax simulate", args.config)
    apply_overrides(config, args.overrides, source=str(args.config))
    if args.threads is not None:
        config.threads = int(args.threads)
    out_dir = pathlib.Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)

    counter = Progress("trials", enabled=not args.quiet)

    def progress(done, total):
        counter(f"simulate {config.protocol}", done, total)

    wall, cpu = time.perf_counter(), time.process_time()
    out = run_protocol(config, out_dir, progress_fn=progress)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    results = out["results"]
    summary = {
        "protocol": config.protocol,
        "raw": str(out["raw"]),
        "filtered": str(out["filtered"]) if out["filtered"] else None,
        "trials": len(results),
        "rows": {r.trial.name: int(r.trial.t.shape[0]) for r in results},
        "grasps": {r.trial.name: r.outcome._asdict() for r in results if r.outcome is not None},
        "wall_s": wall,
        "cpu_s": cpu,
        "threads": int(config.threads),
    }
    if args.plot:
        from koopjax.plants.figures import plot_trial
        from koopjax.plants.protocols import sim_params_from_config
        from koopjax.plants.sim import GripperSim

        specs = build_specs(config)
        # Plot a re-run of the first trial (identical to the logged one: same spec, same seed).
        first = run_trial(GripperSim(sim_params_from_config(config)), specs[0])
        summary["figures"] = [str(plot_trial(first, out_dir / f"trial_{first.trial.name}.png"))]
        scene, how = _scene_figure(config, specs[0], out_dir)
        summary["figures"].append(str(scene))
        summary["scene_drawn_with"] = how
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"koopjax simulate: {config.protocol}: {len(results)} trials in {wall:.1f} s wall "
          f"({cpu:.1f} s CPU); dataset {out['raw']}" + (f", filtered {out['filtered']}" if out["filtered"] else ""))
    print(f"koopjax simulate: results under {out_dir}")
    return 0
