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
    with pytest.raises(DatasetFormatError, match=r"input column/field 'duty' not found.*'pwm'"):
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
