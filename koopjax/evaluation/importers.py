"""Import recorded data as it comes from other rigs -> a dataset (``DESIGN.md`` §5).

The caller names the time field, the state fields and the input fields as they appear in the
source, and, for files that hold several trials, where the trials are. Forms read:

* **CSV** (a header row of column names) and **Parquet** (``koopjax[io]``: pyarrow): one
  trial per file, or several with ``trial_column`` (``--trial-column run``): rows with equal
  values of that column form one trial, in the order of their first row.
* **NPZ** (``numpy.savez``): top-level arrays (one trial), or with ``trials="train"`` one
  trial per key prefix ``train/<trial>/`` (``np.savez(f, **{"train/0/t": t0, "train/0/y":
  y0, "train/1/t": ...})``).
* **MATLAB** ``.mat``, v5/v7 (SciPy) and v7.3 (HDF5; ``koopjax[io]``: h5py): top-level
  variables (one trial), or with ``trials="train"`` (dotted into structs:
  ``"data.train"``) a struct array (``train(1..13).t``) or a cell array of structs
  (``train{1..13}.t``), each element a trial.
* **ROS 2 bags** (``rosbag2`` directories, SQLite or MCAP; ``koopjax[io]``: rosbags), one
  trial per bag: ``time`` names the topic whose message times are the samples, and each
  state/input is ``TOPIC:FIELD`` (``/force:data``, ``/pose:position.x``; a sequence field
  such as ``/cmd:data`` of a ``Float64MultiArray`` gives one column per element). Each other
  topic is sampled with a zero-order hold (its last message at or before the sample; NaN
  before its first). Times are the bag's receive stamps, in seconds from the first sample.

A field may hold one column (``(samples,)``) or several (``(samples, k)``, named
``<name>_1 .. <name>_k`` unless ``state_names``/``input_names`` are given); MATLAB row
vectors and ``(k, samples)`` matrices are turned the right way. Missing samples may be NaN
(or empty CSV cells, Parquet nulls). Row ``k``'s input acts from ``t_k`` to ``t_{k+1}``.
States that are angles can be marked ``periodic`` (``--periodic theta``); the mark is kept
in the dataset's metadata as ``periodic_states`` and the generic evaluation gives them the
ACD's ``[1, sin θ] ⊗ [1, cos θ]`` sub-dictionary.

Every error is a :class:`~koopjax.errors.DatasetFormatError` naming the file, the trial
(element or id) and the field, and saying what was expected.

Not jittable: reads and writes files.
"""

from __future__ import annotations

import csv
import math
import pathlib
import re
from typing import Iterator, Mapping, Sequence

import numpy as np

from koopjax.data.dataset import Dataset, Trial, default_units
from koopjax.errors import DatasetFormatError

FORMATS = ("csv", "npz", "mat", "parquet", "rosbag2")
_SUFFIXES = {"csv": "csv", "npz": "npz", "mat": "mat", "parquet": "parquet", "pq": "parquet",
             "db3": "rosbag2", "mcap": "rosbag2"}
PERIODIC_KEY = "periodic_states"  # dataset metadata: names of the states that are angles (radians)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", str(name))


def detect_format(path) -> str:
    """The format of ``path`` from its suffix, or ``"rosbag2"`` for a bag directory.

    Raises:
      DatasetFormatError: an unknown suffix.
    """
    p = pathlib.Path(path)
    if p.is_dir() and (p / "metadata.yaml").is_file():
        return "rosbag2"
    suffix = p.suffix.lower().lstrip(".")
    if suffix not in _SUFFIXES:
        raise DatasetFormatError(f"file {path}: cannot tell the format from the suffix {suffix!r}; use .csv, "
                                 ".npz, .mat, .parquet or a rosbag2 directory (or pass fmt=)")
    return _SUFFIXES[suffix]


