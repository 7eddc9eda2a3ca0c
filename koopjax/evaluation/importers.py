"""Import recorded data from other rigs: CSV, NPZ or MATLAB ``.mat`` files -> a dataset.

Each file is one trial. The caller names the time column/field, the state columns and the
input columns as they appear in the file:

* **CSV**: a header row with column names; ``states``/``inputs`` name columns.
* **NPZ** (``numpy.savez``) and **MAT** (``scipy.io.savemat``, MATLAB v5 files; v7.3 HDF5
  files are not read): ``time``, ``states`` and ``inputs`` name arrays. A name may refer to a
  1-D array (one column) or a 2-D ``(samples, k)`` array (``k`` columns, named
  ``<name>_1 .. <name>_k`` unless ``state_names``/``input_names`` are given).

Missing samples may be NaN (or empty CSV cells). The input row convention of the logged
format applies: row ``k``'s input acts from ``t_k`` to ``t_{k+1}``.

Not jittable: reads and writes files.
"""

from __future__ import annotations

import csv
import math
import pathlib
import re
from typing import Sequence

import numpy as np

from koopjax.data.dataset import Dataset, Trial, default_units
from koopjax.errors import DatasetFormatError

FORMATS = ("csv", "npz", "mat")


def detect_format(path) -> str:
    """``"csv"``, ``"npz"`` or ``"mat"`` from the file suffix; DatasetFormatError otherwise."""
    suffix = pathlib.Path(path).suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        raise DatasetFormatError(f"file {path}: cannot tell the format from the suffix {suffix!r}; "
                                 f"use .csv, .npz or .mat (or pass fmt=)")
    return suffix


class _CsvColumns(dict):
    """Column name -> text cells; a column is parsed to floats only when asked for, so
    unrelated columns (labels, comments) never stop an import."""

    def __init__(self, path, cells: dict):
        super().__init__(cells)
        self.path = path

    def __getitem__(self, name):
        out = []
        for line, c in enumerate(dict.__getitem__(self, name), start=2):
            c = c.strip()
            try:
                out.append(math.nan if c.lower() in ("", "nan") else float(c))
            except ValueError:
                raise DatasetFormatError(f"file {self.path}, line {line}, field {name!r}: {c!r} is not a number "
                                         "(write nan or leave it empty for a missing sample)") from None
        return np.asarray(out, float)


def _read_csv(path: pathlib.Path) -> dict:
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DatasetFormatError(f"file {path}: empty; expected a header row of column names") from None
        cols = {h: [] for h in header}
        for line, cells in enumerate(reader, start=2):
            if not cells or all(not c.strip() for c in cells):
                continue
            if len(cells) != len(header):
                raise DatasetFormatError(f"file {path}, line {line}: {len(cells)} cells, header has {len(header)}")
            for h, c in zip(header, cells):
                cols[h].append(c)
    return _CsvColumns(path, cols)


def _read_npz(path: pathlib.Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}
    except Exception as err:  # a corrupt archive: say which file
        raise DatasetFormatError(f"file {path}: not a readable .npz archive ({err})") from err


def _read_mat(path: pathlib.Path) -> dict:
    import scipy.io

    try:
        data = scipy.io.loadmat(path, squeeze_me=False)
    except NotImplementedError as err:
        raise DatasetFormatError(f"file {path}: MATLAB v7.3 (HDF5) files are not supported; save with "
                                 f"-v7 or export CSV") from err
    except Exception as err:
        raise DatasetFormatError(f"file {path}: not a readable .mat file ({err})") from err
    return {k: np.asarray(v) for k, v in data.items() if not k.startswith("__")}


def _columns(fields: dict, names: Sequence[str], rename: Sequence[str] | None, what: str, path,
             rows: int | None) -> tuple[list[str], np.ndarray]:
    cols, out_names = [], []
    for name in names:
        if name not in fields:
            raise DatasetFormatError(f"file {path}: {what} column/field {name!r} not found; the file has "
                                     f"{sorted(fields)}")
        a = np.asarray(fields[name], float)
        if a.ndim == 2 and 1 in a.shape and (rows is None or a.shape[0] != rows):
            a = a.reshape(-1)  # MATLAB row vectors (1, T)
        if a.ndim == 1:
            cols.append(a[:, None])
            out_names.append(name)
        elif a.ndim == 2:
            if rows is not None and a.shape[0] != rows and a.shape[1] == rows:
                a = a.T
            cols.append(a)
            out_names += [name] if a.shape[1] == 1 else [f"{name}_{j + 1}" for j in range(a.shape[1])]
        else:
            raise DatasetFormatError(f"file {path}: {what} field {name!r} has shape {a.shape}; expected "
                                     f"(samples,) or (samples, k)")
    lengths = {c.shape[0] for c in cols}
    if len(lengths) > 1:
        raise DatasetFormatError(f"file {path}: {what} columns have different lengths {sorted(lengths)}")
    M = np.concatenate(cols, axis=1) if cols else np.zeros((rows or 0, 0))
    if rename is not None:
        if len(rename) != M.shape[1]:
            raise DatasetFormatError(f"file {path}: {len(rename)} {what} names given for {M.shape[1]} {what} "
                                     f"columns ({out_names})")
        out_names = list(rename)
    return [re.sub(r"[^A-Za-z0-9_.\-]", "_", n) for n in out_names], M


