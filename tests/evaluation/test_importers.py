"""Import round trips for CSV, NPZ and MAT files, and the import CLI."""

import numpy as np
import pytest
import scipy.io

from koopjax.cli.main import main
from koopjax.data.dataset import read_dataset, write_dataset
from koopjax.errors import DatasetFormatError
from koopjax.evaluation.importers import import_files, import_trial


@pytest.fixture
def arrays(rng):
    T = 12
    t = 0.5 * np.arange(T) + 3.0
    X = rng.normal(0, 30, (T, 9))
    X[4, 3:6] = np.nan
    U = rng.uniform(0.2, 0.35, (T, 2))
    U[-1] = np.nan
    return t, X, U


def _check(ds, t, X, U, states, inputs):
    assert ds.state_names == tuple(states) and ds.input_names == tuple(inputs)
    tr = ds.trials[0]
    np.testing.assert_array_equal(tr.t, t)
    np.testing.assert_array_equal(tr.X, X)  # exact: repr round-trips floats; NaN stays NaN
    np.testing.assert_array_equal(tr.U, U)
    assert ds.sample_time == pytest.approx(0.5)


def test_csv_round_trip(tmp_path, arrays):
    t, X, U = arrays
    path = tmp_path / "rig.csv"
    cols = ["time"] + [f"s{i}" for i in range(9)] + ["pwm_a", "pwm_b", "ignored"]
    with open(path, "w") as fh:
        fh.write(",".join(cols) + "\n")
        for k in range(len(t)):
            cells = ([repr(float(t[k]))] + ["" if np.isnan(v) else repr(float(v)) for v in X[k]]
                     + [repr(float(v)) for v in U[k]] + ["label"])
            fh.write(",".join(cells) + "\n")
    names = [f"{a}{i}" for i in (1, 2, 3) for a in "xyz"]
    ds = import_files([path], time="time", states=[f"s{i}" for i in range(9)], inputs=["pwm_a", "pwm_b"],
                      state_names=names, input_names=["u1", "u2"])
    root = write_dataset(tmp_path / "ds", ds)
    _check(read_dataset(root), t, X, U, names, ["u1", "u2"])


def test_npz_round_trip_with_matrix_fields(tmp_path, arrays):
    t, X, U = arrays
    path = tmp_path / "run.npz"
    np.savez(path, t=t, tips=X, duty1=U[:, 0], duty2=U[:, 1])
    ds = import_files([path], time="t", states=["tips"], inputs=["duty1", "duty2"])
    assert ds.state_names == tuple(f"tips_{j}" for j in range(1, 10))
    _check(read_dataset(write_dataset(tmp_path / "ds", ds)), t, X, U, ds.state_names, ["duty1", "duty2"])


def test_mat_round_trip_row_vectors(tmp_path, arrays):
    t, X, U = arrays
    path = tmp_path / "run.mat"
    scipy.io.savemat(path, {"time": t[None, :], "tips": X, "pwm": U})  # MATLAB-style row vector time
    names = [f"{a}{i}" for i in (1, 2, 3) for a in "xyz"]
    ds = import_files([path], time="time", states=["tips"], inputs=["pwm"], state_names=names,
                      input_names=["u1", "u2"])
    _check(read_dataset(write_dataset(tmp_path / "ds", ds)), t, X, U, names, ["u1", "u2"])


def test_missing_field_names_the_culprit(tmp_path, arrays):
    t, X, U = arrays
    path = tmp_path / "run.npz"
    np.savez(path, t=t, tips=X, pwm=U)
    with pytest.raises(DatasetFormatError, match=r"input field 'duty' not found.*'pwm'"):
        import_trial(path, time="t", states=["tips"], inputs=["duty"])
    with pytest.raises(DatasetFormatError, match="suffix"):
        import_trial(tmp_path / "run.xlsx", time="t", states=["tips"], inputs=["pwm"])
    np.savez(path, t=t[::-1], tips=X, pwm=U)
    with pytest.raises(DatasetFormatError, match="strictly increasing"):
        import_trial(path, time="t", states=["tips"], inputs=["pwm"])


