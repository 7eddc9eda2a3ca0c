"""The generic evaluation (``koopjax evaluate --data DIR``, no config) on real and synthetic data.

FASTER (tests/data/faster_slice.csv, a real rig's log) goes through ``koopjax import`` and the
generic config; its online and offline ACD-EDMD and persistence errors are recomputed here
with NumPy in float64 (features built by hand, minimum-norm least squares by SVD). A
synthetic bilinear system lies in the span of the ACD dictionary and must be recovered
exactly; a pendulum does only when its angle is marked periodic.
"""

import json
import math
import pathlib

import numpy as np
import pytest

from koopjax.cli.main import main
from koopjax.config import load_config
from koopjax.data.dataset import Dataset, Trial, default_units, read_dataset, write_dataset
from koopjax.errors import DataError, DatasetFormatError, RankWarning
from koopjax.evaluation.generic import prepare_generic, split_dataset
from koopjax.evaluation.runner import evaluate

FASTER = pathlib.Path(__file__).resolve().parents[1] / "data" / "faster_slice.csv"
# float64 JAX against float64 NumPy on the same minimum-norm problems. The estimators solve
# through the Gram (or kernel) matrix, which squares the condition number; NumPy here uses the
# SVD. The offline fit (299 pairs) is well conditioned; 128 Hz windows of N_T = 10 pairs reach
# cond(Ψ) ≈ 3e6, so cond² · eps ≈ 2e-3 bounds how far the two online answers may drift.
RTOL_OFFLINE = 1e-7
RTOL_ONLINE = 2e-3


# ----------------------------------------------------------------------------- NumPy oracle


def _normalise(V, lo, hi):
    return (V - (lo + hi) / 2) / ((hi - lo) / 2)


def _box(V, margin=0.1):
    lo, hi = np.nanmin(V, axis=0), np.nanmax(V, axis=0)
    span = hi - lo
    return lo - margin * span, hi + margin * span


def _acd1_features(Z, V):
    """``kron([1, v_1], .., [1, v_m]) ⊗ kron([1, z_1], .., [1, z_n])`` (Hermite order 1), by loops."""
    state = [np.ones(Z.shape[0])]
    for j in range(Z.shape[1]):
        state = [s * f for s in state for f in (np.ones(Z.shape[0]), Z[:, j])]
    inputs = [np.ones(Z.shape[0])]
    for j in range(V.shape[1]):
        inputs = [s * f for s in inputs for f in (np.ones(Z.shape[0]), V[:, j])]
    return np.stack([a * b for a in inputs for b in state], axis=1)


def _predict(Psi_fit, Y_fit, Psi_at):
    W = np.linalg.pinv(Psi_fit) @ Y_fit  # minimum-norm least squares by SVD
    return Psi_at @ W


def _oracle(X_train, U_train, X, U, n_ts, box_x, box_u):
    """MSE per state: offline (fit on every training pair) and online (last ``N_T`` pairs)."""
    Zt, Vt = _normalise(X_train, *box_x), _normalise(U_train, *box_u)
    Z, V = _normalise(X, *box_x), _normalise(U, *box_u)
    scale, shift = (box_x[1] - box_x[0]) / 2, (box_x[1] + box_x[0]) / 2
    Pt, P = _acd1_features(Zt[:-1], Vt[:-1]), _acd1_features(Z[:-1], V[:-1])
    T = X.shape[0] - 1
    pred = _predict(Pt, Zt[1:], P) * scale + shift
    out = {"offline": {"acd": np.mean((pred - X[1:]) ** 2, 0), "persistence": np.mean((X[:-1] - X[1:]) ** 2, 0)}}
    for n_t in n_ts:
        err = []
        for t in range(n_t, T):
            x_next = _predict(P[t - n_t:t], Z[t - n_t + 1:t + 1], P[t:t + 1])[0] * scale + shift
            err.append((x_next - X[t + 1]) ** 2)
        out[n_t] = {"acd": np.mean(err, 0), "persistence": np.mean((X[n_t:T] - X[n_t + 1:]) ** 2, 0),
                    "rows": T - n_t}
    return out


def _rows(out_dir, mode, name="generic"):
    rows = json.loads((pathlib.Path(out_dir) / f"{name}_{mode}.json").read_text())["rows"]
    return {(r["method"], r["n_t"]): r for r in rows}


def _mse(row, names):
    return np.array([row["mse_mean"][n][0] for n in names])


# ----------------------------------------------------------------------------- FASTER


