"""Round trips and defect detection of the logged-dataset format."""

import json
import warnings

import numpy as np
import pytest

from koopjax.data import (Dataset, Trial, TrialWriter, read_dataset, validate_dataset, write_dataset)
from koopjax.errors import DatasetFormatError
from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES


def _trial(name, rows=7, seed=0, u_rows=None):
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(rows)
    X = rng.normal(scale=40.0, size=(rows, 9))
    X[2, 3] = np.nan  # an occluded sample
    U = rng.uniform(0.2, 0.35, size=(rows if u_rows is None else u_rows, 2))
    if u_rows is None:
        U[-1] = np.nan
    return Trial(name, t, X, U, {"object": 1, "plate": "symmetric", "loaded": True, "source": "test"})


def _dataset(trials):
    return Dataset(trials, STATE_NAMES, INPUT_NAMES, 0.5, {}, {"source": "test", "nested": {"a": [1, 2]}})


def _same(a, b):
    return np.array_equal(a, b, equal_nan=True)


def test_round_trip_is_exact(tmp_path):
    ds = _dataset([_trial("a", seed=1), _trial("b", rows=3, seed=2)])
    write_dataset(tmp_path / "d", ds)
    back = read_dataset(tmp_path / "d")
    assert back.state_names == STATE_NAMES and back.input_names == INPUT_NAMES
    assert back.sample_time == 0.5
    assert back.metadata == ds.metadata
    assert back.units["t"] == "s" and back.units["x1"] == "mm"
    assert [t.name for t in back.trials] == ["a", "b"]
    for orig, got in zip(ds.trials, back.trials):
        assert _same(orig.t, got.t) and _same(orig.X, got.X) and _same(orig.U, got.U)
        assert got.metadata == orig.metadata
    assert np.isnan(back.trials[0].X[2, 3])  # missing stays missing


def test_pairs_follow_core_convention(tmp_path):
    tr = _trial("a", rows=5)
    X, U = tr.pairs()
    assert X.shape == (5, 9) and U.shape == (4, 2)
    assert _same(U, tr.U[:4])


def test_core_convention_inputs_are_padded(tmp_path):
    tr = _trial("a", rows=5, u_rows=4)
    write_dataset(tmp_path / "d", _dataset([tr]))
    got = read_dataset(tmp_path / "d").trials[0]
    assert got.U.shape == (5, 2) and np.isnan(got.U[-1]).all() and _same(got.U[:4], tr.U)


def test_refuses_to_overwrite(tmp_path):
    write_dataset(tmp_path, _dataset([_trial("a")]))
    with pytest.raises(DatasetFormatError, match="already exists"):
        write_dataset(tmp_path, _dataset([_trial("a")]))
    write_dataset(tmp_path, _dataset([_trial("a", seed=5)]), overwrite=True)


def test_validator_summary(tmp_path):
    write_dataset(tmp_path, _dataset([_trial("a", rows=7), _trial("b", rows=4)]))
    s = validate_dataset(tmp_path)
    assert s.num_trials == 2 and s.rows == {"a": 7, "b": 4} and s.missing == {"a": 1, "b": 1}


def _write_and_edit(tmp_path, edit):
    write_dataset(tmp_path, _dataset([_trial("a")]))
    path = tmp_path / "a.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")
    return path


@pytest.mark.parametrize("edit, pattern", [
    # missing column
    (lambda L: [",".join(l.split(",")[:-1]) for l in L], r"a\.csv, line 1, field 'u2'.*lacks"),
    # extra column
    (lambda L: [L[0] + ",extra"] + [l + ",1.0" for l in L[1:]], r"line 1, field 'extra'.*not named"),
    # non-numeric cell on data line 4, column x2
    (lambda L: L[:3] + [",".join(c if j != 4 else "abc" for j, c in enumerate(L[3].split(",")))] + L[4:],
     r"a\.csv, line 4, field 'x2'.*'abc' is not a number"),
    # non-increasing time on line 5
    (lambda L: L[:4] + [",".join(["0.5"] + L[4].split(",")[1:])] + L[5:], r"line 5, field 't'.*does not increase"),
    # missing time
    (lambda L: L[:2] + [",".join(["nan"] + L[2].split(",")[1:])] + L[3:], r"line 3, field 't'.*may not be missing"),
    # infinite cell
    (lambda L: L[:2] + [",".join(c if j != 9 else "inf" for j, c in enumerate(L[2].split(",")))] + L[3:],
     r"line 3, field 'z3'.*infinite"),
    # short row
    (lambda L: L[:5] + [",".join(L[5].split(",")[:4])] + L[6:], r"line 6.*4 cells"),
    # header only
    (lambda L: L[:1], r"no data rows"),
])
def test_bad_csv_names_file_line_field(tmp_path, edit, pattern):
    _write_and_edit(tmp_path, edit)
    with pytest.raises(DatasetFormatError, match=pattern):
        read_dataset(tmp_path)