def test_import_cli(tmp_path, arrays, capsys):
    t, X, U = arrays
    files = []
    for i in range(2):
        p = tmp_path / f"trial{i}.npz"
        np.savez(p, t=t, tips=X + i, pwm=U)
        files.append(str(p))
    out = tmp_path / "ds"
    rc = main(["import", *files, "--out", str(out), "--time", "t", "--states", "tips", "--inputs", "pwm",
               "--state-names", ",".join(f"{a}{i}" for i in (1, 2, 3) for a in "xyz"), "--input-names", "u1,u2"])
    assert rc == 0 and "dataset written to" in capsys.readouterr().out
    ds = read_dataset(out)
    assert [tr.name for tr in ds.trials] == ["trial0", "trial1"]
    np.testing.assert_array_equal(ds.trials[1].X, X + 1)
    rc = main(["import", files[0], "--out", str(tmp_path / "x"), "--time", "t", "--states", "nope", "--inputs", "pwm"])
    assert rc == 1 and "'nope' not found" in capsys.readouterr().err


# ----------------------------------------------------------------------------- several trials per file


def _trials(rng, n=3, lengths=(9, 12, 7)):
    """``n`` trials with time ``t``, 2-column states ``y`` and 1-column inputs ``u``."""
    out = []
    for i in range(n):
        T = lengths[i % len(lengths)]
        t = 0.25 * np.arange(T) + i
        y = rng.normal(0, 5, (T, 2))
        u = rng.uniform(-1, 1, (T, 1))
        out.append({"t": t, "y": y, "u": u})
    return out


def _check_trials(ds, trials, names=("y_1", "y_2"), inputs=("u",)):
    assert ds.state_names == tuple(names) and ds.input_names == tuple(inputs)
    assert len(ds.trials) == len(trials)
    for tr, ref in zip(ds.trials, trials):
        np.testing.assert_array_equal(tr.t, ref["t"])
        np.testing.assert_array_equal(tr.X, ref["y"])
        np.testing.assert_array_equal(tr.U, ref["u"])


def _struct_array(trials):
    arr = np.empty((1, len(trials)), dtype=[("t", "O"), ("y", "O"), ("u", "O")])
    for i, tr in enumerate(trials):
        arr[0, i] = (tr["t"][None, :], tr["y"], tr["u"])  # MATLAB habit: time as a row vector
    return arr


def _cell_array(trials):
    cell = np.empty((1, len(trials)), dtype=object)
    for i, tr in enumerate(trials):
        cell[0, i] = {"t": tr["t"], "y": tr["y"], "u": tr["u"]}
    return cell


def test_mat_v5_struct_array_and_cell_array_round_trip(tmp_path, rng):
    train, val = _trials(rng, 3), _trials(rng, 2, lengths=(6,))
    path = tmp_path / "logs.mat"
    scipy.io.savemat(path, {"train": _struct_array(train), "val": _cell_array(val),
                            "data": {"train": _struct_array(train), "note": "nested"}})
    for where, ref in (("train", train), ("val", val), ("data.train", train)):
        ds = import_files([path], trials=where, time="t", states=["y"], inputs=["u"])
        _check_trials(read_dataset(write_dataset(tmp_path / where, ds)), ref)
    assert [tr.name for tr in ds.trials] == ["data.train_01", "data.train_02", "data.train_03"]


