"""``koopjax grasp``: the grasping experiment (paper Table III) on the simulator.

Example::

    koopjax grasp --config configs/grasp.py --out runs/grasp            # 6 objects x 2 plates x 10
    koopjax grasp --config configs/grasp.py --out runs/grasp --quick    # smoke run, < 1 min
    koopjax grasp --config configs/grasp.py --out runs/g --config.trials=3 --config.methods=online_acd_edmd

Writes ``OUT/table.md`` and ``OUT/table.json`` (ours beside the paper's), ``OUT/trials.json``,
per-trial logs in the dataset format under ``OUT/trials/<method>/`` and tracking plots under
``OUT/plots/``.
"""

from __future__ import annotations

import argparse

ACCEPTS_OVERRIDES = True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="grasp", help="config file (default configs/grasp.py)")
    parser.add_argument("--out", default="runs/grasp", help="output directory")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: 2 objects, 1 trial each, 14 steps, fewer offline sets")


def quick_overrides(config) -> None:
    """Shrinks a grasp config in place for ``--quick`` (explicit overrides still win)."""
    config.objects = (1, 4)
    config.trials = 1
    config.steps = 14
    config.offline.n_sets = 4
    config.offline.duration_s = 8.0
    config.plots = True


def run(args) -> int:
    """Not jittable: runs the simulator and writes files."""
    import pathlib
    import sys

    from koopjax.progress import Progress
    from koopjax.config import apply_overrides, load_config, require_config_kind
    from koopjax.evaluation.grasping import method_names, run_grasp_experiment

    config = load_config(args.config)
    require_config_kind(config, ("plates", "objects", "mpc", "offline", "sim"), "koopjax grasp", args.config)
    if args.quick:
        quick_overrides(config)
    apply_overrides(config, args.overrides, source=str(args.config))
    out = pathlib.Path(args.out)
    not_run = {}
    methods = method_names(config)
    if "online_sindy" in methods:
        try:
            import koopjax.models.sindy  # noqa: F401
        except ModuleNotFoundError:
            methods.remove("online_sindy")
            not_run["online_sindy"] = "koopjax.models.sindy is not available in this version"
    config.methods = tuple(methods)

    progress = Progress("trials")

    print(f"koopjax grasp: {len(methods)} method(s) x {len(config.plates)} plate(s) x "
          f"{len(config.objects)} object(s) x {config.trials} trial(s) on {config.threads} thread(s)",
          file=sys.stderr)
    result = run_grasp_experiment(config, out, progress_fn=progress, not_run=not_run)
    print(pathlib.Path(result["paths"]["table_md"]).read_text())
    print(f"koopjax grasp: wrote {out} in {result['seconds']:.1f} s")
    return 0
