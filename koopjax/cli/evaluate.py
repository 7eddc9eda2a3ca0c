"""``koopjax evaluate``: evaluate models on a logged dataset from a config.

Examples::

    koopjax evaluate --data runs/online/raw --config configs/errorbars.py --out runs/eval
    koopjax evaluate --data runs/online/raw --train runs/unloaded/filtered --config table1 \\
        --out runs/table1 --config.n_t=3,5,10 --config.methods=acd_edmd,persistence
    koopjax evaluate --data runs/online/raw --config design_sweep --out runs/sweep \\
        --config.selection.enabled=true
    koopjax evaluate --data data/my_rig --out runs/my_rig        # no --config: the generic evaluation

Without ``--config`` any dataset is evaluated with the shipped ``generic`` config over its
own states and inputs (:mod:`koopjax.evaluation.generic`: ACD-EDMD, EDMDc, SINDy, LSTM and
persistence, online and offline, split by trial or in time when no ``--train`` is given).

Writes JSON, CSV and Markdown tables, PNG figures and a summary under ``--out`` and prints
where. Everything is validated before any computation (unknown config keys, methods,
dictionaries, missing columns, ``N_T`` longer than a trial).
"""

from __future__ import annotations

import argparse

ACCEPTS_OVERRIDES = True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", default=None, help="dataset directory to evaluate on, or a folder of them (koopjax run's out_dir; else config.data)")
    parser.add_argument("--train", default=None, help="training dataset of the offline mode and the adaptive priors, or a folder of them (else config.train_data)")
    parser.add_argument("--config", default=None, help="an evaluation config: table1, errorbars, design_sweep, adaptive, "
                        "generic or a path (default: generic, the evaluation of any dataset)")
    parser.add_argument("--held-out", type=float, default=None,
                        help="generic evaluation without --train: fraction of trials (or of a single trial's "
                             "rows) held out from the offline fit (default 0.25)")
    parser.add_argument("--out", required=True, help="output directory (created)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--distributed", action="store_true",
                        help="join a multi-process JAX run first (SLURM/Open MPI detected; else give the next three); "
                             "process 0 writes the results")
    parser.add_argument("--coordinator", default=None, help="host:port of process 0 (with --distributed)")
    parser.add_argument("--num-processes", type=int, default=None, help="number of processes (with --distributed)")
    parser.add_argument("--process-id", type=int, default=None, help="this process's index (with --distributed)")


def check_dataset_arguments(*flags) -> None:
    """Refuses a dataset argument that is a file or no directory, before anything is read.

    Args:
      flags: ``(flag, value)`` pairs, e.g. ``("--data", args.data)``; a value of None or ``""``
        is not checked.

    Raises:
      DatasetFormatError: naming the flag, its value and what a dataset directory is.
    """
    import pathlib

    from koopjax.errors import DatasetFormatError

    for flag, value in flags:
        if value and pathlib.Path(value).is_file():
            raise DatasetFormatError(f"{flag} {value}: a file, not a dataset directory; turn a log into a dataset "
                                     f"first: koopjax import {value} --out DIR --time ... --states ... --inputs ... "
                                     "(README, 'Your own data')")
        if value and not pathlib.Path(value).is_dir():
            raise DatasetFormatError(f"{flag} {value}: no such dataset directory (a dataset is a directory with "
                                     "dataset.json, as koopjax import or koopjax simulate write it, or a folder of "
                                     "them, as koopjax run's out_dir)")


def run(args) -> int:
    """Not jittable: reads datasets, runs sweeps, writes files."""
    if getattr(args, "distributed", False):
        import tempfile

        import jax

        from koopjax.evaluation.sharding import initialize_distributed

        initialize_distributed(args.coordinator, args.num_processes, args.process_id)
        if jax.process_index() != 0:  # every process computes its share; process 0 alone writes --out
            args.out = tempfile.mkdtemp(prefix=f"koopjax-evaluate-p{jax.process_index()}-")
    from koopjax.config import load_config
    from koopjax.evaluation.runner import evaluate, prepare

    check_dataset_arguments(("--data", args.data), ("--train", args.train))
    config = load_config(args.config or "generic", args.overrides)
    generic = bool(config.get("generic", False))  # the generic config or a copy of it
    if generic:  # the generic evaluation: dataset-dependent keys filled from the data
        from koopjax.evaluation.generic import HELD_OUT, prepare_generic

        if not args.data:
            from koopjax.errors import ConfigError

            raise ConfigError("the generic evaluation evaluates a dataset: pass --data DIR")
        held_out = HELD_OUT if args.held_out is None else args.held_out
        prepared, split = prepare_generic(config, args.data, args.train, out_dir=args.out, held_out=held_out)
        print(f"koopjax evaluate: generic config; {split.describe()}")
    else:
        from koopjax.evaluation.runner import NotAnEvaluationConfig

        try:
            prepared = prepare(config, args.data, args.train)
        except NotAnEvaluationConfig as e:
            raise NotAnEvaluationConfig(f"--config {args.config}: {e}") from None
    out = evaluate(prepared, args.out, progress=not args.quiet)
    from koopjax.evaluation.metrics import MIN_COVERAGE, coverage, ranked_rows, score

    for mode in ("offline", "online"):
        if mode in out:
            rows = out[mode]
            ranked = ranked_rows(rows, scale=out.get("scale"))
            kept = {id(r) for r in ranked}
            left_out = [(r, c) for r, c in zip(rows, coverage(rows)) if id(r) not in kept]
            if left_out:
                print(f"koopjax evaluate: {mode}: {len(left_out)} row(s) not ranked (no finite MSE, or predictions on "
                      f"fewer than {MIN_COVERAGE:.0%} of the samples the best-covered row scored): "
                      + "; ".join(f"{r.design} N_T {r.n_t or 'offline'} ({c:.0%})" for r, c in left_out[:6])
                      + (" ..." if len(left_out) > 6 else ""))
            best = ranked[0] if ranked else None
            if best is not None:     # a mean of MSEs in different units means nothing: then the score
                figure = (f" MSE {best.overall:.4g} (pooled {best.pooled_overall:.4g}) {out['units']}"
                          if out.get("scale") is None else
                          f": MSE / persistence MSE {score(best, out['scale']):.3g} "
                          "(mean over the columns, whose units differ)")
                print(f"koopjax evaluate: {mode}: {len(out[mode])} rows; best {best.design} "
                      f"(N_T {best.n_t or 'offline'}){figure}")
    if out["selection"] is not None:
        s = out["selection"]
        print(f"koopjax evaluate: selected {s.chosen.design}, N_T {s.chosen.n_t} on {len(s.train_trials)} "
              f"training trials; held-out MSE {s.held_out.overall:.4g} {out['units']}")
    print(f"koopjax evaluate: {len(out['paths'])} files in {out['seconds']:.1f} s under {args.out}")
    return 0
