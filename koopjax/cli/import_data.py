"""``koopjax import``: turn CSV, NPZ or MATLAB ``.mat`` files into a dataset.

Examples::

    koopjax import runs/rig_a/*.csv --out data/rig_a --time time \\
        --states x1,y1,z1,x2,y2,z2,x3,y3,z3 --inputs pwm1,pwm2 --input-names u1,u2
    koopjax import trial.mat --out data/lab_b --time t --states tips --inputs duty \\
        --state-names x1,y1,z1,x2,y2,z2,x3,y3,z3 --input-names u1,u2

Each file becomes one trial; the dataset then evaluates like any other
(``koopjax evaluate --data OUT ...``).
"""

from __future__ import annotations

import argparse


def _names(text):
    return [s.strip() for s in text.split(",") if s.strip()] if text else None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", help="input files, one trial each (.csv, .npz, .mat)")
    parser.add_argument("--out", required=True, help="dataset directory to write")
    parser.add_argument("--time", required=True, help="time column / field name (seconds)")
    parser.add_argument("--states", required=True, help="comma-separated state columns / fields")
    parser.add_argument("--inputs", required=True, help="comma-separated input columns / fields")
    parser.add_argument("--state-names", default=None, help="names of the state columns in the dataset")
    parser.add_argument("--input-names", default=None, help="names of the input columns in the dataset")
    parser.add_argument("--sample-time", type=float, default=None, help="seconds (default: median time step)")
    parser.add_argument("--format", choices=("csv", "npz", "mat"), default=None, help="override the suffix")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset in --out")


def run(args) -> int:
    """Not jittable: reads and writes files."""
    from koopjax.data.dataset import validate_dataset, write_dataset
    from koopjax.evaluation.importers import import_files

    ds = import_files(args.files, time=args.time, states=_names(args.states), inputs=_names(args.inputs),
                      state_names=_names(args.state_names), input_names=_names(args.input_names),
                      sample_time=args.sample_time, fmt=args.format)
    root = write_dataset(args.out, ds, overwrite=args.overwrite)
    summary = validate_dataset(root)
    missing = sum(summary.missing.values())
    print(f"koopjax import: {summary.num_trials} trial(s), {sum(summary.rows.values())} rows, "
          f"{missing} missing state cells; states {list(ds.state_names)}, inputs {list(ds.input_names)}")
    print(f"koopjax import: dataset written to {root}")
    return 0