def _need(module: str, fmt: str, path):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise DatasetFormatError(f"file {path}: reading {fmt} needs the {module.split('.')[0]!r} package; "
                                 "install koopjax[io]") from None


# ----------------------------------------------------------------------------- tables (CSV, Parquet)


class _CsvColumns(dict):
    """Column name -> text cells of some rows; a column is parsed to floats only when asked for,
    so unrelated columns (labels, comments) never stop an import."""

    def __init__(self, path, cells: dict, lines: list):
        super().__init__(cells)
        self.path, self.lines = path, lines

    def __getitem__(self, name):
        out = []
        for line, c in zip(self.lines, dict.__getitem__(self, name)):
            c = c.strip()
            try:
                out.append(math.nan if c.lower() in ("", "nan") else float(c))
            except ValueError:
                raise DatasetFormatError(f"file {self.path}, line {line}, field {name!r}: {c!r} is not a number "
                                         "(write nan or leave it empty for a missing sample)") from None
        return np.asarray(out, float)

    def rows(self, index: Sequence[int]) -> "_CsvColumns":
        return _CsvColumns(self.path, {k: [v[i] for i in index] for k, v in dict.items(self)},
                           [self.lines[i] for i in index])

    def labels(self, name: str) -> list:
        return [c.strip() for c in dict.__getitem__(self, name)]


def _read_csv(path: pathlib.Path) -> _CsvColumns:
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DatasetFormatError(f"file {path}: empty; expected a header row of column names") from None
        cols, lines = {h: [] for h in header}, []
        for line, cells in enumerate(reader, start=2):
            if not cells or all(not c.strip() for c in cells):
                continue
            if len(cells) != len(header):
                raise DatasetFormatError(f"file {path}, line {line}: {len(cells)} cells, header has {len(header)}")
            for h, c in zip(header, cells):
                cols[h].append(c)
            lines.append(line)
    return _CsvColumns(path, cols, lines)


class _ArrayColumns(dict):
    """Column name -> array of some rows (Parquet): the same interface as :class:`_CsvColumns`."""

    def rows(self, index: Sequence[int]) -> "_ArrayColumns":
        index = np.asarray(index, int)
        return _ArrayColumns({k: v[index] for k, v in self.items()})

    def labels(self, name: str) -> list:
        def text(v):
            if isinstance(v, (float, np.floating)) and math.isfinite(v) and float(v).is_integer():
                return str(int(v))  # integer ids read as floats name trials 7, not 7.0
            return "" if v is None else str(v)

        return [text(v) for v in dict.__getitem__(self, name)]


def _read_parquet(path: pathlib.Path) -> _ArrayColumns:
    pq = _need("pyarrow.parquet", "Parquet", path)
    try:
        table = pq.read_table(path)
    except Exception as err:
        raise DatasetFormatError(f"file {path}: not a readable Parquet file ({err})") from err
    pa = _need("pyarrow", "Parquet", path)
    import pyarrow.compute as pc

    cols = {}
    for name in table.column_names:
        col = table.column(name)
        if pa.types.is_integer(col.type) or pa.types.is_floating(col.type) or pa.types.is_boolean(col.type):
            cols[name] = np.asarray(pc.fill_null(col.cast(pa.float64()), math.nan).to_numpy())
        else:  # ids, labels: kept as objects; asked for as numbers, they error with the field named
            cols[name] = np.asarray(col.to_pylist(), object)
    return _ArrayColumns(cols)


def _table_trials(path, table, trial_column: str | None, fmt: str) -> Iterator[tuple[str, str, Mapping]]:
    """(name, where, fields) per trial of a table."""
    stem = _safe(pathlib.Path(path).stem)
    if trial_column is None:
        yield stem, f"file {path}", table
        return
    if trial_column not in table:
        raise DatasetFormatError(f"file {path}: trial column {trial_column!r} not found; the {fmt} file has "
                                 f"columns {sorted(table)}")
    groups: dict = {}
    for i, label in enumerate(table.labels(trial_column)):
        if label in ("", "None", "nan"):
            raise DatasetFormatError(f"file {path}, row {i + 1}, field {trial_column!r}: empty trial id; "
                                     "every row needs the id of its trial")
        groups.setdefault(label, []).append(i)
    for label, index in groups.items():
        yield f"{stem}_{_safe(label)}", f"file {path}, {trial_column} {label!r}", table.rows(index)