def test_faster_imports_and_evaluates_like_numpy(tmp_path, x64, capsys):
    data = tmp_path / "faster"
    assert main(["import", str(FASTER), "--out", str(data), "--time", "t", "--states", "y,d", "--inputs", "u",
                 "--units", "y=1,d=mm,u=V"]) == 0
    ds = read_dataset(data)
    assert len(ds.trials) == 1 and ds.trials[0].X.shape == (400, 2) and ds.units["d"] == "mm"
    assert ds.sample_time == pytest.approx(1 / 128, rel=0.03)
    out = tmp_path / "eval"
    rc = main(["evaluate", "--data", str(data), "--out", str(out), "--quiet", "--config.dtype=float64",
               "--config.methods=acd_edmd,persistence", "--config.n_t=5,10,20"])
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    assert "split in time" in printed.out

    raw = np.genfromtxt(FASTER, delimiter=",", names=True)
    X, U = np.stack([raw["y"], raw["d"]], 1), raw["u"][:, None]
    cut = 300  # round(0.75 * 400): the first 300 rows train, the last 100 are held out
    ref = _oracle(X[:cut], U[:cut], X[cut:], U[cut:], (5, 10, 20), _box(X), _box(U))
    off, on = _rows(out, "offline"), _rows(out, "online")
    np.testing.assert_allclose(_mse(off[("ACD-EDMD", None)], "yd"), ref["offline"]["acd"], rtol=RTOL_OFFLINE)
    np.testing.assert_allclose(_mse(off[("persistence", None)], "yd"), ref["offline"]["persistence"], rtol=1e-12)
    for n_t in (5, 10, 20):
        row = on[("ACD-EDMD", n_t)]
        assert row["rows"] == ref[n_t]["rows"]
        np.testing.assert_allclose(_mse(row, "yd"), ref[n_t]["acd"], rtol=RTOL_ONLINE)
        np.testing.assert_allclose(_mse(on[("persistence", n_t)], "yd"), ref[n_t]["persistence"], rtol=1e-12)
    split = read_dataset(out / "split" / "held_out")
    np.testing.assert_array_equal(split.trials[0].X, X[cut:])


@pytest.mark.slow
def test_faster_full_generic_config(tmp_path, capsys):
    data = tmp_path / "faster"
    assert main(["import", str(FASTER), "--out", str(data), "--time", "t", "--states", "y,d", "--inputs", "u"]) == 0
    out = tmp_path / "eval"
    assert main(["evaluate", "--data", str(data), "--out", str(out), "--quiet"]) == 0, capsys.readouterr().err
    for mode, n_ts in (("offline", (None,)), ("online", (5, 10, 20))):
        rows = _rows(out, mode)
        for method in ("ACD-EDMD", "EDMDc", "SINDy", "LSTM", "persistence"):
            for n_t in n_ts:
                assert np.all(np.isfinite(_mse(rows[(method, n_t)], "yd"))), (mode, method, n_t)


# ----------------------------------------------------------------------------- synthetic systems


def _dataset(trajs, names=("x1", "x2"), periodic=(), dt=0.1):
    trials = []
    for i, (X, U) in enumerate(trajs):
        U_rows = np.concatenate([U, np.full((1, U.shape[1]), np.nan)])
        trials.append(Trial(f"run{i}", dt * np.arange(X.shape[0]), X, U_rows, {}))
    meta = {"periodic_states": list(periodic)} if periodic else {}
    return Dataset(trials, tuple(names), ("u",), dt, default_units(names, ("u",)), meta)


def _bilinear(rng, T=60):
    """``x+ = A x + B u + c x1 u``: in the span of the order-1 ACD features."""
    A = np.array([[0.9, 0.2], [-0.1, 0.8]])
    x, X, U = rng.uniform(-1, 1, 2), [], rng.uniform(-1, 1, (T, 1))
    for k in range(T):
        X.append(x)
        x = A @ x + np.array([0.5, -0.3]) * U[k, 0] + np.array([0.0, 0.2]) * x[0] * U[k, 0]
    X.append(x)
    return np.array(X), U


def _pendulum(rng, T=80, h=0.1):
    """``θ+ = θ + h ω``, ``ω+ = ω + h (u - sin θ)``: in the span only with ``sin θ`` in the dictionary."""
    x, X, U = np.array([rng.uniform(-2.5, 2.5), rng.uniform(-1, 1)]), [], rng.uniform(-1, 1, (T, 1))
    for k in range(T):
        X.append(x)
        x = np.array([x[0] + h * x[1], x[1] + h * (U[k, 0] - math.sin(x[0]))])
    X.append(x)
    return np.array(X), U