def import_trial(path, *, time: str, states: Sequence[str], inputs: Sequence[str],
                 state_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None,
                 name: str | None = None, fmt: str | None = None, metadata: dict | None = None):
    """Reads one file as a :class:`~koopjax.data.dataset.Trial`.

    Args:
      path: a ``.csv``, ``.npz`` or ``.mat`` file.
      time: the time column/field (seconds).
      states, inputs: state and input columns/fields, in the order wanted.
      state_names, input_names: names to give the columns in the dataset (default: as found).
      name: trial name (default: the file stem).
      fmt: force a format instead of the suffix.
      metadata: per-trial metadata (``source`` defaults to the file path).

    Returns:
      ``(trial, state_names, input_names)``.

    Raises:
      DatasetFormatError: unreadable file, missing column/field (the available ones listed),
      inconsistent lengths.
    """
    path = pathlib.Path(path)
    fmt = fmt or detect_format(path)
    if not path.is_file():
        raise DatasetFormatError(f"file {path} does not exist")
    reader = {"csv": _read_csv, "npz": _read_npz, "mat": _read_mat}.get(fmt)
    if reader is None:
        raise DatasetFormatError(f"unknown format {fmt!r}; choose from {FORMATS}")
    fields = reader(path)
    if time not in fields:
        raise DatasetFormatError(f"file {path}: time column/field {time!r} not found; the file has {sorted(fields)}")
    t = np.asarray(fields[time], float).reshape(-1)
    s_names, X = _columns(fields, states, state_names, "state", path, t.shape[0])
    u_names, U = _columns(fields, inputs, input_names, "input", path, t.shape[0])
    for what, M in (("state", X), ("input", U)):
        if M.shape[0] != t.shape[0]:
            raise DatasetFormatError(f"file {path}: {what} columns have {M.shape[0]} rows, time has {t.shape[0]}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise DatasetFormatError(f"file {path}: time {time!r} must be finite and strictly increasing")
    trial_name = re.sub(r"[^A-Za-z0-9_.\-]", "_", name or path.stem)
    meta = {"source": str(path)}
    meta.update(metadata or {})
    return Trial(trial_name, t, X, U, meta), tuple(s_names), tuple(u_names)


def import_files(paths: Sequence, *, time: str, states: Sequence[str], inputs: Sequence[str],
                 state_names=None, input_names=None, sample_time: float | None = None, fmt: str | None = None,
                 units: dict | None = None, metadata: dict | None = None) -> Dataset:
    """Reads several files (one trial each) into one :class:`~koopjax.data.dataset.Dataset`.

    ``sample_time`` defaults to the median time step over all files. Units default to the
    gripper convention (s, mm, duty fraction); pass ``units`` for other rigs.

    Raises:
      DatasetFormatError: see :func:`import_trial`; files whose columns differ.
    """
    if not paths:
        raise DatasetFormatError("no input files given")
    trials, names = [], None
    for p in paths:
        trial, s, u = import_trial(p, time=time, states=states, inputs=inputs, state_names=state_names,
                                   input_names=input_names, fmt=fmt)
        if names is None:
            names = (s, u)
        elif (s, u) != names:
            raise DatasetFormatError(f"file {p}: columns {s + u} differ from the first file's {names[0] + names[1]}")
        if any(tr.name == trial.name for tr in trials):
            trial = trial._replace(name=f"{trial.name}_{len(trials)}")
        trials.append(trial)
    if sample_time is None:
        steps = np.concatenate([np.diff(tr.t) for tr in trials if tr.t.shape[0] > 1] or [np.ones(1)])
        sample_time = float(np.median(steps))
    meta = {"source": "import", "files": [str(p) for p in paths]}
    meta.update(metadata or {})
    return Dataset(trials, names[0], names[1], float(sample_time), units or default_units(*names), meta)