def _write_mat73(path, variables):
    """A MATLAB v7.3 file written with h5py in MATLAB's layout: a 512-byte header block,
    column-major arrays, structs as groups, struct and cell arrays as object references
    into ``#refs#``, ``MATLAB_class`` attributes."""
    import h5py

    with h5py.File(path, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        counter = iter(range(10 ** 6))

        def put(parent, name, value):
            if isinstance(value, dict):
                g = parent.create_group(name)
                g.attrs["MATLAB_class"] = np.bytes_("struct")
                for k, v in value.items():
                    put(g, k, v)
                return g
            if isinstance(value, tuple) and value[0] in ("struct_array", "cell"):
                kind, elements = value
                if kind == "cell":
                    ds = parent.create_dataset(name, (len(elements), 1), dtype=h5py.ref_dtype)
                    for i, el in enumerate(elements):
                        ds[i, 0] = put(refs, f"r{next(counter)}", el).ref
                    ds.attrs["MATLAB_class"] = np.bytes_("cell")
                    return ds
                g = parent.create_group(name)
                g.attrs["MATLAB_class"] = np.bytes_("struct")
                for field in elements[0]:
                    ds = g.create_dataset(field, (len(elements), 1), dtype=h5py.ref_dtype)
                    for i, el in enumerate(elements):
                        ds[i, 0] = put(refs, f"r{next(counter)}", el[field]).ref
                return g
            a = np.atleast_2d(np.asarray(value, float))
            if a.shape[0] != 1 and np.asarray(value).ndim == 1:
                a = a.T
            ds = parent.create_dataset(name, data=a.T)  # MATLAB writes column-major
            ds.attrs["MATLAB_class"] = np.bytes_("double")
            return ds

        for k, v in variables.items():
            put(f, k, v)
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, written for a test".ljust(116) + bytes(8) + b"\x00\x02IM")


def test_mat_v73_struct_array_and_cell_array_round_trip(tmp_path, rng):
    pytest.importorskip("h5py")
    train, val = _trials(rng, 3), _trials(rng, 2)
    path = tmp_path / "logs73.mat"
    _write_mat73(path, {"train": ("struct_array", train), "val": ("cell", val),
                        "data": {"train": ("struct_array", train)}, "t": train[0]["t"], "y": train[0]["y"],
                        "u": train[0]["u"]})
    with pytest.raises(NotImplementedError):  # really a v7.3 file: SciPy refuses it
        scipy.io.loadmat(path)
    for where, ref in (("train", train), ("val", val), ("data.train", train)):
        ds = import_files([path], trials=where, time="t", states=["y"], inputs=["u"])
        _check_trials(read_dataset(write_dataset(tmp_path / where, ds)), ref)
    ds = import_files([path], time="t", states=["y"], inputs=["u"])  # top-level variables: one trial
    _check_trials(ds, train[:1])


def test_npz_per_trial_keys_round_trip(tmp_path, rng):
    trials = _trials(rng, 11)
    path = tmp_path / "logs.npz"
    np.savez(path, **{f"train/{i}/{k}": v for i, tr in enumerate(trials) for k, v in tr.items()}, other=np.ones(3))
    ds = import_files([path], trials="train", time="t", states=["y"], inputs=["u"])
    _check_trials(ds, trials)  # numeric trial ids sort as numbers: 0, 1, ..., 10
    assert ds.trials[10].name == "train_10"
    with pytest.raises(DatasetFormatError, match=r"no trials under 'val'.*train"):
        import_files([path], trials="val", time="t", states=["y"], inputs=["u"])


def _table_rows(trials, ids):
    rows = []
    for run, tr in zip(ids, trials):
        for k in range(tr["t"].shape[0]):
            rows.append((run, float(tr["t"][k]), *map(float, tr["y"][k]), float(tr["u"][k, 0])))
    return rows


def test_csv_with_a_trial_column_round_trip(tmp_path, rng):
    trials = _trials(rng, 3)
    trials[1]["y"][2, 0] = np.nan
    path = tmp_path / "runs.csv"
    with open(path, "w") as fh:
        fh.write("run,t,y1,y2,u\n")
        for run, t, y1, y2, u in _table_rows(trials, ["b", "a", "c"]):
            fh.write(f"{run},{t!r},{'' if np.isnan(y1) else repr(y1)},{y2!r},{u!r}\n")
    ds = import_files([path], trial_column="run", time="t", states=["y1", "y2"], inputs=["u"])
    _check_trials(read_dataset(write_dataset(tmp_path / "ds", ds)), trials, names=("y1", "y2"))
    assert [tr.name for tr in ds.trials] == ["runs_b", "runs_a", "runs_c"]  # order of first appearance
    with pytest.raises(DatasetFormatError, match=r"trial column 'trial' not found.*'run'"):
        import_files([path], trial_column="trial", time="t", states=["y1"], inputs=["u"])


def test_parquet_with_a_trial_column_round_trip(tmp_path, rng):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    trials = _trials(rng, 3)
    rows = _table_rows(trials, [7, 3, 5])
    cols = list(zip(*rows))
    y1 = [None if i == 4 else v for i, v in enumerate(cols[2])]  # a null: a missing sample
    trials[0]["y"][4, 0] = np.nan
    table = pa.table({"run": pa.array(cols[0], pa.int64()), "t": cols[1], "y1": pa.array(y1, pa.float64()),
                      "y2": cols[3], "u": pa.array(cols[4], pa.float32()), "label": ["x"] * len(rows)})
    path = tmp_path / "runs.parquet"
    pq.write_table(table, path)
    ds = import_files([path], trial_column="run", time="t", states=["y1", "y2"], inputs=["u"])
    ref = [dict(tr, u=tr["u"].astype(np.float32).astype(float)) for tr in trials]
    _check_trials(read_dataset(write_dataset(tmp_path / "ds", ds)), ref, names=("y1", "y2"))
    assert [tr.name for tr in ds.trials] == ["runs_7", "runs_3", "runs_5"]
    with pytest.raises(DatasetFormatError, match=r"state field 'label' is not numeric"):
        import_files([path], trial_column="run", time="t", states=["label"], inputs=["u"])


def _write_bag(path, t_ns, force, disp, cmd_ns, cmd):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    F64, Arr = store.types["std_msgs/msg/Float64"], store.types["std_msgs/msg/Float64MultiArray"]
    Layout = store.types["std_msgs/msg/MultiArrayLayout"]
    with Writer(path, version=8) as w:
        cf = w.add_connection("/force", F64.__msgtype__, typestore=store)
        cd = w.add_connection("/disp", F64.__msgtype__, typestore=store)
        cc = w.add_connection("/cmd", Arr.__msgtype__, typestore=store)
        events = [(s, 0, i) for i, s in enumerate(t_ns)] + [(s, 1, i) for i, s in enumerate(cmd_ns)]
        for stamp, kind, i in sorted(events):
            if kind == 0:
                w.write(cf, int(stamp), store.serialize_cdr(F64(data=float(force[i])), F64.__msgtype__))
                w.write(cd, int(stamp), store.serialize_cdr(F64(data=float(disp[i])), F64.__msgtype__))
            else:
                msg = Arr(layout=Layout(dim=[], data_offset=0), data=np.asarray(cmd[i], np.float64))
                w.write(cc, int(stamp), store.serialize_cdr(msg, Arr.__msgtype__))


def test_rosbag2_topics_round_trip_with_a_zero_order_hold(tmp_path, rng):
    pytest.importorskip("rosbags")
    T = 10
    t_ns = 1_700_000_000_000_000_000 + np.arange(T) * 50_000_000  # 20 Hz
    force, disp = rng.normal(0, 1, T), rng.normal(0, 1, T)
    cmd_ns = np.sort(np.concatenate([t_ns[2:] - 10_000_000, t_ns[4:6] + 20_000_000]))  # none before sample 2
    cmd = rng.uniform(0, 1, (cmd_ns.size, 2))
    bag = tmp_path / "run_01"
    _write_bag(bag, t_ns, force, disp, cmd_ns, cmd)
    ds = import_files([bag], time="/force", states=["/force:data", "/disp:data"], inputs=["/cmd:data"],
                      state_names=["force", "disp"], input_names=["u1", "u2"])
    tr = read_dataset(write_dataset(tmp_path / "ds", ds)).trials[0]
    np.testing.assert_allclose(tr.t, (t_ns - t_ns[0]) / 1e9, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tr.X, np.stack([force, disp], axis=1))
    expected = np.full((T, 2), np.nan)
    for k in range(T):  # the last command at or before each sample, by a plain loop
        before = [j for j in range(cmd_ns.size) if cmd_ns[j] <= t_ns[k]]
        if before:
            expected[k] = cmd[before[-1]]
    np.testing.assert_array_equal(tr.U, expected)
    assert tr.name == "run_01"
    with pytest.raises(DatasetFormatError, match=r"topic '/nope' not found.*'/cmd'"):
        import_files([bag], time="/force", states=["/nope:data"], inputs=["/cmd:data"])
    with pytest.raises(DatasetFormatError, match=r"topic '/disp'.*no field 'value'"):
        import_files([bag], time="/force", states=["/disp:value"], inputs=["/cmd:data"])


def test_missing_field_in_one_element_names_file_element_and_field(tmp_path, rng):
    trials = _trials(rng, 3)
    path = tmp_path / "logs.mat"
    bad = _cell_array(trials)
    bad[0, 2] = {"t": trials[2]["t"], "y": trials[2]["y"]}  # element 3 lacks u
    scipy.io.savemat(path, {"train": bad})
    with pytest.raises(DatasetFormatError, match=r"logs.mat, trials 'train', element 3: input field 'u' not found"):
        import_files([path], trials="train", time="t", states=["y"], inputs=["u"])
    with pytest.raises(DatasetFormatError, match=r"no field 'test' in the file"):
        import_files([path], trials="test", time="t", states=["y"], inputs=["u"])


@pytest.mark.parametrize("fmt", ["mat", "npz", "mat73"])
def test_ragged_trial_is_an_error_naming_the_trial(tmp_path, rng, fmt):
    trials = _trials(rng, 3)
    trials[1]["u"] = trials[1]["u"][:-2]  # trial 2: two input samples short
    if fmt == "mat":
        path = tmp_path / "r.mat"
        scipy.io.savemat(path, {"train": _cell_array(trials)})
        where = r"trials 'train', element 2"
    elif fmt == "mat73":
        pytest.importorskip("h5py")
        path = tmp_path / "r73.mat"
        _write_mat73(path, {"train": ("struct_array", trials)})
        where = r"trials 'train', element 2"
    else:
        path = tmp_path / "r.npz"
        np.savez(path, **{f"train/{i}/{k}": v for i, tr in enumerate(trials) for k, v in tr.items()})
        where = r"trials 'train', trial '1'"
    with pytest.raises(DatasetFormatError, match=where + r": input field 'u' has 10 samples.*time field has 12"):
        import_files([path], trials="train", time="t", states=["y"], inputs=["u"])


def test_trials_with_different_columns_are_an_error(tmp_path, rng):
    trials = _trials(rng, 2)
    trials[1]["y"] = np.concatenate([trials[1]["y"], trials[1]["y"][:, :1]], axis=1)
    path = tmp_path / "c.npz"
    np.savez(path, **{f"train/{i}/{k}": v for i, tr in enumerate(trials) for k, v in tr.items()})
    with pytest.raises(DatasetFormatError, match=r"trial '1': columns .*y_3.* differ from the first trial"):
        import_files([path], trials="train", time="t", states=["y"], inputs=["u"])


def test_import_cli_trials_trial_column_periodic_and_units(tmp_path, rng, capsys):
    trials = _trials(rng, 3)
    mat = tmp_path / "logs.mat"
    scipy.io.savemat(mat, {"train": _struct_array(trials)})
    out = tmp_path / "ds"
    rc = main(["import", str(mat), "--trials", "train", "--time", "t", "--states", "y", "--inputs", "u",
               "--state-names", "pos,theta", "--periodic", "theta", "--units", "pos=m,theta=rad,u=V",
               "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    ds = read_dataset(out)
    assert len(ds.trials) == 3 and ds.metadata["periodic_states"] == ["theta"]
    assert ds.units["theta"] == "rad" and ds.units["u"] == "V"
    rc = main(["import", str(mat), "--trials", "train", "--time", "t", "--states", "y", "--inputs", "u",
               "--periodic", "phi", "--out", str(tmp_path / "bad")])
    assert rc == 1 and "periodic states ['phi'] are not state columns" in capsys.readouterr().err


def test_sample_time_of_quantised_stamps_with_a_dropped_sample():
    from koopjax.evaluation.importers import regular_step

    rng = np.random.default_rng(4)
    t = np.round((np.arange(500) / 128.0 + rng.uniform(0, 1e-4)) * 1e3) / 1e3   # 128 Hz stamped in whole ms
    t = np.delete(t, 250)                                                       # one dropped sample
    steps = np.diff(t)
    assert set(np.round(steps[steps < 0.01] * 1e3)) == {7.0, 8.0} and steps.max() >= 0.015
    assert np.median(steps) == pytest.approx(0.008)          # the median alone says 125 Hz
    assert regular_step(steps) == pytest.approx(1 / 128, rel=2e-3)
    assert regular_step(np.r_[steps, np.nan]) == regular_step(steps)
    assert np.isnan(regular_step([]))


def test_import_refuses_an_existing_dataset_before_reading_and_names_the_flag(tmp_path, arrays, capsys):
    t, X, U = arrays
    p = tmp_path / "trial.npz"
    np.savez(p, t=t, tips=X, pwm=U)
    args = ["import", str(p), "--out", str(tmp_path / "ds"), "--time", "t", "--states", "tips", "--inputs", "pwm"]
    assert main(args) == 0
    before = (tmp_path / "ds" / "dataset.json").read_text()
    p.unlink()                       # the refusal comes before any file is read
    assert main(args) == 1
    assert "pass --overwrite" in capsys.readouterr().err
    assert (tmp_path / "ds" / "dataset.json").read_text() == before


def test_rounded_repeated_stamps_are_refused_with_the_fix_and_retime_rebuilds_them(tmp_path, rng, capsys):
    """A 128 Hz log stamped to 5 significant digits (as the FASTER log is): past 100 s the stamps
    step 0.01 s or repeat. The import names the sample, counts the repeats and names --retime;
    --retime rebuilds t0 + k * dt with dt = span / steps (the log's own rate, 7.8125 ms here)."""
    n, dt = 1500, 1 / 128
    t = 95.0 + dt * np.arange(n)
    stamps = np.array([float(f"{v:.5g}") for v in t])
    X, u = rng.normal(size=(n, 2)), rng.normal(size=n)
    path = tmp_path / "log.csv"
    np.savetxt(path, np.column_stack([stamps, X, u]), delimiter=",", header="t,y,d,u", comments="", fmt="%.10g")
    first_repeat = int(np.flatnonzero(np.diff(stamps) == 0)[0]) + 1
    with pytest.raises(DatasetFormatError, match=rf"sample {first_repeat} \(0-based, data row {first_repeat + 1}\) "
                                                 r"goes from 100\.0\d to 100\.0\d \(\d+ repeated time stamps.*--retime"):
        import_files([path], time="t", states=["y", "d"], inputs=["u"])
    ds = import_files([path], time="t", states=["y", "d"], inputs=["u"], retime=True)
    assert ds.sample_time == pytest.approx(dt, abs=5e-3 / (n - 1))       # the end stamps' rounding over the steps
    # within the stamps' rounding (5 ms), twice: once at each end of the span that sets dt
    np.testing.assert_allclose(ds.trials[0].t, t, atol=1e-2)
    assert ds.trials[0].metadata["retimed_max_shift_s"] <= 1e-2
    np.testing.assert_allclose(ds.trials[0].X, X, rtol=1e-9)          # the samples themselves untouched
    rc = main(["import", str(path), "--out", str(tmp_path / "ds"), "--time", "t", "--states", "y,d", "--inputs", "u",
               "--retime", "--sample-time", str(dt)])
    out = capsys.readouterr().out
    assert rc == 0 and "time rebuilt from the sample index" in out and "7.812 ms" in out
    assert read_dataset(tmp_path / "ds").trials[0].t[-1] == pytest.approx(t[-1])


def test_a_column_given_as_state_and_input_is_refused_by_name(tmp_path):
    path = tmp_path / "log.csv"
    np.savetxt(path, np.column_stack([np.arange(5) * 0.1, np.ones((5, 2))]), delimiter=",", header="t,a,b",
               comments="")
    with pytest.raises(DatasetFormatError, match=r"column\(s\) \['a'\] are given as both states and inputs"):
        import_files([path], time="t", states=["a"], inputs=["a", "b"])


def test_import_counts_missing_input_cells(tmp_path, capsys):
    path = tmp_path / "log.csv"
    rows = np.column_stack([np.arange(6) * 0.1, np.arange(6.0), np.arange(6.0)])
    rows[2, 2] = np.nan
    np.savetxt(path, rows, delimiter=",", header="t,x,u", comments="")
    assert main(["import", str(path), "--out", str(tmp_path / "ds"), "--time", "t", "--states", "x",
                 "--inputs", "u"]) == 0
    assert "0 missing state cells, 1 missing input cells" in capsys.readouterr().out
