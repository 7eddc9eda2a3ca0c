"""The logged-dataset format: one CSV per trial plus a ``dataset.json`` (``DESIGN.md`` §5).

Every source of data (the MuJoCo simulator, the emulated rig, the real rig's logger, the
importer) writes this format and every consumer reads it, so a dataset from any source is
evaluated the same way.

Layout of a dataset directory::

    DIR/
      dataset.json          # column names, sample time, units, per-trial metadata
      <trial name>.csv      # header ``t,<state names>,<input names>``, one row per sample

``dataset.json`` holds::

    {"format": "koopjax-dataset", "version": 1,
     "state_names": ["x1", ...], "input_names": ["u1", "u2"],
     "sample_time": 0.5,                       # seconds
     "units": {"t": "s", "x1": "mm", ..., "u1": "duty fraction"},
     "metadata": {...},                        # dataset-wide (source, protocol, ...)
     "trials": [{"name": "set_00", "file": "set_00.csv", "metadata": {...}}, ...]}

Per-trial metadata carries at least ``object`` (int or null), ``plate``, ``loaded`` and
``source`` when the writer knows them; the reader keeps whatever is there.

Row convention: row ``k`` holds the time ``t_k`` (seconds, strictly increasing, finite), the
state ``x_k`` observed at ``t_k`` and the input ``u_k`` applied from ``t_k`` to ``t_{k+1}``.
A trial of ``T + 1`` rows therefore yields ``X (T+1, n)`` and ``U (T, m)`` in the core's
convention (:meth:`Trial.pairs`); the last row's input is usually NaN (nothing was applied
after the last sample).

Missing values: ``nan`` (any case) or an empty cell is a missing sample (an occluded marker),
kept as NaN and never an error. Anything else that does not parse as a finite number
(including ``inf``) is an error.
The time column may not be missing.

Errors: every defect raises :class:`koopjax.errors.DatasetFormatError` naming the file, the
line (1-based, the header is line 1) and the field.

Not jittable: everything here performs file I/O.
"""

from __future__ import annotations

import csv
import json
import math
import os
import pathlib
import re
import warnings
from typing import NamedTuple, Sequence

import numpy as np

from koopjax.errors import DataError, DataNote, DatasetFormatError, listed

FORMAT_NAME = "koopjax-dataset"
FORMAT_VERSION = 1
INDEX_FILE = "dataset.json"
TIME_COLUMN = "t"

_MISSING = {"", "nan", "+nan", "-nan"}
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