def _generic(tmp_path, ds, *overrides):
    root = write_dataset(tmp_path / "data", ds, overwrite=True)
    config = load_config("generic", ["--config.methods=acd_edmd,persistence", "--config.n_t=10",
                                     "--config.dtype=float64", "--config.figures=false", *overrides])
    prepared, split = prepare_generic(config, root, out_dir=tmp_path / "out")
    out = evaluate(prepared, tmp_path / "out", progress=False)
    rows = {(r.method, r.n_t): r for mode in ("offline", "online") for r in out[mode]}
    return rows, split, config


def test_generic_recovers_a_bilinear_system_exactly(tmp_path, rng, x64):
    ds = _dataset([_bilinear(rng) for _ in range(4)])
    rows, split, _ = _generic(tmp_path, ds)
    assert split.how == "by trial" and split.train_trials == ("run0", "run1", "run2")
    assert split.held_out_trials == ("run3",)
    for n_t in (0, 10):  # offline, and online with N_T = 10 >= 8 features
        floor = rows[("persistence", n_t)].mean
        assert np.all(rows[("ACD-EDMD", n_t)].mean < 1e-16 * floor + 1e-20), (n_t, rows[("ACD-EDMD", n_t)].mean)
        assert np.all(floor > 1e-4)


@pytest.mark.slow   # 19 s
def test_periodic_marker_gives_the_angle_its_sin_cos_subspace(tmp_path, rng, x64):
    trajs = [_pendulum(rng) for _ in range(3)]
    marked, _, config = _generic(tmp_path / "a", _dataset(trajs, ("theta", "omega"), periodic=("theta",)))
    assert tuple(config.acd_edmd.spaces) == ("S1 R",)
    assert config.state_bounds[0][0] == -1.0 and config.state_bounds[1][0] == 1.0  # the angle: not rescaled
    plain, _, _ = _generic(tmp_path / "b", _dataset(trajs, ("theta", "omega")))
    exact, approx = marked[("ACD-EDMD", 0)].mean, plain[("ACD-EDMD", 0)].mean
    assert np.all(exact < 1e-20 + 1e-14 * approx), (exact, approx)
    assert approx[1] > 1e-8  # without sin θ the ω update is not in the span


def test_split_rules(rng):
    one = _dataset([_bilinear(rng, T=39)])
    train, held, how = split_dataset(one, 0.25)
    assert how == "in time" and train.trials[0].t.shape[0] == 30 and held.trials[0].t.shape[0] == 10
    np.testing.assert_array_equal(np.concatenate([train.trials[0].X, held.trials[0].X]), one.trials[0].X)
    five = _dataset([_bilinear(rng, T=10) for _ in range(5)])
    train, held, how = split_dataset(five, 0.25)
    assert how == "by trial" and [t.name for t in held.trials] == ["run3", "run4"] and len(train.trials) == 3
    with pytest.raises(DataError, match="held-out fraction"):
        split_dataset(five, 1.0)
    with pytest.raises(DataError, match="too short to split"):
        split_dataset(_dataset([_bilinear(rng, T=4)]), 0.25)


def test_periodic_state_must_exist(tmp_path, rng):
    ds = _dataset([_bilinear(rng) for _ in range(2)], periodic=("phi",))
    root = write_dataset(tmp_path / "d", ds)
    with pytest.raises(DatasetFormatError, match=r"periodic_states names \['phi'\]"):
        prepare_generic(load_config("generic"), root, out_dir=tmp_path / "o")


def test_given_training_data_and_online_only(tmp_path, rng, capsys):
    train = write_dataset(tmp_path / "train", _dataset([_bilinear(rng) for _ in range(2)]))
    data = write_dataset(tmp_path / "data", _dataset([_bilinear(rng) for _ in range(2)]))
    rc = main(["evaluate", "--data", str(data), "--train", str(train), "--out", str(tmp_path / "o"), "--quiet",
               "--config.methods=persistence", "--config.n_t=5"])
    assert rc == 0 and f"offline fit on {train}" in capsys.readouterr().out
    rc = main(["evaluate", "--data", str(data), "--out", str(tmp_path / "p"), "--quiet", "--config.mode=online",
               "--config.methods=persistence", "--config.n_t=5"])
    assert rc == 0 and "online only" in capsys.readouterr().out
    assert not (tmp_path / "p" / "split").exists()