def test_empty_cell_and_nan_spellings_are_missing(tmp_path):
    def edit(L):
        cells = L[3].split(",")
        cells[1], cells[2], cells[3] = "", "NaN", "-nan"
        return L[:3] + [",".join(cells)] + L[4:]
    _write_and_edit(tmp_path, edit)
    X = read_dataset(tmp_path).trials[0].X
    assert np.isnan(X[2, :3]).all()


def test_columns_are_matched_by_name(tmp_path):
    def swap(L):
        out = []
        for l in L:
            c = l.split(",")
            c[1], c[2] = c[2], c[1]
            out.append(",".join(c))
        return out
    tr = _trial("a")
    write_dataset(tmp_path, _dataset([tr]))
    p = tmp_path / "a.csv"
    p.write_text("\n".join(swap(p.read_text().splitlines())) + "\n")
    assert _same(read_dataset(tmp_path).trials[0].X, tr.X)


def _edit_index(tmp_path, fn):
    write_dataset(tmp_path, _dataset([_trial("a")]))
    path = tmp_path / "dataset.json"
    index = json.loads(path.read_text())
    fn(index)
    path.write_text(json.dumps(index))


@pytest.mark.parametrize("fn, pattern", [
    (lambda i: i["state_names"].append("x4"), r"a\.csv, line 1, field 'x4'.*lacks"),
    (lambda i: i.pop("sample_time"), r"dataset\.json, field 'sample_time'.*missing"),
    (lambda i: i.__setitem__("sample_time", -1), r"field 'sample_time'.*positive"),
    (lambda i: i["trials"].append({"name": "ghost"}), r"ghost\.csv: listed in dataset\.json but missing"),
    (lambda i: i["trials"][0].__setitem__("file", "../x.csv"), r"field 'file'"),
    (lambda i: i.__setitem__("input_names", ["u1", "u1"]), r"repeats"),
    (lambda i: i.__setitem__("version", 99), r"version 99"),
])
def test_bad_index_is_named(tmp_path, fn, pattern):
    _edit_index(tmp_path, fn)
    with pytest.raises(DatasetFormatError, match=pattern):
        read_dataset(tmp_path)


def test_broken_json_and_missing_index(tmp_path):
    with pytest.raises(DatasetFormatError, match="dataset.json: missing"):
        read_dataset(tmp_path)
    (tmp_path / "dataset.json").write_text("{not json")
    with pytest.raises(DatasetFormatError, match="line 1.*not valid JSON"):
        read_dataset(tmp_path)


def test_trial_writer_survives_a_crash_and_appends_trials(tmp_path):
    kw = dict(state_names=STATE_NAMES, input_names=INPUT_NAMES, sample_time=0.5)
    ref = _trial("a", rows=6)
    log = TrialWriter(tmp_path, "a", trial_metadata=ref.metadata, dataset_metadata={"source": "rig"}, **kw)
    for k in range(4):
        log.append(ref.t[k], ref.X[k], ref.U[k])
    # Without closing (as after a crash) the rows written so far are a valid trial.
    got = read_dataset(tmp_path).trials[0]
    assert got.num_samples == 4 and _same(got.X, ref.X[:4]) and _same(got.U, ref.U[:4])
    with pytest.raises(DatasetFormatError, match="line 6, field 't'"):
        log.append(ref.t[1], ref.X[4], ref.U[4])
    with pytest.raises(DatasetFormatError, match="state has 3"):
        log.append(9.0, ref.X[4][:3], ref.U[4])
    log.append(ref.t[4], ref.X[4], None)
    log.close()
    log.close()  # idempotent
    with TrialWriter(tmp_path, "b", **kw) as log2:
        log2.append(0.0, ref.X[0], ref.U[0])
    ds = read_dataset(tmp_path)
    assert [t.name for t in ds.trials] == ["a", "b"] and ds.metadata == {"source": "rig"}
    assert ds.trials[0].metadata == ref.metadata and np.isnan(ds.trials[0].U[-1]).all()
    with pytest.raises(DatasetFormatError, match="already listed"):
        TrialWriter(tmp_path, "b", **kw)
    with pytest.raises(DatasetFormatError, match="existing dataset has columns"):
        TrialWriter(tmp_path, "c", state_names=("z1",), input_names=INPUT_NAMES, sample_time=0.5)