# ----------------------------------------------------------------------------- NPZ and MATLAB


def _read_npz(path: pathlib.Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}
    except Exception as err:  # a corrupt archive: say which file
        raise DatasetFormatError(f"file {path}: not a readable .npz archive ({err})") from err


def _npz_trials(path, data: dict, trials: str) -> Iterator[tuple[str, str, Mapping]]:
    prefix = trials.strip("/") + "/"
    groups: dict = {}
    for key, value in data.items():
        if key.startswith(prefix) and "/" in key[len(prefix):]:
            trial, field = key[len(prefix):].split("/", 1)
            groups.setdefault(trial, {})[field] = value
    if not groups:
        tops = sorted({k.split("/", 1)[0] for k in data if "/" in k})
        raise DatasetFormatError(f"file {path}: no trials under {trials!r}: expected keys "
                                 f"'{prefix}<trial>/<field>'; the archive's groups are {tops or 'none'} "
                                 f"(keys {sorted(data)[:12]})")
    order = sorted(groups, key=lambda s: (0, int(s), "") if s.isdigit() else (1, 0, s))
    for trial in order:
        yield f"{_safe(trials)}_{_safe(trial)}", f"file {path}, trials {trials!r}, trial {trial!r}", groups[trial]


def _is_hdf5(path: pathlib.Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(520)
    return head[512:520] == b"\x89HDF\r\n\x1a\n" or head[:8] == b"\x89HDF\r\n\x1a\n"


def _read_mat(path: pathlib.Path) -> dict:
    """Variables of a ``.mat`` file: structs as dicts, struct and cell arrays as lists."""
    if _is_hdf5(path):
        return _read_mat73(path)
    import scipy.io

    try:
        data = scipy.io.loadmat(path, simplify_cells=True)
    except NotImplementedError:  # a v7.3 file whose header the sniff missed
        return _read_mat73(path)
    except Exception as err:
        raise DatasetFormatError(f"file {path}: not a readable .mat file ({err})") from err
    return {k: v for k, v in data.items() if not k.startswith("__")}


def _read_mat73(path: pathlib.Path) -> dict:
    """A MATLAB v7.3 (HDF5) file as Python values, MATLAB's layout undone.

    Arrays are stored column-major (transposed here back to MATLAB's shape, singleton
    dimensions squeezed as SciPy's ``simplify_cells`` does); a struct is a group; a struct
    array's fields and a cell array are datasets of object references (into ``#refs#``).
    """
    h5py = _need("h5py", "MATLAB v7.3 (HDF5)", path)

    def cls(obj) -> str:
        c = obj.attrs.get("MATLAB_class", b"")
        return c.decode() if isinstance(c, bytes) else str(c)

    def value(obj, f):
        if isinstance(obj, h5py.Group):
            fields = {k: obj[k] for k in obj.keys()}
            refs = [k for k, v in fields.items() if isinstance(v, h5py.Dataset) and v.dtype == h5py.ref_dtype
                    and cls(v) != "cell"]
            if refs and len(refs) == len(fields):  # a struct array: element i's field k is refs[k][i]
                n = fields[refs[0]].size
                return [{k: value(f[fields[k][()].T.reshape(-1)[i]], f) for k in refs} for i in range(n)]
            return {k: value(v, f) for k, v in fields.items()}
        if obj.dtype == h5py.ref_dtype:  # a cell array, column-major
            return [value(f[r], f) for r in obj[()].T.reshape(-1)]
        if "MATLAB_empty" in obj.attrs and obj.attrs["MATLAB_empty"]:
            return np.zeros((0,))
        a = np.asarray(obj[()]).T
        if cls(obj) == "char":
            return "".join(chr(c) for c in a.reshape(-1))
        return np.squeeze(a) if a.ndim == 2 and 1 in a.shape else a

    try:
        with h5py.File(path, "r") as f:
            return {k: value(f[k], f) for k in f.keys() if not k.startswith("#")}
    except DatasetFormatError:
        raise
    except Exception as err:
        raise DatasetFormatError(f"file {path}: not a readable MATLAB v7.3 (HDF5) file ({err!r})") from err


def _mat_trials(path, data: dict, trials: str) -> Iterator[tuple[str, str, Mapping]]:
    node, walked = data, []
    for part in trials.split("."):
        if not isinstance(node, Mapping) or part not in node:
            have = sorted(node) if isinstance(node, Mapping) else f"a {type(node).__name__}"
            raise DatasetFormatError(f"file {path}: trials {trials!r}: no field {part!r} in "
                                     f"{'.'.join(walked) or 'the file'} (it has {have})")
        node, walked = node[part], walked + [part]
    if isinstance(node, Mapping):
        elements = [node]
    elif isinstance(node, (list, tuple)) or (isinstance(node, np.ndarray) and node.dtype == object):
        elements = list(np.asarray(node, dtype=object).reshape(-1)) if isinstance(node, np.ndarray) else list(node)
    else:
        raise DatasetFormatError(f"file {path}: trials {trials!r} is a numeric array of shape "
                                 f"{np.shape(node)}; expected a struct array or a cell array of structs "
                                 "(each element a trial with fields such as t, y, u)")
    for i, el in enumerate(elements, start=1):
        if not isinstance(el, Mapping):
            raise DatasetFormatError(f"file {path}, trials {trials!r}, element {i}: a {type(el).__name__}, "
                                     "expected a struct with the trial's fields")
        yield f"{_safe(trials)}_{i:02d}", f"file {path}, trials {trials!r}, element {i}", el


# ----------------------------------------------------------------------------- ROS 2 bags


def _split_topic(spec: str, path) -> tuple[str, str]:
    if ":" not in spec:
        raise DatasetFormatError(f"bag {path}: field {spec!r} must be TOPIC:FIELD (e.g. /force:data)")
    topic, field = spec.split(":", 1)
    return topic, field


def _message_value(msg, field: str, where: str):
    v = msg
    for part in field.split("."):
        if not hasattr(v, part):
            have = [k for k in getattr(type(v), "__dataclass_fields__", {})] or dir(v)
            raise DatasetFormatError(f"{where}: message has no field {part!r} (its fields: {have})")
        v = getattr(v, part)
    a = np.asarray(v, float).reshape(-1)
    return a


def _read_rosbag(path: pathlib.Path, time: str, fields: Sequence[str]) -> dict:
    """Samples of a rosbag2 at the message times of topic ``time``; ``fields`` held to them."""
    highlevel = _need("rosbags.highlevel", "ROS 2 bags", path)
    typesys = _need("rosbags.typesys", "ROS 2 bags", path)
    wanted: dict = {}
    for spec in fields:
        topic, field = _split_topic(spec, path)
        wanted.setdefault(topic, []).append((spec, field))
    try:
        reader = highlevel.AnyReader([pathlib.Path(path)],
                                     default_typestore=typesys.get_typestore(typesys.Stores.ROS2_HUMBLE))
    except Exception as err:
        raise DatasetFormatError(f"bag {path}: not a readable rosbag2 ({err})") from err
    with reader:
        topics = {c.topic for c in reader.connections}
        for topic in [time, *wanted]:
            if topic not in topics:
                raise DatasetFormatError(f"bag {path}: topic {topic!r} not found; the bag has {sorted(topics)}")
        stamps = {topic: [] for topic in {time, *wanted}}
        values = {spec: [] for specs in wanted.values() for spec, _ in specs}
        conns = [c for c in reader.connections if c.topic in stamps]
        for conn, stamp, raw in reader.messages(connections=conns):
            stamps[conn.topic].append(stamp)
            if conn.topic in wanted:
                msg = reader.deserialize(raw, conn.msgtype)
                for spec, field in wanted[conn.topic]:
                    values[spec].append(_message_value(msg, field, f"bag {path}, topic {conn.topic!r} "
                                                       f"({conn.msgtype}), field {field!r}"))
    t_ns = np.asarray(stamps[time], np.int64)
    if t_ns.size == 0:
        raise DatasetFormatError(f"bag {path}: topic {time!r} has no messages; expected one per sample")
    out = {time: (t_ns - t_ns[0]) / 1e9}
    for topic, specs in wanted.items():
        s = np.asarray(stamps[topic], np.int64)
        idx = np.searchsorted(s, t_ns, side="right") - 1  # last message at or before each sample
        for spec, _ in specs:
            widths = {v.size for v in values[spec]}
            if len(widths) > 1:
                raise DatasetFormatError(f"bag {path}, topic {topic!r}, field {spec!r}: messages carry "
                                         f"{sorted(widths)} values; expected the same number in every message")
            V = np.stack(values[spec]) if values[spec] else np.zeros((0, 1))
            col = np.full((t_ns.size, V.shape[1]), np.nan)
            col[idx >= 0] = V[idx[idx >= 0]]
            out[spec] = col
    return out


# ----------------------------------------------------------------------------- one trial's fields


def _columns(fields: Mapping, names: Sequence[str], rename: Sequence[str] | None, what: str, where,
             rows: int) -> tuple[list[str], np.ndarray]:
    cols, out_names = [], []
    for name in names:
        if name not in fields:
            raise DatasetFormatError(f"{where}: {what} field {name!r} not found; there are {sorted(fields)}")
        try:
            a = np.asarray(fields[name], float)
        except (TypeError, ValueError):
            raise DatasetFormatError(f"{where}: {what} field {name!r} is not numeric "
                                     f"(a {type(fields[name]).__name__}); expected an array of samples") from None
        if a.ndim == 0:
            a = a.reshape(1)
        if a.ndim == 2 and 1 in a.shape and a.shape[0] != rows:
            a = a.reshape(-1)  # MATLAB row vectors (1, T)
        if a.ndim == 2 and a.shape[0] != rows and a.shape[1] == rows:
            a = a.T  # (k, T) as MATLAB users often store channels
        if a.ndim not in (1, 2):
            raise DatasetFormatError(f"{where}: {what} field {name!r} has shape {a.shape}; expected "
                                     "(samples,) or (samples, k)")
        if a.shape[0] != rows:
            raise DatasetFormatError(f"{where}: {what} field {name!r} has {a.shape[0]} samples (shape {a.shape}), "
                                     f"the time field has {rows}; expected one row per sample (ragged trial)")
        if a.ndim == 1:
            cols.append(a[:, None])
            out_names.append(name)
        else:
            cols.append(a)
            out_names += [name] if a.shape[1] == 1 else [f"{name}_{j + 1}" for j in range(a.shape[1])]
    M = np.concatenate(cols, axis=1) if cols else np.zeros((rows, 0))
    if rename is not None:
        if len(rename) != M.shape[1]:
            raise DatasetFormatError(f"{where}: {len(rename)} {what} names given for {M.shape[1]} {what} "
                                     f"columns ({out_names})")
        out_names = list(rename)
    return [_safe(n) for n in out_names], M


def trial_from_fields(fields: Mapping, where: str, name: str, *, time: str, states: Sequence[str],
                      inputs: Sequence[str], state_names=None, input_names=None,
                      metadata: dict | None = None, retime: bool = False) -> tuple[Trial, tuple, tuple]:
    """One :class:`Trial` from a mapping of field name -> samples.

    Args:
      fields: the trial's fields (arrays, or anything ``numpy.asarray`` turns into one).
      where: how errors name the trial (``"file a.mat, trials 'train', element 3"``).
      name: the trial's name in the dataset.
      time, states, inputs, state_names, input_names, metadata: see :func:`import_files`.
      retime: the time field need only start finite (:func:`import_files` rebuilds it).

    Returns:
      ``(trial, state_names, input_names)``.

    Raises:
      DatasetFormatError: a missing or non-numeric field, fields of different lengths (a
      ragged trial), a time that is not finite and increasing.
    """
    if time not in fields:
        raise DatasetFormatError(f"{where}: time field {time!r} not found; there are {sorted(fields)}")
    try:
        t = np.asarray(fields[time], float).reshape(-1)
    except (TypeError, ValueError):
        raise DatasetFormatError(f"{where}: time field {time!r} is not numeric; expected seconds") from None
    s_names, X = _columns(fields, states, state_names, "state", where, t.shape[0])
    u_names, U = _columns(fields, inputs, input_names, "input", where, t.shape[0])
    if t.shape[0] < 2:
        raise DatasetFormatError(f"{where}: time field {time!r} has {t.shape[0]} sample(s); expected at least 2")
    if retime:
        if not np.isfinite(t[0]):
            raise DatasetFormatError(f"{where}: time field {time!r} starts with {float(t[0])}; retime needs a "
                                     "finite first time stamp")
    elif not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        bad = int(np.argmax(~np.isfinite(t[1:]) | (np.diff(t) <= 0))) + 1
        repeats = int(np.sum(np.diff(t) == 0))
        hint = (f" ({repeats} repeated time stamps in all: a clock rounded to too few digits)" if repeats > 1 else "")
        raise DatasetFormatError(f"{where}: time field {time!r} must be finite and strictly increasing; sample "
                                 f"{bad} (0-based, data row {bad + 1}) goes from {float(t[bad - 1]):.10g} to "
                                 f"{float(t[bad]):.10g}{hint}. If the log was sampled at a fixed rate, rebuild "
                                 "its time from the sample index: --retime (koopjax import), retime=True (import_files)")
    meta = {"source": where}
    meta.update(metadata or {})
    return Trial(_safe(name), t, X, U, meta), tuple(s_names), tuple(u_names)


def _trials_of(path: pathlib.Path, fmt: str, *, time: str, states, inputs, trials: str | None,
               trial_column: str | None) -> Iterator[tuple[str, str, Mapping]]:
    if fmt == "rosbag2":
        if trials or trial_column:
            raise DatasetFormatError(f"bag {path}: one bag is one trial; trials/trial_column do not apply")
        yield _safe(path.stem if path.is_dir() else path.parent.name), f"bag {path}", \
            _read_rosbag(path if path.is_dir() else path.parent, time, [*states, *inputs])
        return
    if not path.is_file():
        raise DatasetFormatError(f"file {path} does not exist")
    if fmt in ("csv", "parquet"):
        if trials:
            raise DatasetFormatError(f"file {path}: a {fmt} table has no trial groups; use trial_column "
                                     "(--trial-column) to split it")
        table = _read_csv(path) if fmt == "csv" else _read_parquet(path)
        yield from _table_trials(path, table, trial_column, fmt)
        return
    if trial_column:
        raise DatasetFormatError(f"file {path}: trial_column applies to CSV and Parquet; for {fmt} use trials")
    data = _read_npz(path) if fmt == "npz" else _read_mat(path)
    if not trials:
        yield _safe(path.stem), f"file {path}", data
    elif fmt == "npz":
        yield from _npz_trials(path, data, trials)
    else:
        yield from _mat_trials(path, data, trials)


def import_trials(path, *, time: str, states: Sequence[str], inputs: Sequence[str],
                  state_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None,
                  trials: str | None = None, trial_column: str | None = None, fmt: str | None = None,
                  metadata: dict | None = None, retime: bool = False) -> tuple[list[Trial], tuple, tuple]:
    """Reads every trial of one file (or bag).

    Args:
      path: a ``.csv``, ``.parquet``, ``.npz`` or ``.mat`` file, or a rosbag2 directory.
      time: the time field (seconds; for a bag, the topic whose messages are the samples).
      states, inputs: state and input fields, in the order wanted (``TOPIC:FIELD`` in a bag).
      state_names, input_names: names to give the columns in the dataset (default: as found).
      trials: where several trials are (``"train"``, ``"data.train"``): an NPZ key prefix, a
        MATLAB struct array or cell array of structs; None: the file is one trial.
      trial_column: the trial-id column of a CSV or Parquet table.
      fmt: force a format (:data:`FORMATS`) instead of the suffix.
      metadata: per-trial metadata (``source`` defaults to where the trial came from).
      retime: skip the increasing-time check (:func:`import_files` rebuilds the time).

    Returns:
      ``(trials, state_names, input_names)``.

    Raises:
      DatasetFormatError: see :func:`trial_from_fields`; trials whose columns differ.
    """
    path = pathlib.Path(path)
    fmt = fmt or detect_format(path)
    if fmt not in FORMATS:
        raise DatasetFormatError(f"unknown format {fmt!r}; choose from {FORMATS}")
    out, names = [], None
    for name, where, fields in _trials_of(path, fmt, time=time, states=states, inputs=inputs, trials=trials,
                                          trial_column=trial_column):
        trial, s, u = trial_from_fields(fields, where, name, time=time, states=states, inputs=inputs,
                                        state_names=state_names, input_names=input_names, metadata=metadata,
                                        retime=retime)
        if names is None:
            names = (s, u)
        elif (s, u) != names:
            raise DatasetFormatError(f"{where}: columns {list(s + u)} differ from the first trial's "
                                     f"{list(names[0] + names[1])}; expected every trial to have the same fields")
        out.append(trial)
    if not out:
        raise DatasetFormatError(f"file {path}: no trials found")
    return out, names[0], names[1]


def import_trial(path, *, time: str, states: Sequence[str], inputs: Sequence[str],
                 state_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None,
                 name: str | None = None, fmt: str | None = None, metadata: dict | None = None):
    """Reads a file that holds one trial as a :class:`~koopjax.data.dataset.Trial`.

    Returns:
      ``(trial, state_names, input_names)``.

    Raises:
      DatasetFormatError: see :func:`import_trials`.
    """
    trials, s, u = import_trials(path, time=time, states=states, inputs=inputs, state_names=state_names,
                                 input_names=input_names, fmt=fmt, metadata=metadata)
    trial = trials[0]
    if name is not None:
        trial = trial._replace(name=_safe(name))
    return trial, s, u


def regular_step(steps) -> float:
    """The sample time of logged time steps: their mean within 25 % of their median.

    The median alone ignores dropped samples and gaps, but on timestamps rounded to a clock
    tick it returns one tick count (a 128 Hz log stamped in whole milliseconds steps 7 or 8 ms;
    the median says 8). Averaging the steps near the median keeps both properties.

    Args:
      steps: ``(K,)`` time differences, seconds.

    Returns:
      The sample time in seconds (NaN when there are no finite steps).
    """
    steps = np.asarray(steps, float)
    steps = steps[np.isfinite(steps)]
    if steps.size == 0:
        return float("nan")
    mid = np.median(steps)
    near = steps[np.abs(steps - mid) <= 0.25 * abs(mid)]
    return float(np.mean(near)) if near.size else float(mid)


def import_files(paths: Sequence, *, time: str, states: Sequence[str], inputs: Sequence[str],
                 state_names=None, input_names=None, sample_time: float | None = None, fmt: str | None = None,
                 units: dict | None = None, metadata: dict | None = None, trials: str | None = None,
                 trial_column: str | None = None, periodic: Sequence[str] = (), retime: bool = False) -> Dataset:
    """Reads files (each one or several trials, see :func:`import_trials`) into one dataset.

    Args:
      paths: files or bag directories.
      time, states, inputs, state_names, input_names, trials, trial_column, fmt: see
        :func:`import_trials`.
      sample_time: seconds (default: :func:`regular_step` of every trial's time steps).
      units: column -> unit, laid over the default (s, mm, duty fraction: the gripper's).
      metadata: dataset-wide metadata.
      periodic: names (dataset names) of the states that are angles in radians, stored as
        ``metadata["periodic_states"]``.
      retime: rebuild every trial's time as ``t_0 + k · sample_time`` (a log sampled at a fixed
        rate whose stamps are rounded, repeated or jittery); without ``sample_time`` it is the
        trials' time span over their steps. The stamps' largest deviation from the rebuilt
        time is stored per trial as ``metadata["retimed_max_shift_s"]``.

    Raises:
      DatasetFormatError: see :func:`import_trials`; files whose columns differ; unknown
      periodic or unit names.
    """
    if not paths:
        raise DatasetFormatError("no input files given")
    both = sorted(set(states) & set(inputs))
    if both:
        raise DatasetFormatError(f"column(s) {both} are given as both states and inputs; a column is one or the "
                                 "other (--states, --inputs)")
    all_trials, names = [], None
    for p in paths:
        found, s, u = import_trials(p, time=time, states=states, inputs=inputs, state_names=state_names,
                                    input_names=input_names, fmt=fmt, trials=trials, trial_column=trial_column,
                                    retime=retime)
        if names is None:
            names = (s, u)
        elif (s, u) != names:
            raise DatasetFormatError(f"file {p}: columns {list(s + u)} differ from the first file's "
                                     f"{list(names[0] + names[1])}")
        for trial in found:
            if any(tr.name == trial.name for tr in all_trials):
                trial = trial._replace(name=f"{trial.name}_{len(all_trials)}")
            all_trials.append(trial)
    if sample_time is None and retime:
        # a fixed-rate log: its span over its steps (exact up to the stamps' rounding over the length)
        spans = [(float(tr.t[-1] - tr.t[0]), len(tr.t) - 1) for tr in all_trials if np.isfinite(tr.t[-1])]
        sample_time = sum(a for a, _ in spans) / max(sum(k for _, k in spans), 1) if spans else float("nan")
    elif sample_time is None:
        sample_time = regular_step(np.concatenate([np.diff(tr.t) for tr in all_trials]))
    if retime:
        if not (np.isfinite(sample_time) and sample_time > 0):
            raise DatasetFormatError(f"retime needs a sample time > 0; got {sample_time} (pass --sample-time)")
        rebuilt = []
        for tr in all_trials:
            t = tr.t[0] + sample_time * np.arange(len(tr.t))
            with np.errstate(invalid="ignore"):
                shift = float(np.nanmax(np.abs(tr.t - t)))
            rebuilt.append(tr._replace(t=t, metadata={**tr.metadata, "retimed_max_shift_s": shift}))
        all_trials = rebuilt
    bad = sorted(set(periodic) - set(names[0]))
    if bad:
        raise DatasetFormatError(f"periodic states {bad} are not state columns (states: {list(names[0])})")
    table_units = default_units(*names)
    unknown = sorted(set(units or {}) - set(table_units))
    if unknown:
        raise DatasetFormatError(f"units given for unknown columns {unknown} (columns: {sorted(table_units)})")
    table_units.update(units or {})
    meta = {"source": "import", "files": [str(p) for p in paths]}
    if periodic:
        meta[PERIODIC_KEY] = list(periodic)
    meta.update(metadata or {})
    return Dataset(all_trials, names[0], names[1], float(sample_time), table_units, meta)
