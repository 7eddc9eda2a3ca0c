"""The generic evaluation of any dataset: ``koopjax evaluate --data DIR [--train DIR]``, no config.

Starts from the shipped ``generic`` config (:mod:`koopjax.configs.generic`) and fills in what
depends on the dataset, unless the config already sets it:

* ``acd_edmd.spaces``: ``S1`` for each state named in the dataset's metadata
  ``periodic_states`` (see :mod:`koopjax.evaluation.importers`), ``R`` for the others;
* ``state_bounds`` / ``input_bounds``: the normalisation boxes, the range of the data (and
  of the training data) plus 10 % per column; periodic states get ``(-1, 1)``, i.e. none,
  so that ``sin θ`` and ``cos θ`` see the angle itself;
* the training data of the offline rows, when no ``--train`` is given: with two or more
  trials the last ``ceil(held_out · B)`` trials (at least one, at most ``B - 1``) are held
  out and the others train; a single trial is split in time, its first ``1 - held_out`` of
  rows training and the rest held out. Both the offline and the online rows are then scored
  on the held-out part, so the two are comparable. The split is written under
  ``OUT/split/{train,held_out}`` and reported: as datasets, or, for a folder of ``koopjax
  run`` runs (trials ``<run>/<trial>``), as folders of runs, so that the trials keep their
  names in the tables (:func:`~koopjax.data.dataset.write_datasets`).

Not jittable: reads and writes datasets.
"""

from __future__ import annotations

import math
import pathlib
import shutil
from typing import NamedTuple

import numpy as np

from koopjax.data.dataset import Dataset, Trial, read_datasets, write_datasets
from koopjax.errors import DataError, DatasetFormatError
from koopjax.evaluation.importers import PERIODIC_KEY

HELD_OUT = 0.25
MARGIN = 0.1  # the normalisation box: data range widened by this fraction on each side


class SplitInfo(NamedTuple):
    """How the generic evaluation got its training data.

    Attributes:
      how: ``"given"`` (``--train``), ``"by trial"``, ``"in time"`` or ``"none"`` (online only).
      train_dir, data_dir: the datasets it fitted on and scored on.
      train_trials, held_out_trials: trial names.
    """

    how: str
    train_dir: str
    data_dir: str
    train_trials: tuple
    held_out_trials: tuple

    def describe(self) -> str:
        if self.how == "none":
            return f"online only: every trial of {self.data_dir} scored"
        if self.how == "given":
            return f"offline fit on {self.train_dir}, scored on {self.data_dir}"
        return (f"split {self.how}: fit on {list(self.train_trials)}, scored on {list(self.held_out_trials)} "
                f"(written to {self.train_dir} and {self.data_dir})")


def split_dataset(ds: Dataset, held_out: float = HELD_OUT) -> tuple[Dataset, Dataset, str]:
    """Training and held-out parts of ``ds`` (see the module docstring for the rule).

    Returns:
      ``(train, held_out, how)`` with ``how`` ``"by trial"`` or ``"in time"``.

    Raises:
      DataError: ``held_out`` outside ``(0, 1)``, or a single trial too short to split.
    """
    if not 0.0 < held_out < 1.0:
        raise DataError(f"held-out fraction must lie in (0, 1); got {held_out}")
    trials = list(ds.trials)
    if len(trials) >= 2:
        k = min(len(trials) - 1, max(1, math.ceil(held_out * len(trials))))
        return ds._replace(trials=trials[:-k]), ds._replace(trials=trials[-k:]), "by trial"
    (tr,) = trials
    rows = tr.t.shape[0]
    cut = int(round((1.0 - held_out) * rows))
    if cut < 3 or rows - cut < 3:
        raise DataError(f"trial {tr.name!r} has {rows} rows: too short to split in time into training and "
                        f"held-out parts (held-out fraction {held_out}); pass --train DIR")

    def part(name, sl):
        return Trial(f"{tr.name}_{name}", tr.t[sl], tr.X[sl], tr.U[sl], dict(tr.metadata, split=name))

    return (ds._replace(trials=[part("train", slice(0, cut))]),
            ds._replace(trials=[part("held_out", slice(cut, rows))]), "in time")


def dataset_spaces(state_names, periodic) -> str:
    """The ``acd`` dictionary's ``spaces`` string: ``S1`` for periodic states, ``R`` otherwise."""
    return " ".join("S1" if name in set(periodic) else "R" for name in state_names)


