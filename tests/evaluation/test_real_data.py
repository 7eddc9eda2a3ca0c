"""Evaluation on data that is not the gripper's (issue 12): config-reachable solver options,
normalisation from the data, trial boundaries, short trials, pooled MSE, dataset units and
partial results. Oracles are independent NumPy computations and the core online API."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.config import load_config
from koopjax.data.dataset import Dataset, Trial, write_dataset
from koopjax.errors import ConfigError, DataError
from koopjax.evaluation import sweep as SW
from koopjax.evaluation.designs import Design, build_dictionary, designs_from_config
from koopjax.evaluation.runner import base_config, evaluate, prepare
from koopjax.evaluation.sweep import run_sweep, stack_trials

STATES, INPUTS = ("y", "d"), ("u",)
UNITS = {"t": "s", "y": "unitless", "d": "mm", "u": "V"}


def rig_trial(rng, rows, offset=0.0):
    """A stable 2-state linear rig driven by a 0–7 V input (not a gripper, not a PWM duty)."""
    A = np.array([[0.9, 0.05], [-0.1, 0.85]])
    B = np.array([0.02, 0.3])
    U = rng.uniform(0.0, 7.0, (rows, 1))
    X = np.zeros((rows, 2))
    X[0] = [offset, 10 * offset]
    for t in range(rows - 1):
        X[t + 1] = A @ X[t] + B * U[t, 0] + 0.01 * rng.normal(size=2)
    U[-1] = np.nan
    return X, U


def rig_dataset(lengths=(30, 25, 28), seed=0, offsets=None):
    rng = np.random.default_rng(seed)
    offsets = offsets or [0.0] * len(lengths)
    trials = []
    for i, (rows, off) in enumerate(zip(lengths, offsets)):
        X, U = rig_trial(rng, rows, off)
        trials.append(Trial(f"run{i}", np.arange(rows) / 128.0, X, U, {}))
    return Dataset(trials, STATES, INPUTS, 1 / 128.0, dict(UNITS), {})


def numpy_box(*arrays, margin=0.1):
    A = np.concatenate([a.reshape(-1, a.shape[-1]) for a in arrays])
    lo, hi = np.nanmin(A, 0), np.nanmax(A, 0)
    return lo - margin * (hi - lo), hi + margin * (hi - lo)


def rig_config(**kw):
    c = base_config()
    c.name = "rig"
    c.methods = ("acd_edmd", "persistence")
    c.acd_edmd.dictionary = ("polynomial",)
    c.n_t = (4,)
    c.figures = False
    for k, v in kw.items():
        c[k] = v
    return c


def test_rcond_ridge_solver_are_config_keys_and_validated():
    c = load_config("table1", ["--config.acd_edmd.rcond=1e-6", "--config.acd_edmd.solver=primal",
                               "--config.edmdc.rcond=none,1e-5", "--config.edmdc.solver=dual",
                               "--config.acd_edmd.ridge=0.0"])
    by = {}
    for d in designs_from_config(c):
        by.setdefault(d.method, []).append(d)
    assert [(d.rcond, d.solver, d.ridge) for d in by["acd_edmd"]] == [(1e-6, "primal", 0.0)]
    assert sorted((d.rcond or 0.0, d.solver) for d in by["edmdc"]) == [(0.0, "dual"), (1e-5, "dual")]
    for bad, match in ((["--config.acd_edmd.rcond=2"], "rcond"), (["--config.acd_edmd.rcond=abc"], "rcond"),
                       (["--config.edmdc.solver=qr"], "unknown solver"),
                       (["--config.acd_edmd.solver=cholesky"], "cholesky' needs ridge > 0")):
        with pytest.raises(ConfigError, match=match):
            designs_from_config(load_config("table1", bad))


def test_rcond_from_a_design_reaches_the_fit(x64):
    """A large rcond truncates the fit: the sweep equals online_predictions with that rcond."""
    batch = stack_trials(rig_dataset())
    designs = [Design("acd_edmd", "polynomial"), Design("acd_edmd", "polynomial", rcond=0.3)]
    res = run_sweep(designs, batch, n_t=(6,), dtype=jnp.float64)
    sb, ib = res.normalisation["state"], res.normalisation["input"]
    for i, d in enumerate(designs):
        dic = build_dictionary(d, 2, 1).with_bounds(sb, ib)
        L = int(batch.lengths[0])
        P = np.asarray(kj.online_predictions(dic, batch.X[0, :L], batch.U[0, :L - 1], 6, rcond=d.rcond))
        np.testing.assert_allclose(res.predictions[i, 0, 0, :L], P, rtol=1e-8, atol=1e-10, equal_nan=True)
    assert np.nanmax(np.abs(res.predictions[0] - res.predictions[1])) > 1e-3  # the option changed the answer


def test_normalisation_defaults_to_the_data_box(x64):
    data = rig_dataset()
    train = rig_dataset(lengths=(40, 40), seed=1, offsets=[5.0, -5.0])
    batch, tb = stack_trials(data), stack_trials(train)
    d = Design("acd_edmd", "polynomial", ridge=1e-6)
    on = run_sweep([d], batch, n_t=(4,), dtype=jnp.float64)
    lo, hi = numpy_box(*(t.X for t in data.trials))
    np.testing.assert_allclose(on.normalisation["state"][0], lo)
    np.testing.assert_allclose(on.normalisation["state"][1], hi)
    ulo, uhi = numpy_box(*(t.U for t in data.trials))
    np.testing.assert_allclose(on.normalisation["input"][0], ulo)
    np.testing.assert_allclose(on.normalisation["input"][1], uhi)
    assert ulo[0] < 0.0 and uhi[0] > 6.5  # the 0–7 V input, not the PWM box (0.20, 0.35)
    assert on.normalisation["input_source"] == "evaluation data"
    fixed = run_sweep([d], batch, n_t=(4,), dtype=jnp.float64, state_bounds=(lo, hi), input_bounds=(ulo, uhi))
    np.testing.assert_allclose(on.predictions, fixed.predictions, rtol=1e-12, equal_nan=True)
    assert fixed.normalisation["state_source"] == "given"
    # offline: the box of the training data only
    off = run_sweep([d], batch, mode="offline", train=tb, dtype=jnp.float64)
    tlo, thi = numpy_box(*(t.X for t in train.trials))
    np.testing.assert_allclose(off.normalisation["state"][0], tlo)
    np.testing.assert_allclose(off.normalisation["state"][1], thi)
    assert off.normalisation["state_source"] == "training data"


def test_a_window_never_spans_two_trials(x64):
    """Trials at very different levels: each trial's predictions equal its own online run,
    and a batched online_predictions call equals per-trial calls."""
    data = rig_dataset(lengths=(24, 24, 24), offsets=[0.0, 50.0, -50.0])
    batch = stack_trials(data)
    d = Design("acd_edmd", "polynomial")
    res = run_sweep([d], batch, n_t=(3, 5), dtype=jnp.float64)
    dic = build_dictionary(d, 2, 1).with_bounds(res.normalisation["state"], res.normalisation["input"])
    Xb = np.stack([t.X for t in data.trials])
    Ub = np.stack([t.U[:-1] for t in data.trials])
    batched = np.asarray(kj.online_predictions(dic, Xb, Ub, [3, 5]))
    assert batched.shape == (3, 2, 24, 2)
    for b, tr in enumerate(data.trials):
        alone = np.asarray(kj.online_predictions(dic, tr.X, tr.U[:-1], [3, 5]))
        # the default (kernel) route's element-wise solve rounds differently once XLA fuses it
        # for a batch; these windows are ill-conditioned enough to show it at 2e-9 relative
        np.testing.assert_allclose(batched[b], alone, rtol=1e-8, atol=1e-9, equal_nan=True)
        np.testing.assert_allclose(res.predictions[0, :, b], alone, rtol=1e-8, atol=1e-9, equal_nan=True)
        assert np.isnan(alone[0, :4]).all() and np.isnan(alone[1, :6]).all()  # a fresh start in every trial
    one = np.asarray(kj.online_predictions(dic, Xb[:1], Ub[:1], 3))
    assert one.shape == (1, 24, 2)


def test_skip_short_trials_lists_them(tmp_path, capsys):
    write_dataset(tmp_path / "rig", rig_dataset(lengths=(30, 5, 28, 4)))
    with pytest.raises(DataError, match="run1"):
        prepare(rig_config(), tmp_path / "rig")
    prep = prepare(rig_config(skip_short_trials=True), tmp_path / "rig")
    assert prep.skipped_trials == ["run1", "run3"] and prep.data.names == ("run0", "run2")
    assert "run1, run3" in capsys.readouterr().err
    out = evaluate(prep, tmp_path / "out", progress=False)
    meta = json.loads((tmp_path / "out" / "rig_online.json").read_text())["meta"]
    assert meta["skipped_trials"] == ["run1", "run3"] and meta["trials"] == ["run0", "run2"]
    assert "run1, run3" in (tmp_path / "out" / "rig_summary.md").read_text()
    assert out["online"][0].trials == 2


def test_units_and_pooled_mse_in_the_written_tables(tmp_path):
    write_dataset(tmp_path / "rig", rig_dataset())
    prep = prepare(rig_config(), tmp_path / "rig")
    out = evaluate(prep, tmp_path / "out", progress=False)
    md = (tmp_path / "out" / "rig_online.md").read_text()
    assert "MSE y [1]" in md and "MSE d [mm²]" in md and "finger" not in md and "MSE in mm²" not in md
    # units differ: the averaged column is the unit-free ranking score, not a mean of y [1] and d [mm²]
    from koopjax.evaluation.metrics import score

    assert "score: MSE / persistence, mean over columns" in md and "pooled MSE (mean over columns)" not in md
    first = next(line for line in md.splitlines() if line.startswith(f"| {out['online'][0].method} |"))
    assert float(first.split("|")[-4]) == pytest.approx(score(out["online"][0], out["scale"]), rel=5e-3)
    rec = json.loads((tmp_path / "out" / "rig_online.json").read_text())
    assert rec["meta"]["units"]["d"] == "mm" and rec["meta"]["mse_units"] == {"y": "1", "d": "mm²"}
    res = out["results"]["online"]
    for r, row in zip(rec["rows"], out["online"]):
        d = row.design_index
        pooled = res.sse[d, 0].sum(0) / res.count[d, 0].sum()
        per_trial = (res.sse[d, 0] / res.count[d, 0][:, None]).mean(0)
        assert r["mse_pooled"]["d"] == pytest.approx([pooled[1]], rel=1e-9)
        assert r["mse_mean"]["y"] == pytest.approx([per_trial[0]], rel=1e-9)
        assert r["pooled_overall_mse"] == pytest.approx(pooled.mean(), rel=1e-9)
        assert list(r["mse_per_trial"]) == ["run0", "run1", "run2"]
        for b, name in enumerate(("run0", "run1", "run2")):
            assert r["mse_per_trial"][name]["d"] == pytest.approx([res.sse[d, 0, b, 1] / res.count[d, 0, b]], rel=1e-9)
    assert out["units"] == "each column's unit squared"


def test_tables_say_the_dtype_ridge_and_rcond_each_design_was_solved_with(tmp_path):
    """A float32 table at the default tolerance is not a float64 one: the CSV, JSON and summary
    carry the dtype and each EDMD design's ridge and rcond as applied (default rule resolved)."""
    import csv

    from koopjax.estimators.linalg import default_rcond

    write_dataset(tmp_path / "rig", rig_dataset())
    c = rig_config()
    c.acd_edmd.ridge = (0.0, 1e-3)
    out = evaluate(prepare(c, tmp_path / "rig"), tmp_path / "out", progress=False)
    rec = json.loads((tmp_path / "out" / "rig_online.json").read_text())
    assert rec["meta"]["dtype"] == "float32"
    features = {r["design"]: r["numerics"]["features"] for r in rec["rows"] if "features" in r["numerics"]}
    assert len(features) == 2
    assert [r["numerics"] for r in rec["rows"] if r["method"] == "persistence"] == [{"dtype": "float32"}]
    with open(tmp_path / "out" / "rig_online.csv") as fh:
        lines = list(csv.DictReader(fh))
    for line in lines:
        assert line["dtype"] == "float32"
        if line["method"] == "persistence":
            assert line["ridge"] == line["rcond"] == ""
            continue
        N = features[line["design"]]
        assert float(line["ridge"]) in (0.0, 1e-3)
        if float(line["ridge"]) > 0:      # Tikhonov: no cut-off applies
            assert line["rcond"] == ""
        else:
            assert float(line["rcond"]) == pytest.approx(float(default_rcond(np.float32, N)), rel=1e-2)
        # the rig config's kernel route: its pseudo-inverse at ridge 0, its Cholesky with a ridge
        assert line["route"] == ("kernel pseudo-inverse" if float(line["ridge"]) == 0 else "kernel Cholesky")
    assert {float(x["ridge"]) for x in lines if x["ridge"]} == {0.0, 1e-3}
    summary = (tmp_path / "out" / "rig_summary.md").read_text()
    assert "Computed in float32. EDMD least squares:\n\n- ridge 0, rcond" in summary and "default 10·N·eps" in summary
    assert "- ridge 0.001, no rcond (ridge > 0), solver auto (kernel Cholesky route)" in summary
    assert out["results"]["online"].groups[0]["dtype"] == "float32"


def test_interrupted_evaluation_writes_partial_results(tmp_path, monkeypatch):
    write_dataset(tmp_path / "rig", rig_dataset())
    c = rig_config()
    c.methods = ("persistence", "acd_edmd")
    c.acd_edmd.ridge = (1e-3,)  # kernel route: the second group
    prep = prepare(c, tmp_path / "rig")

    def _interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(SW, "_kernel_group", _interrupt)
    with pytest.raises(KeyboardInterrupt):
        evaluate(prep, tmp_path / "out", progress=False)
    rec = json.loads((tmp_path / "out" / "rig_online.json").read_text())
    assert rec["meta"]["partial"] is True
    assert [r["method"] for r in rec["rows"]] == ["persistence"] and rec["rows"][0]["rows"] > 0
    summary = (tmp_path / "out" / "rig_summary.md").read_text()
    assert "PARTIAL" in summary and "KeyboardInterrupt" in summary and "ACD-EDMD poly^2" in summary
    # an interruption before any group finished propagates unchanged (nothing to save)
    monkeypatch.setattr(SW, "_estimator_group", _interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_sweep([Design("persistence")], prep.data, n_t=(4,))