def test_bad_trial_names_and_shapes(tmp_path):
    with pytest.raises(DatasetFormatError, match="trial name"):
        write_dataset(tmp_path / "x", _dataset([_trial("../evil")]))
    bad = _trial("a")._replace(X=np.zeros((3, 9)))
    with pytest.raises(DatasetFormatError, match="shapes"):
        write_dataset(tmp_path / "y", _dataset([bad]))


# ----------------------------------------------------------------------------- folders of runs


def _run_json(run_dir, **end):
    """A ``run.json`` as ``koopjax run`` writes it (the end fields only when given)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "run.json").write_text(json.dumps({"plant": "emulated", "overrides": [], "config": {}, **end}))


def test_a_folder_of_runs_is_written_back_as_one_and_read_with_the_same_names(tmp_path):
    """read_datasets names a folder of runs' trials <run>/<trial>; write_datasets writes that
    dataset back as a folder of runs, so that the names survive the round trip."""
    from koopjax.data.dataset import read_datasets, write_datasets

    for k in range(2):
        write_dataset(tmp_path / "runs" / f"run_{k}", _dataset([_trial("trial_00", seed=k),
                                                                _trial("trial_01", seed=9)]))
    merged = read_datasets(tmp_path / "runs")
    names = ["run_0/trial_00", "run_0/trial_01", "run_1/trial_00", "run_1/trial_01"]
    assert [tr.name for tr in merged.trials] == names
    out = write_datasets(tmp_path / "copy", merged._replace(trials=merged.trials[1:]))
    assert sorted(p.name for p in out.iterdir()) == ["run_0", "run_1"] and not (out / "dataset.json").exists()
    back = read_datasets(out)
    assert [tr.name for tr in back.trials] == names[1:]
    for a, b in zip(back.trials, merged.trials[1:]):
        assert _same(a.X, b.X) and _same(a.U, b.U) and a.metadata == b.metadata
    assert back.metadata == merged.metadata and back.units == merged.units
    plain = write_datasets(tmp_path / "plain", read_dataset(tmp_path / "runs" / "run_0"))
    assert (plain / "dataset.json").is_file()       # no run prefix: one ordinary dataset
    with pytest.raises(DatasetFormatError, match="already exists"):
        write_datasets(out, merged)
    with pytest.raises(DatasetFormatError, match="have no run prefix while"):
        write_datasets(tmp_path / "mixed", _dataset([_trial("a/b"), _trial("c")]))
    with pytest.raises(DatasetFormatError, match="holds one level"):
        write_datasets(tmp_path / "deep", _dataset([_trial("a/b/c")]))
    with pytest.raises(DatasetFormatError, match=r"run name '\.\.'"):
        write_datasets(tmp_path / "evil", _dataset([_trial("../evil")]))
    assert not (tmp_path / "evil").exists() and not (tmp_path / "mixed").exists()


def test_a_folder_of_runs_says_what_it_merged_skipped_and_how_each_run_ended(tmp_path):
    """run.json (koopjax run's record of how a run ended) flags the trials a fault or an interrupt
    stopped; folders without a dataset are named, not dropped silently."""
    from koopjax.data.dataset import read_runs

    root = tmp_path / "runs"
    ok = {"trial": "trial_00", "rows": 7, "deadline_misses": 0, "lift": None}
    write_dataset(root / "run_a", _dataset([_trial("trial_00")]))
    _run_json(root / "run_a", trials=[ok], exit_code=0, ended_by=None)
    write_dataset(root / "run_b", _dataset([_trial("trial_00")]))       # Ctrl-C during the trial
    _run_json(root / "run_b", trials=[{"trial": "trial_00", "rows": 7, "fault": "interrupted (SIGINT) at step 6",
                                       "unconfirmed_stops": []}], exit_code=130, ended_by=None)
    write_dataset(root / "run_c", _dataset([_trial("trial_00"), _trial("trial_01")]))   # a fault in the second
    _run_json(root / "run_c", trials=[ok, {"trial": "trial_01", "rows": 4, "fault": "HardwareError at step 3: board 2",
                                           "unconfirmed_stops": []}], exit_code=1, ended_by=None)
    write_dataset(root / "run_d", _dataset([_trial("trial_00")]))
    _run_json(root / "run_d")                    # an older log: no end fields, so complete
    write_dataset(root / "run_e", _dataset([_trial("trial_00")]))       # an exception on its way out
    _run_json(root / "run_e", trials=[], exit_code=None, ended_by="OSError")
    write_dataset(root / "run_f", _dataset([_trial("trial_00")]))       # no run.json at all: complete
    _run_json(root / "run_g", trials=[], exit_code=1, ended_by=None)    # the plant never opened: nothing logged
    (root / "run_h").mkdir()
    write_dataset(root / "run_i", _dataset([]))
    (root / ".cache").mkdir()
    (root / "notes.txt").write_text("not a run")
    ds, merged = read_runs(root)
    assert merged.runs == ("run_a", "run_b", "run_c", "run_d", "run_e", "run_f")
    assert merged.skipped == (("run_g", "no dataset.json (run.json there: the run logged no sample)"),
                              ("run_h", "no dataset.json"), ("run_i", "no trials"))
    assert merged.faults == {"run_b/trial_00": "interrupted (SIGINT) at step 6",
                             "run_c/trial_01": "HardwareError at step 3: board 2",
                             "run_e/trial_00": "run ended by OSError before the trial's outcome was recorded"}
    assert merged.interrupted == ("run_b/trial_00",) and merged.faulted == ("run_c/trial_01", "run_e/trial_00")
    assert merged.trials == len(ds.trials) == 7 and merged.pairs == 7 * 6
    assert ds.trial("run_c/trial_01").metadata["fault"] == "HardwareError at step 3: board 2"
    assert "fault" not in ds.trial("run_c/trial_00").metadata and "fault" not in ds.trial("run_d/trial_00").metadata
    one, alone = read_runs(root / "run_b")         # one run's folder: the same record
    assert alone.runs == () and alone.faults == {"trial_00": "interrupted (SIGINT) at step 6"}
    assert one.trials[0].metadata["fault"] == "interrupted (SIGINT) at step 6"
    from koopjax.data.dataset import read_datasets
    from koopjax.errors import DataNote

    with pytest.warns(DataNote) as notes:        # the evaluate / online path says it too
        assert [tr.name for tr in read_datasets(root, where="koopjax evaluate --data").trials] == \
            [tr.name for tr in ds.trials]
    assert len(notes) == 1
    text = str(notes[0].message)
    assert text.startswith(f"koopjax evaluate --data: {root}: 7 trial(s) read; skipped run_g (no dataset.json (run.json")
    assert "run_h (no dataset.json), run_i (no trials)" in text
    assert "run_c/trial_01 (HardwareError at step 3: board 2)" in text and "run_b/trial_00 (interrupted" in text
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_datasets(root / "run_a")            # nothing left out, nothing flagged: no note
    (root / "run_a" / "run.json").write_text('{"plant": ')
    with pytest.raises(DatasetFormatError, match=r"run_a/run\.json, line 1: is not valid JSON"):
        read_runs(root)


def test_a_run_killed_outright_flags_only_its_unfinished_trial(tmp_path):
    """koopjax run rewrites run.json after each trial with status "running"; a run killed by
    SIGKILL keeps that record, so the trials it recorded stay complete and the rest are flagged."""
    from koopjax.data.dataset import read_runs

    root = tmp_path / "runs"
    write_dataset(root / "run_a", _dataset([_trial("trial_00"), _trial("trial_01")]))
    _run_json(root / "run_a", trials=[{"trial": "trial_00", "rows": 7, "deadline_misses": 0, "lift": None}],
              status="running")
    _, merged = read_runs(root)
    assert merged.faults == {"run_a/trial_01": "run left no end record (killed outright, or still running) "
                                               "before the trial's outcome was recorded"}
    _run_json(root / "run_a", trials=[{"trial": "trial_00", "rows": 7}, {"trial": "trial_01", "rows": 7}],
              status="ended", exit_code=0, ended_by=None)
    assert read_runs(root)[1].faults == {}
