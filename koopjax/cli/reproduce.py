"""``koopjax reproduce [--quick]``: the main job.

Runs every experiment this version provides and writes its results under ``--out``. At
present that is the online ACD-EDMD modelling demo (``koopjax online``); the paper's
Table I / II / III pipelines join as their sub-commands land.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/reproduce", help="output directory")
    parser.add_argument("--quick", action="store_true", help="small sizes (minutes on 2 cores)")


def run(args) -> int:
    """Not jittable: orchestrates sub-commands that write files."""
    import pathlib

    from koopjax.cli import online

    out = pathlib.Path(args.out)
    ns = argparse.Namespace(out=str(out / "online"), n_t="3,5,10", steps=40 if args.quick else 200, data=None, trial=None,
                            seed=0, no_plot=False)
    return online.run(ns)