class Trial(NamedTuple):
    """One logged trial.

    Attributes:
      name: trial name, also the CSV file stem (letters, digits, ``_ . -``).
      t: ``(T+1,)`` sample times, seconds, strictly increasing.
      X: ``(T+1, n)`` states at ``t`` (mm for tip positions), NaN where missing.
      U: ``(T+1, m)`` inputs applied from ``t[k]`` to ``t[k+1]`` (duty fractions); the last
        row is usually NaN.
      metadata: per-trial facts (object, plate, loaded, source, ...), JSON-serialisable.
    """

    name: str
    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    metadata: dict

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The trial in the core's convention.

        Returns:
          ``(X, U)`` with ``X (T+1, n)`` and ``U (T, m)``: ``U[k]`` drives ``X[k] -> X[k+1]``.
        """
        return self.X, self.U[:-1]

    @property
    def num_samples(self) -> int:
        """Number of rows ``T + 1``."""
        return int(self.t.shape[0])


class Dataset(NamedTuple):
    """A logged dataset: trials plus the column description shared by all of them.

    Attributes:
      trials: list of :class:`Trial`.
      state_names: the ``n`` state column names, in order.
      input_names: the ``m`` input column names, in order.
      sample_time: nominal sample period, seconds.
      units: column name -> unit string (``"t"`` included).
      metadata: dataset-wide facts (source, protocol, config, ...).
    """

    trials: list
    state_names: tuple
    input_names: tuple
    sample_time: float
    units: dict
    metadata: dict

    def trial(self, name: str) -> Trial:
        """Returns the trial called ``name``; ``KeyError`` if absent."""
        for tr in self.trials:
            if tr.name == name:
                return tr
        raise KeyError(f"dataset has no trial {name!r} (trials: {', '.join(t.name for t in self.trials)})")


class DatasetSummary(NamedTuple):
    """What :func:`validate_dataset` found in a valid dataset.

    Attributes:
      path: the dataset directory.
      num_trials: number of trials.
      rows: trial name -> number of rows.
      missing: trial name -> number of missing (NaN) state cells.
    """

    path: pathlib.Path
    num_trials: int
    rows: dict
    missing: dict


# ----------------------------------------------------------------------------- helpers


def _error(file, message: str, *, line: int | None = None, field: str | None = None) -> DatasetFormatError:
    where = [f"file {file}"]
    if line is not None:
        where.append(f"line {line}")
    if field is not None:
        where.append(f"field {field!r}")
    return DatasetFormatError(f"{', '.join(where)}: {message}")


def _format_cell(value: float) -> str:
    v = float(value)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)  # shortest text that round-trips exactly


def _parse_cell(text: str, *, file, line: int, field: str) -> float:
    s = text.strip()
    if s.lower() in _MISSING:
        return math.nan
    try:
        value = float(s)
    except ValueError:
        raise _error(file, f"cell {text!r} is not a number (write nan or leave it empty for a "
                           "missing sample)", line=line, field=field) from None
    if math.isinf(value):
        raise _error(file, f"cell {text!r} is infinite; write nan for a missing sample", line=line, field=field)
    return value


def _check_names(names, what: str, file) -> tuple[str, ...]:
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) and n for n in names):
        raise _error(file, f"{what} must be a list of non-empty strings; got {names!r}", field=what)
    names = tuple(names)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise _error(file, f"{what} repeats column names {dup}", field=what)
    if TIME_COLUMN in names:
        raise _error(file, f"{what} may not contain the time column {TIME_COLUMN!r}", field=what)
    return names


def _check_trial_name(name, file) -> str:
    if not isinstance(name, str) or not _SAFE_NAME.match(name):
        raise _error(file, f"trial name {name!r} must start with a letter or digit and use only "
                           "letters, digits, '_', '.', '-'", field="name")
    return name


def to_jsonable(value):
    """Converts NumPy scalars/arrays and tuples to plain JSON types; non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_json_atomic(path: pathlib.Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(to_jsonable(obj), fh, indent=1, allow_nan=False)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _index(state_names, input_names, sample_time, units, metadata, trials) -> dict:
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "state_names": list(state_names),
        "input_names": list(input_names),
        "sample_time": float(sample_time),
        "units": dict(units or {}),
        "metadata": dict(metadata or {}),
        "trials": list(trials),
    }


def default_units(state_names: Sequence[str], input_names: Sequence[str]) -> dict:
    """Units of the gripper convention: seconds, millimetres, duty fractions."""
    units = {TIME_COLUMN: "s"}
    units.update({n: "mm" for n in state_names})
    units.update({n: "duty fraction" for n in input_names})
    return units


# ----------------------------------------------------------------------------- writing