def _box(arrays, periodic_mask=None):
    V = np.concatenate([a.reshape(-1, a.shape[-1]) for a in arrays])
    with np.errstate(all="ignore"):
        lo, hi = np.nanmin(V, axis=0), np.nanmax(V, axis=0)
    lo = np.where(np.isfinite(lo), lo, -1.0)
    hi = np.where(np.isfinite(hi), hi, 1.0)
    span = np.maximum(hi - lo, 1e-9 * np.maximum(1.0, np.abs(hi)))
    lo, hi = lo - MARGIN * span, hi + MARGIN * span
    if periodic_mask is not None:
        lo, hi = np.where(periodic_mask, -1.0, lo), np.where(periodic_mask, 1.0, hi)
    return tuple(float(v) for v in lo), tuple(float(v) for v in hi)


def _columns(ds: Dataset, names, have, what: str, where: str):
    names = tuple(names) if len(names) else tuple(have)
    missing = [n for n in names if n not in have]
    if missing:
        raise DatasetFormatError(f"{where}: {what} column(s) {missing} are not in the dataset (its {what} "
                                 f"columns: {list(have)})")
    return names


def prepare_generic(config, data_dir, train_dir=None, *, out_dir, held_out: float = HELD_OUT):
    """Fills the dataset-dependent keys of a generic config and prepares the evaluation.

    Args:
      config: the ``generic`` config (overrides applied); changed in place.
      data_dir: the dataset to evaluate, or a folder of them (``koopjax run``'s out_dir).
      train_dir: the offline training dataset (or folder of them); None splits ``data_dir``
        (offline modes).
      out_dir: where the split datasets are written (``out_dir/split``; the split's own
        ``train`` and ``held_out`` there are replaced).
      held_out: fraction held out by the split.

    Returns:
      ``(prepared, split_info)``: a :class:`~koopjax.evaluation.runner.Prepared` and
      :class:`SplitInfo`.

    Raises:
      ConfigError, DatasetFormatError, DataError: as :func:`koopjax.evaluation.runner.prepare`;
      periodic states that are not state columns.
    """
    from koopjax.evaluation.runner import prepare

    data = read_datasets(data_dir, where="koopjax evaluate --data")
    periodic = list(data.metadata.get(PERIODIC_KEY, []) or [])
    unknown = sorted(set(periodic) - set(data.state_names))
    if unknown:
        raise DatasetFormatError(f"dataset {data_dir}: metadata {PERIODIC_KEY} names {unknown}, which are not "
                                 f"state columns ({list(data.state_names)})")
    states = _columns(data, config.states, data.state_names, "state", f"dataset {data_dir}")
    inputs = _columns(data, config.inputs, data.input_names, "input", f"dataset {data_dir}")
    offline = config.mode in ("offline", "both")
    if train_dir:
        train = read_datasets(train_dir, where="koopjax evaluate --train")
        split = SplitInfo("given", str(train_dir), str(data_dir), tuple(t.name for t in train.trials),
                          tuple(t.name for t in data.trials))
    elif offline:
        train, data, how = split_dataset(data, held_out)
        root = pathlib.Path(out_dir) / "split"
        split = SplitInfo(how, str(root / "train"), str(root / "held_out"), tuple(t.name for t in train.trials),
                          tuple(t.name for t in data.trials))
    else:
        train = None
        split = SplitInfo("none", "", str(data_dir), (), tuple(t.name for t in data.trials))
    for name in ("acd_edmd", "acd_edmd_prior", "acd_edmd_gated", "acd_edmd_kalman"):
        if name in config and tuple(config[name].get("spaces", ("",))) in ((), ("",)):
            config[name].spaces = (dataset_spaces(states, periodic),)
    sets = [d for d in (data, train) if d is not None and all(n in d.state_names for n in states)
            and all(n in d.input_names for n in inputs)]  # prepare() reports a training set that lacks some
    if not len(config.state_bounds):
        mask = np.array([n in periodic for n in states])
        config.state_bounds = _box([tr.X[:, [d.state_names.index(n) for n in states]]
                                    for d in sets for tr in d.trials], mask)
    if not len(config.input_bounds):
        config.input_bounds = _box([tr.U[:, [d.input_names.index(n) for n in inputs]]
                                    for d in sets for tr in d.trials])
    created = not pathlib.Path(out_dir).exists()
    try:
        if split.how in ("by trial", "in time"):
            for part, ds in (("train", train), ("held_out", data)):
                # an earlier split of other runs left there would be read back with this one
                shutil.rmtree(root / part, ignore_errors=True)
                write_datasets(root / part, ds)
            train_dir, data_dir = root / "train", root / "held_out"
        # the training set is given on to online-only runs too: the adaptive methods fit their prior on it
        return prepare(config, data_dir, train_dir), split
    except Exception:  # refused before any computation: leave no output behind
        if split.how in ("by trial", "in time"):
            shutil.rmtree(root, ignore_errors=True)
            if created:
                shutil.rmtree(out_dir, ignore_errors=True)
        raise