def test_online_only_adaptive_rows_fit_their_prior_on_the_given_training_set(tmp_path, rng, capsys):
    train = write_dataset(tmp_path / "train", _dataset([_bilinear(rng) for _ in range(2)]))
    data = write_dataset(tmp_path / "data", _dataset([_bilinear(rng) for _ in range(2)]))
    rc = main(["evaluate", "--data", str(data), "--train", str(train), "--out", str(tmp_path / "o"), "--quiet",
               "--config.mode=online", "--config.methods=acd_edmd_prior,persistence", "--config.n_t=5"])
    assert rc == 0, capsys.readouterr()
    rows = _rows(tmp_path / "o", "online")
    prior = [r for (method, _), r in rows.items() if method == "ACD-EDMD prior"]
    assert len(prior) == 1 and np.all(np.isfinite(_mse(prior[0], ("x1", "x2"))))


def test_an_offline_fit_that_truncates_rank_says_so_and_records_it(tmp_path, capsys):
    """FASTER, order-2 dictionary, float32: the offline fit keeps fewer directions than its 300
    pairs resolve; the evaluation warns (naming the config keys) and records the rank in the
    JSON's groups, where the tables alone would not show it."""
    data = tmp_path / "faster"
    assert main(["import", str(FASTER), "--out", str(data), "--time", "t", "--states", "y,d", "--inputs", "u"]) == 0
    out = tmp_path / "eval"
    with pytest.warns(RankWarning, match=r"offline fit of ACD-EDMD acd\^2 \(config keys acd_edmd.rcond"):
        rc = main(["evaluate", "--data", str(data), "--out", str(out), "--quiet", "--config.mode=offline",
                   "--config.methods=acd_edmd,persistence", "--config.acd_edmd.order=2"])
    assert rc == 0, capsys.readouterr().err
    groups = json.loads((out / "generic_offline.json").read_text())["meta"]["groups"]
    ranks = [g["offline_rank"] for g in groups if "offline_rank" in g]
    assert len(ranks) == 1
    fit = ranks[0]["ACD-EDMD acd^2"]
    assert fit["features"] == 18 and fit["pairs"] == 299 and fit["rank"] < 18


@pytest.mark.slow   # 21 s; read_datasets on a folder of runs is checked by tests/data/test_dataset.py
def test_the_generic_evaluation_takes_a_folder_of_runs(tmp_path, rng, capsys):
    """``koopjax run``'s out_dir (one dataset per run, trials ``<run>/<trial>``), no --train or
    --config: the split is written as folders of runs and the tables keep the runs' names."""
    from koopjax.data.dataset import read_datasets

    runs = tmp_path / "runs"
    for k in range(2):
        write_dataset(runs / f"run_{k}", _dataset([_bilinear(rng, T=30) for _ in range(2)]))
    out = tmp_path / "o"
    args = ["evaluate", "--data", str(runs), "--out", str(out), "--quiet", "--config.methods=acd_edmd,persistence",
            "--config.n_t=5", "--config.figures=false"]
    assert main(args) == 0, capsys.readouterr().err
    assert "fit on ['run_0/run0', 'run_0/run1', 'run_1/run0'], scored on ['run_1/run1']" in capsys.readouterr().out
    for mode in ("offline", "online"):
        meta = json.loads((out / f"generic_{mode}.json").read_text())["meta"]
        assert meta["trials"] == ["run_1/run1"] and meta["data"] == str(out / "split" / "held_out")
    assert [t.name for t in read_datasets(out / "split" / "train").trials] == ["run_0/run0", "run_0/run1", "run_1/run0"]
    # Again into the same OUT with another split: the first split's runs are not read back with it.
    assert main(args + ["--held-out", "0.5"]) == 0, capsys.readouterr().err
    assert [t.name for t in read_datasets(out / "split" / "train").trials] == ["run_0/run0", "run_0/run1"]
    assert _rows(out, "offline")[("ACD-EDMD", None)]["trials"] == 2
    # One run of one trial is split in time; the parts keep the run's name.
    write_dataset(tmp_path / "one" / "run_0", _dataset([_bilinear(rng, T=40)]))
    assert main(["evaluate", "--data", str(tmp_path / "one"), "--out", str(tmp_path / "p"), "--quiet",
                 "--config.methods=persistence", "--config.n_t=5", "--config.figures=false"]) == 0
    assert "fit on ['run_0/run0_train'], scored on ['run_0/run0_held_out']" in capsys.readouterr().out
    # Refused before any computation (N_T longer than the held-out trials): no output left behind.
    assert main(args[:4] + [str(tmp_path / "q")] + args[5:-2] + ["--config.n_t=40"]) == 1
    assert not (tmp_path / "q").exists()