def _write_trial_csv(path: pathlib.Path, trial: Trial, state_names, input_names) -> None:
    t = np.asarray(trial.t, dtype=float)
    X = np.asarray(trial.X, dtype=float)
    U = np.asarray(trial.U, dtype=float)
    n, m = len(state_names), len(input_names)
    rows = t.shape[0] if t.ndim == 1 else -1
    if t.ndim != 1 or X.shape != (rows, n) or U.shape not in ((rows, m), (rows - 1, m)):
        raise DatasetFormatError(
            f"trial {trial.name!r}: shapes t {t.shape}, X {X.shape}, U {U.shape} do not fit "
            f"(T+1,), (T+1, {n}), (T+1, {m}) or (T, {m})")
    if U.shape[0] == rows - 1:  # core convention (T, m): pad the last row with NaN
        U = np.vstack([U, np.full((1, m), np.nan)])
    with open(path, "w", encoding="utf-8", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow([TIME_COLUMN, *state_names, *input_names])
        for k in range(rows):
            writer.writerow([_format_cell(t[k])] + [_format_cell(v) for v in X[k]]
                            + [_format_cell(v) for v in U[k]])


def write_dataset(path: str | os.PathLike, dataset: Dataset, *, overwrite: bool = False) -> pathlib.Path:
    """Writes ``dataset`` as a dataset directory and validates what was written.

    Args:
      path: directory to create (parents included).
      dataset: the trials and their column description. A trial's ``U`` may be ``(T+1, m)``
        or ``(T, m)`` (then the last row is written as NaN).
      overwrite: allow writing into a directory that already holds a ``dataset.json``.

    Returns:
      The dataset directory.

    Raises:
      DatasetFormatError: bad names or shapes, or an existing dataset without ``overwrite``.

    Not jittable: writes files.
    """
    root = pathlib.Path(path)
    index_path = root / INDEX_FILE
    state_names = _check_names(dataset.state_names, "state_names", index_path)
    input_names = _check_names(dataset.input_names, "input_names", index_path)
    if set(state_names) & set(input_names):
        raise _error(index_path, f"names used as both state and input: {sorted(set(state_names) & set(input_names))}")
    if index_path.exists() and not overwrite:
        raise DatasetFormatError(f"{index_path} already exists; pass overwrite=True or choose another directory")
    root.mkdir(parents=True, exist_ok=True)
    entries, seen = [], set()
    for trial in dataset.trials:
        name = _check_trial_name(trial.name, index_path)
        if name in seen:
            raise _error(index_path, f"two trials are called {name!r}", field="name")
        seen.add(name)
        file = f"{name}.csv"
        _write_trial_csv(root / file, trial, state_names, input_names)
        entries.append({"name": name, "file": file, "metadata": dict(trial.metadata or {})})
    units = dataset.units or default_units(state_names, input_names)
    _write_json_atomic(index_path, _index(state_names, input_names, dataset.sample_time, units,
                                          dataset.metadata, entries))
    validate_dataset(root)
    return root


class TrialWriter:
    """Appends one trial to a dataset directory row by row, flushing every row.

    Made for run loops that must not lose data on a crash: the trial is listed in
    ``dataset.json`` when it opens, and every :meth:`append` writes and flushes one CSV row,
    so whatever was logged before a failure is a valid (shorter) trial. Several trials may be
    written into one directory in turn; the column description must match the directory's.

    Example::

        with TrialWriter(out_dir, "grasp_03", state_names=STATE_NAMES, input_names=INPUT_NAMES,
                         sample_time=0.5, trial_metadata={"object": 1}) as log:
            for k in range(26):
                log.append(t, tips, duty)

    Not jittable: writes files.
    """

    def __init__(self, directory: str | os.PathLike, name: str, *, state_names: Sequence[str],
                 input_names: Sequence[str], sample_time: float, units: dict | None = None,
                 dataset_metadata: dict | None = None, trial_metadata: dict | None = None,
                 fsync: bool = False):
        """Opens ``directory/name.csv`` and registers the trial in ``dataset.json``.

        Args:
          directory: dataset directory (created if needed).
          name: trial name (file stem); must not be listed yet.
          state_names, input_names: column names, ``n`` and ``m`` of them.
          sample_time: nominal sample period, seconds.
          units: column -> unit; defaults to :func:`default_units`.
          dataset_metadata: dataset-wide metadata, used when the directory is new.
          trial_metadata: this trial's metadata (object, plate, loaded, source, ...).
          fsync: also ``os.fsync`` after every row (slower, survives power loss).

        Raises:
          DatasetFormatError: the directory's dataset has other columns, or the name is taken.
        """
        self.root = pathlib.Path(directory)
        self.name = _check_trial_name(name, self.root / INDEX_FILE)
        self.state_names = _check_names(state_names, "state_names", self.root / INDEX_FILE)
        self.input_names = _check_names(input_names, "input_names", self.root / INDEX_FILE)
        self.path = self.root / f"{self.name}.csv"
        self._fsync = fsync
        self._last_t = -math.inf
        self.rows = 0
        self.root.mkdir(parents=True, exist_ok=True)
        index_path = self.root / INDEX_FILE
        if index_path.exists():
            index = _read_index(self.root)
            if tuple(index["state_names"]) != self.state_names or tuple(index["input_names"]) != self.input_names:
                raise _error(index_path, "the existing dataset has columns "
                             f"{index['state_names'] + index['input_names']}, this trial "
                             f"{list(self.state_names + self.input_names)}; write it to another directory")
            if any(e["name"] == self.name for e in index["trials"]):
                raise _error(index_path, f"trial {self.name!r} is already listed", field="name")
            index["trials"].append({"name": self.name, "file": self.path.name, "metadata": dict(trial_metadata or {})})
        else:
            index = _index(self.state_names, self.input_names, sample_time,
                           units or default_units(self.state_names, self.input_names), dataset_metadata,
                           [{"name": self.name, "file": self.path.name, "metadata": dict(trial_metadata or {})}])
        self._fh = open(self.path, "w", encoding="utf-8", newline="")
        self._fh.write(",".join([TIME_COLUMN, *self.state_names, *self.input_names]) + "\n")
        self._flush()
        _write_json_atomic(index_path, index)

    def _flush(self) -> None:
        self._fh.flush()
        if self._fsync:
            os.fsync(self._fh.fileno())

    def append(self, t: float, x, u) -> None:
        """Writes one row: time ``t`` (s), state ``x (n,)``, input ``u (m,)`` applied from ``t``.

        Pass ``u`` full of NaN (or ``None``) for the last sample of a trial.

        Raises:
          DatasetFormatError: wrong sizes, non-finite or non-increasing time, closed writer.
        """
        if self._fh is None:
            raise DatasetFormatError(f"file {self.path}: trial writer is closed")
        x = np.asarray(x, dtype=float).reshape(-1)
        u = np.full(len(self.input_names), np.nan) if u is None else np.asarray(u, dtype=float).reshape(-1)
        line = self.rows + 2
        if x.shape[0] != len(self.state_names):
            raise _error(self.path, f"state has {x.shape[0]} values, expected {len(self.state_names)}", line=line)
        if u.shape[0] != len(self.input_names):
            raise _error(self.path, f"input has {u.shape[0]} values, expected {len(self.input_names)}", line=line)
        t = float(t)
        if not math.isfinite(t) or t <= self._last_t:
            raise _error(self.path, f"time {t!r} must be finite and greater than the previous {self._last_t!r}",
                         line=line, field=TIME_COLUMN)
        self._fh.write(",".join([_format_cell(t)] + [_format_cell(v) for v in x] + [_format_cell(v) for v in u]) + "\n")
        self._flush()
        self._last_t = t
        self.rows += 1

    def close(self) -> None:
        """Closes the CSV file (idempotent)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> "TrialWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------- reading


def _read_index(root: pathlib.Path) -> dict:
    index_path = root / INDEX_FILE
    if not root.is_dir():
        raise DatasetFormatError(f"{root} is not a directory; a dataset is a directory with {INDEX_FILE}")
    if not index_path.is_file():
        raise _error(index_path, "missing; a dataset directory needs this index file")
    try:
        with open(index_path, encoding="utf-8") as fh:
            index = json.load(fh)
    except json.JSONDecodeError as err:
        raise _error(index_path, f"is not valid JSON ({err.msg})", line=err.lineno) from None
    if not isinstance(index, dict):
        raise _error(index_path, "must hold a JSON object")
    if index.get("format", FORMAT_NAME) != FORMAT_NAME:
        raise _error(index_path, f"format is {index.get('format')!r}, expected {FORMAT_NAME!r}", field="format")
    version = index.get("version", FORMAT_VERSION)
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise _error(index_path, f"version {version!r} is not supported (this reader knows {FORMAT_VERSION})",
                     field="version")
    for key in ("state_names", "input_names", "sample_time", "trials"):
        if key not in index:
            raise _error(index_path, "required key is missing", field=key)
    state_names = _check_names(index["state_names"], "state_names", index_path)
    input_names = _check_names(index["input_names"], "input_names", index_path)
    if set(state_names) & set(input_names):
        raise _error(index_path, f"names used as both state and input: {sorted(set(state_names) & set(input_names))}")
    st = index["sample_time"]
    if isinstance(st, bool) or not isinstance(st, (int, float)) or not st > 0 or not math.isfinite(st):
        raise _error(index_path, f"must be a positive number of seconds; got {st!r}", field="sample_time")
    for key in ("units", "metadata"):
        if not isinstance(index.setdefault(key, {}), dict):
            raise _error(index_path, "must be a JSON object", field=key)
    if not isinstance(index["trials"], list):
        raise _error(index_path, "must be a list of {name, file, metadata}", field="trials")
    names = set()
    for i, entry in enumerate(index["trials"]):
        if not isinstance(entry, dict) or "name" not in entry:
            raise _error(index_path, f"trial entry {i} must be an object with a 'name'", field="trials")
        name = _check_trial_name(entry["name"], index_path)
        if name in names:
            raise _error(index_path, f"two trials are called {name!r}", field="trials")
        names.add(name)
        entry.setdefault("file", f"{name}.csv")
        if not isinstance(entry["file"], str) or pathlib.Path(entry["file"]).name != entry["file"]:
            raise _error(index_path, f"trial {name!r}: file must be a plain file name in the dataset "
                                     f"directory; got {entry['file']!r}", field="file")
        if not isinstance(entry.setdefault("metadata", {}), dict):
            raise _error(index_path, f"trial {name!r}: metadata must be a JSON object", field="metadata")
    return index


def _read_trial_csv(path: pathlib.Path, state_names, input_names):
    expected = [TIME_COLUMN, *state_names, *input_names]
    if not path.is_file():
        raise _error(path, f"listed in {INDEX_FILE} but missing")
    with open(path, encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise _error(path, "is empty; expected a header " + ",".join(expected), line=1) from None
        missing = [c for c in expected if c not in header]
        if missing:
            raise _error(path, f"header lacks column(s) {missing} named in {INDEX_FILE}", line=1, field=missing[0])
        extra = [c for c in header if c not in expected]
        if extra:
            raise _error(path, f"header has column(s) {extra} not named in {INDEX_FILE}", line=1, field=extra[0])
        if len(set(header)) != len(header):
            dup = sorted({c for c in header if header.count(c) > 1})
            raise _error(path, f"header repeats column(s) {dup}", line=1, field=dup[0])
        order = [header.index(c) for c in expected]  # columns are matched by name
        rows = []
        for line_no, cells in enumerate(reader, start=2):
            if not cells or (len(cells) == 1 and not cells[0].strip()):
                continue  # blank line (e.g. a trailing newline)
            if len(cells) != len(header):
                raise _error(path, f"row has {len(cells)} cells, header has {len(header)}", line=line_no)
            rows.append([_parse_cell(cells[j], file=path, line=line_no, field=header[j]) for j in order])
    if not rows:
        raise _error(path, "has a header but no data rows", line=2)
    data = np.asarray(rows, dtype=float)
    t = data[:, 0]
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise _error(path, "time may not be missing or infinite", line=int(bad[0]) + 2, field=TIME_COLUMN)
    steps = np.flatnonzero(np.diff(t) <= 0)
    if steps.size:
        k = int(steps[0]) + 1
        raise _error(path, f"time {t[k]!r} does not increase (previous {t[k - 1]!r})", line=k + 2, field=TIME_COLUMN)
    n = len(state_names)
    return t, data[:, 1:1 + n], data[:, 1 + n:]


def read_dataset(path: str | os.PathLike) -> Dataset:
    """Reads and validates a dataset directory.

    Args:
      path: the directory holding ``dataset.json``.

    Returns:
      :class:`Dataset` with trials in the order ``dataset.json`` lists them; arrays are
      float64, NaN where a sample is missing.

    Raises:
      DatasetFormatError: naming file, line and field of the first defect found.

    Not jittable: reads files.
    """
    root = pathlib.Path(path)
    index = _read_index(root)
    state_names = tuple(index["state_names"])
    input_names = tuple(index["input_names"])
    trials = []
    for entry in index["trials"]:
        t, X, U = _read_trial_csv(root / entry["file"], state_names, input_names)
        trials.append(Trial(entry["name"], t, X, U, dict(entry["metadata"])))
    return Dataset(trials, state_names, input_names, float(index["sample_time"]), dict(index["units"]),
                   dict(index["metadata"]))


RUN_FILE = "run.json"   # written by ``koopjax run`` beside each run's dataset: how the run ended


def _named(skipped) -> tuple:
    """``[(name, reason)]`` -> ``("name (reason)", ...)``."""
    return tuple(f"{name} ({why})" for name, why in skipped)


class MergedRuns(NamedTuple):
    """What :func:`read_runs` read: which datasets were merged, which folders were not, which
    trials did not end normally.

    Attributes:
      path: the directory read.
      runs: names of the sub-directories merged, in order; ``()`` when ``path`` is one dataset.
      skipped: ``(name, reason)`` of each sub-directory that was not merged (no ``dataset.json``,
        or one listing no trial).
      faults: trial name -> how its run says it ended, for every trial whose run's
        ``run.json`` records a fault or an interrupt (see :func:`run_faults`); the same text is
        in the trial's metadata under ``"fault"``.
      trials: number of trials merged.
      pairs: sample pairs ``(x_k, u_k) -> x_{k+1}`` over every trial merged (rows - 1 each,
        before any filter; pairs with missing samples included).
    """

    path: pathlib.Path
    runs: tuple
    skipped: tuple
    faults: dict
    trials: int
    pairs: int

    @property
    def skipped_named(self) -> tuple:
        """Each skipped sub-directory as ``"name (reason)"``, the form the notes print."""
        return _named(self.skipped)

    @property
    def interrupted(self) -> tuple:
        """Trials whose run was stopped by SIGINT or SIGTERM (their fault starts with ``interrupted``)."""
        return tuple(n for n, f in self.faults.items() if f.startswith("interrupted"))

    @property
    def faulted(self) -> tuple:
        """Trials whose run ended on any other fault or exception."""
        return tuple(n for n, f in self.faults.items() if not f.startswith("interrupted"))


def _run_ending(info: dict) -> str | None:
    """How a run ended by its ``run.json``'s ``exit_code`` / ``ended_by``; None when normally or unknown."""
    if info.get("status") == "running":
        return "run left no end record (killed outright, or still running)"
    if "exit_code" not in info and "ended_by" not in info:
        return None   # an older log, or a run still being written: nothing says it did not finish
    ended_by, code = info.get("ended_by"), info.get("exit_code")
    if ended_by:
        return f"interrupted ({ended_by})" if ended_by == "KeyboardInterrupt" else f"run ended by {ended_by}"
    if code in (0, None):
        return None
    return "interrupted (exit code 130)" if code == 130 else f"run ended with exit code {code}"


def run_faults(run_dir: str | os.PathLike, trial_names: Sequence[str]) -> dict:
    """Which of a run's trials did not end normally, from the ``run.json`` beside its dataset.

    ``koopjax run`` writes ``run.json`` when a run starts, after each trial and when it ends,
    with ``trials`` (per trial: ``rows`` and, for the trial a fault or an interrupt stopped,
    ``fault``), ``status`` (``"running"`` until the end record, then ``"ended"``),
    ``exit_code`` (0, 1 after a fault, 130 after SIGINT/SIGTERM) and ``ended_by`` (the
    exception on its way out, else null). A trial is reported when its entry has a ``fault``,
    or when the run did not end normally (a ``"running"`` status included: killed outright)
    and it has no entry (the run stopped before its outcome was recorded). Without
    ``run.json``, or without its status and end fields (a log older than them), every trial
    counts as complete.

    Args:
      run_dir: the run's dataset directory.
      trial_names: the trials its ``dataset.json`` lists.

    Returns:
      trial name -> fault text (``"interrupted (SIGINT) at step 7"``, ``"ValueError at step 3:
      ..."``), for the trials that did not end normally only.

    Raises:
      DatasetFormatError: ``run.json`` is not a JSON object, or its ``trials`` not a list
        of objects.
    """
    path = pathlib.Path(run_dir) / RUN_FILE
    if not path.is_file():
        return {}
    try:
        with open(path, encoding="utf-8") as fh:
            info = json.load(fh)
    except json.JSONDecodeError as err:
        raise _error(path, f"is not valid JSON ({err.msg}); move it away to read the run as complete",
                     line=err.lineno) from None
    if not isinstance(info, dict):
        raise _error(path, "must hold a JSON object")
    outcomes = info.get("trials", [])
    if not isinstance(outcomes, list) or not all(isinstance(o, dict) for o in outcomes):
        raise _error(path, "must be a list of per-trial objects", field="trials")
    recorded = {o.get("trial"): o for o in outcomes}
    ending = _run_ending(info)
    faults = {}
    for name in trial_names:
        entry = recorded.get(name)
        if entry is not None and entry.get("fault"):
            faults[name] = str(entry["fault"])
        elif entry is None and ending is not None:
            faults[name] = f"{ending} before the trial's outcome was recorded"
    return faults


def _with_faults(ds: Dataset, faults: dict, prefix: str = "") -> Dataset:
    trials = [tr._replace(name=prefix + tr.name,
                          metadata=dict(tr.metadata, fault=faults[tr.name]) if tr.name in faults else tr.metadata)
              for tr in ds.trials]
    return ds._replace(trials=trials)


def _pairs(ds: Dataset) -> int:
    return sum(max(tr.num_samples - 1, 0) for tr in ds.trials)


def read_runs(path: str | os.PathLike, *, where: str = "read_runs") -> tuple[Dataset, MergedRuns]:
    """The dataset at ``path``, or every dataset in its sub-directories merged, and what was merged.

    ``koopjax run`` writes one dataset per run (``<out_dir>/run_<stamp>/``), so a folder of
    runs is read as one dataset whose trials are named ``<run>/<trial>``. Sub-directories
    without a ``dataset.json`` (a run that logged no sample) or whose ``dataset.json`` lists
    no trial are skipped and named in :attr:`MergedRuns.skipped`; hidden ones (``.name``)
    are ignored. A trial whose run's ``run.json`` records a fault or an interrupt
    (:func:`run_faults`) is kept, with the fault in its metadata under ``"fault"`` and in
    :attr:`MergedRuns.faults`: what to do with it is the caller's choice.

    Args:
      path: a dataset directory, or a directory of dataset directories.
      where: the caller's name, for the messages.

    Returns:
      ``(dataset, merged)``: the :class:`Dataset` (units and dataset-wide metadata of the first
      run) and a :class:`MergedRuns`.

    Raises:
      DataError: no dataset there, or datasets with different columns or sample times.
      DatasetFormatError: a defective dataset (file, line and field) or ``run.json``.

    Not jittable: reads files.
    """
    root = pathlib.Path(path)
    if (root / INDEX_FILE).exists():
        ds = read_dataset(root)
        faults = run_faults(root, [tr.name for tr in ds.trials])
        return _with_faults(ds, faults), MergedRuns(root, (), (), faults, len(ds.trials), _pairs(ds))
    subdirs = sorted(d for d in root.iterdir() if d.is_dir() and not d.name.startswith(".")) if root.is_dir() else []
    parts, sets, skipped = [], [], []
    for d in subdirs:
        if not (d / INDEX_FILE).exists():
            logged = " (run.json there: the run logged no sample)" if (d / RUN_FILE).is_file() else ""
            skipped.append((d.name, f"no {INDEX_FILE}{logged}"))
            continue
        ds = read_dataset(d)
        if not ds.trials:
            skipped.append((d.name, "no trials"))
            continue
        parts.append(d)
        sets.append(ds)
    if not parts:
        shown = "; skipped: " + ", ".join(_named(skipped)) if skipped else ""
        raise DataError(f"{where}: no logged dataset at {root} (no {INDEX_FILE} there or in its "
                        f"sub-directories){shown}")
    first = sets[0]
    for d, ds in zip(parts, sets):
        if (ds.state_names, ds.input_names) != (first.state_names, first.input_names) or \
                not np.isclose(ds.sample_time, first.sample_time):
            raise DataError(f"{where}: {d} has other columns or another sample time than {parts[0]}")
    trials, faults = [], {}
    for d, ds in zip(parts, sets):
        own = run_faults(d, [tr.name for tr in ds.trials])
        trials += _with_faults(ds, own, f"{d.name}/").trials
        faults.update({f"{d.name}/{name}": text for name, text in own.items()})
    merged = Dataset(trials, first.state_names, first.input_names, first.sample_time, first.units, first.metadata)
    return merged, MergedRuns(root, tuple(d.name for d in parts), tuple(skipped), faults, len(trials),
                              _pairs(merged))


def read_datasets(path: str | os.PathLike, *, where: str = "read_datasets") -> Dataset:
    """The dataset at ``path``, or every dataset in its sub-directories merged.

    ``koopjax run`` writes one dataset per run (``<out_dir>/run_<stamp>/``), so a folder of
    runs is read as one dataset whose trials are named ``<run>/<trial>``; :func:`read_runs`
    also says what was merged and skipped, and :func:`write_datasets` writes such a dataset
    back as a folder of runs.

    Args:
      path: a dataset directory, or a directory of dataset directories.
      where: the caller's name, for the messages.

    Raises:
      DataError: no dataset there, or datasets with different columns or sample times.
      DatasetFormatError: a defective dataset (file, line and field) or ``run.json``.

    Warns:
      DataNote: once per read that skipped a sub-directory of a folder of runs, or kept
        trials whose run ended on a fault or an interrupt (each named, with the reason).
    """
    dataset, merged = read_runs(path, where=where)
    parts = []
    if merged.skipped:
        parts.append("skipped " + listed(merged.skipped_named))
    if merged.faults:
        parts.append("kept, though their run did not end normally (metadata 'fault'): "
                     + listed(f"{n} ({f})" for n, f in merged.faults.items()))
    if parts:
        warnings.warn(f"{where}: {merged.path}: {merged.trials} trial(s) read; " + "; ".join(parts),
                      DataNote, stacklevel=2)
    return dataset


def write_datasets(path: str | os.PathLike, dataset: Dataset, *, overwrite: bool = False) -> pathlib.Path:
    """Writes ``dataset`` so that :func:`read_datasets` reads it back with the same trial names.

    Trials named ``<run>/<trial>`` (a folder of runs merged by :func:`read_datasets`) are
    written as one dataset per run, ``path/<run>/``, each with the column description and
    dataset-wide metadata of ``dataset``; a dataset whose names hold no ``/`` is written as
    one dataset at ``path`` (:func:`write_dataset`).

    Args:
      path: directory to create (parents included).
      dataset: the trials and their column description.
      overwrite: allow writing over datasets already there (files of other runs are kept).

    Returns:
      The directory written.

    Raises:
      DatasetFormatError: a trial name with more than one ``/``, names with and without one
        mixed, bad names or shapes, or an existing dataset without ``overwrite``.

    Not jittable: writes files.
    """
    root = pathlib.Path(path)
    names = [tr.name for tr in dataset.trials]
    nested = [n for n in names if isinstance(n, str) and "/" in n]
    if not nested:
        return write_dataset(root, dataset, overwrite=overwrite)
    flat = [n for n in names if n not in nested]
    if flat:
        raise _error(root, f"trials {flat[:3]} have no run prefix while {nested[:3]} do: a dataset is written either "
                           "as one dataset or as a folder of runs (<run>/<trial>)", field="name")
    deep = [n for n in nested if n.count("/") > 1]
    if deep:
        raise _error(root, f"trial name {deep[0]!r}: a folder of runs holds one level, <run>/<trial>", field="name")
    runs: dict = {}
    for tr in dataset.trials:   # every name checked before anything is written
        run, name = tr.name.split("/")
        if not _SAFE_NAME.match(run):
            raise _error(root, f"trial {tr.name!r}: run name {run!r} must start with a letter or digit and use "
                               "only letters, digits, '_', '.', '-'", field="name")
        _check_trial_name(name, root / run / INDEX_FILE)
        runs.setdefault(run, []).append(tr._replace(name=name))
    taken = [p for p in [root / INDEX_FILE] + [root / run / INDEX_FILE for run in runs] if p.exists()]
    if taken and not overwrite:
        raise DatasetFormatError(f"{taken[0]} already exists; pass overwrite=True or choose another directory")
    if (root / INDEX_FILE).exists():
        (root / INDEX_FILE).unlink()   # else read_datasets would read the old single dataset, not the runs
    for run, trials in runs.items():
        write_dataset(root / run, dataset._replace(trials=trials), overwrite=overwrite)
    return root


def validate_dataset(path: str | os.PathLike) -> DatasetSummary:
    """Checks a dataset directory completely; raises on the first defect.

    Returns:
      :class:`DatasetSummary` (trial count, rows and missing state cells per trial).

    Raises:
      DatasetFormatError: naming file, line and field.

    Not jittable: reads files.
    """
    ds = read_dataset(path)
    return DatasetSummary(pathlib.Path(path), len(ds.trials),
                          {tr.name: tr.num_samples for tr in ds.trials},
                          {tr.name: int(np.isnan(tr.X).sum()) for tr in ds.trials})
