"""``koopjax import``: turn logs as they come (CSV, Parquet, NPZ, MATLAB, ROS 2 bags) into a dataset.

Examples::

    koopjax import runs/rig_a/*.csv --out data/rig_a --time time \\
        --states x1,y1,z1,x2,y2,z2,x3,y3,z3 --inputs pwm1,pwm2 --input-names u1,u2
    koopjax import trial.mat --out data/lab_b --time t --states tips --inputs duty \\
        --state-names x1,y1,z1,x2,y2,z2,x3,y3,z3 --input-names u1,u2
    koopjax import logs.mat --trials train --time t --states y --inputs u --out data/train   # struct/cell array
    koopjax import logs.npz --trials val --time t --states y --inputs u --out data/val       # keys val/<i>/<field>
    koopjax import runs.csv --trial-column run --time t --states y,d --inputs u --out data/runs
    koopjax import runs.parquet --trial-column run --time t --states y --inputs u --out data/runs
    koopjax import bags/run_01 bags/run_02 --time /force --states /force:data,/disp:data \\
        --inputs /cmd:data --out data/bags                                                 # one bag = one trial

Without ``--trials``/``--trial-column`` each file is one trial (see
:mod:`koopjax.evaluation.importers` for every form). The dataset then evaluates like any
other: ``koopjax evaluate --data OUT`` (no ``--config``: the generic evaluation).
"""

from __future__ import annotations

import argparse

STARTUP_IMPORTS = ("numpy",)   # the importers need no JAX (koopjax.cli.main holds Ctrl-C over these)


def _names(text):
    return [s.strip() for s in text.split(",") if s.strip()] if text else None


def _units(text):
    from koopjax.errors import ConfigError

    if not text:
        return None
    pairs = [w.split("=", 1) for w in _names(text)]
    if any(len(p) != 2 or not p[0].strip() for p in pairs):
        raise ConfigError(f"--units: expected column=unit pairs separated by commas; got {text!r}")
    return {k.strip(): v.strip() for k, v in pairs}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", help="input files (.csv, .parquet, .npz, .mat) or rosbag2 directories")
    parser.add_argument("--out", required=True, help="dataset directory to write")
    parser.add_argument("--time", required=True, help="time column / field name (seconds)")
    parser.add_argument("--states", required=True, help="comma-separated state columns / fields")
    parser.add_argument("--inputs", required=True, help="comma-separated input columns / fields")
    parser.add_argument("--state-names", default=None, help="names of the state columns in the dataset")
    parser.add_argument("--input-names", default=None, help="names of the input columns in the dataset")
    parser.add_argument("--sample-time", type=float, default=None, help="seconds (default: the mean of the time steps within 25 %% of their median)")
    parser.add_argument("--format", choices=("csv", "npz", "mat", "parquet", "rosbag2"), default=None,
                        help="override the suffix")
    parser.add_argument("--trials", default=None,
                        help="where the trials are: a .mat struct/cell array (dotted: data.train) or an .npz key "
                             "prefix (keys PREFIX/<trial>/<field>); each element a trial")
    parser.add_argument("--trial-column", default=None, help="CSV/Parquet column whose value names each row's trial")
    parser.add_argument("--periodic", default=None,
                        help="comma-separated state names (dataset names) that are angles in radians")
    parser.add_argument("--units", default=None, help="column=unit pairs, e.g. y=N,d=mm,u=V (default s, mm, duty)")
    parser.add_argument("--retime", action="store_true",
                        help="rebuild each trial's time as t0 + k * sample time (a fixed-rate log whose stamps "
                             "are rounded, repeated or jittery; sample time: --sample-time, else the log's span "
                             "over its steps); the largest shift is printed and stored")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset in --out")


def run(args) -> int:
    """Not jittable: reads and writes files."""
    import pathlib

    import numpy as np

    from koopjax.data.dataset import INDEX_FILE, validate_dataset, write_dataset
    from koopjax.errors import DatasetFormatError
    from koopjax.evaluation.importers import import_files

    index = pathlib.Path(args.out) / INDEX_FILE
    if index.exists() and not args.overwrite:   # before reading anything
        raise DatasetFormatError(f"{index} already exists: pass --overwrite to replace that dataset, or choose "
                                 "another --out")
    ds = import_files(args.files, time=args.time, states=_names(args.states), inputs=_names(args.inputs),
                      state_names=_names(args.state_names), input_names=_names(args.input_names),
                      sample_time=args.sample_time, fmt=args.format, trials=args.trials,
                      trial_column=args.trial_column, periodic=_names(args.periodic) or (),
                      units=_units(args.units), retime=args.retime)
    root = write_dataset(args.out, ds, overwrite=args.overwrite)
    summary = validate_dataset(root)
    missing = sum(summary.missing.values())
    missing_u = sum(int(np.isnan(tr.U).sum()) for tr in ds.trials)
    print(f"koopjax import: {summary.num_trials} trial(s), {sum(summary.rows.values())} rows, "
          f"{missing} missing state cells, {missing_u} missing input cells (their pairs are skipped); "
          f"states {list(ds.state_names)}, inputs {list(ds.input_names)}; "
          f"sample time {ds.sample_time * 1e3:.4g} ms ({1 / ds.sample_time:.4g} Hz)")
    if args.units is None and ds.units:     # the gripper defaults: say so, tables will print them
        print("koopjax import: no --units given, so the gripper's defaults were assumed: "
              + ", ".join(f"{k}={v}" for k, v in ds.units.items())
              + " (give --units column=unit,... for another system)")
    if args.retime:
        shift = max(tr.metadata.get("retimed_max_shift_s", 0.0) for tr in ds.trials)
        print(f"koopjax import: time rebuilt from the sample index (--retime); the log's stamps lie within "
              f"{shift * 1e3:.3g} ms of it")
    print(f"koopjax import: dataset written to {root}")
    return 0
