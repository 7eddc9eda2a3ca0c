"""Metrics, model selection and report writers against NumPy computations."""

import csv
import json

import numpy as np
import pytest

from koopjax.errors import ConfigError
from koopjax.evaluation.designs import Design
from koopjax.evaluation.metrics import (best_row, coverage, finger_groups, mean_std, mse_units, persistence_scale,
                                      ranked_rows, score,
                                      squared_unit, summarize, trial_mse)
from koopjax.evaluation.report import error_bar_figure, markdown_table, write_tables
from koopjax.evaluation.selection import select_design, split_trials
from koopjax.evaluation.sweep import SweepResult

NAMES = tuple(f"{a}{i}" for i in (1, 2, 3) for a in "xyz")


def fake_result(rng, D=3, K=2, B=5):
    sse = rng.uniform(0, 10, (D, K, B, 9))
    count = rng.integers(1, 20, (D, K, B))
    count[0, 1, 2] = 0  # a trial with nothing evaluated
    designs = [Design("acd_edmd", "gripper", ridge=r) for r in (0.0, 1e-3, 1e-2)][:D]
    return SweepResult("online", designs, (3, 5)[:K], tuple(f"tr{i}" for i in range(B)), NAMES, sse, count,
                       rng.integers(0, 3, (D, K, B)), None, None, None, None, [])


def test_summary_against_numpy(rng):
    res = fake_result(rng)
    rows = summarize(res)
    assert len(rows) == 6
    for r in rows:
        d, k = r.design_index, res.n_t.index(r.n_t)
        valid = res.count[d, k] > 0
        mse = res.sse[d, k][valid] / res.count[d, k][valid][:, None]
        np.testing.assert_allclose(r.mean, mse.mean(0))
        np.testing.assert_allclose(r.std, mse.std(0))
        assert r.trials == valid.sum() and r.skipped == res.skipped[d, k].sum()
        assert r.overall == pytest.approx(mse.mean(0).mean())
    assert np.isnan(trial_mse(res.sse, res.count)[0, 1, 2]).all()
    m, s = mean_std(np.array([[1.0, np.nan], [3.0, np.nan]]), axis=0)
    assert m[0] == 2 and s[0] == 1 and np.isnan(m[1]) and np.isnan(s[1])


def test_finger_groups():
    assert finger_groups(NAMES) == [("finger1", [0, 1, 2]), ("finger2", [3, 4, 5]), ("finger3", [6, 7, 8])]
    # finger grouping only for fingertip names; anything else is one column per state
    assert finger_groups(("a", "b1")) == [("a", [0]), ("b1", [1])]
    assert finger_groups(("y", "d")) == [("y", [0]), ("d", [1])]
    assert finger_groups(("x1", "y1", "q1")) == [("x1", [0]), ("y1", [1]), ("q1", [2])]


def test_pooled_mse_beside_mean_of_trials(rng):
    res = fake_result(rng)
    for r in summarize(res):
        d, k = r.design_index, res.n_t.index(r.n_t)
        pooled = res.sse[d, k].sum(0) / res.count[d, k].sum()
        np.testing.assert_allclose(r.pooled, pooled)
        assert r.pooled_overall == pytest.approx(pooled.mean())
    # unequal trial lengths: the pooled MSE weights rows, the mean weights trials
    res = fake_result(rng)
    two = res._replace(designs=res.designs[:1], n_t=(3,), trials=("long", "short"),
                       sse=np.ones((1, 1, 2, 9)) * np.array([10.0, 1.0])[:, None],
                       count=np.array([[[10, 1]]]), skipped=np.zeros((1, 1, 2), int))
    row = summarize(two)[0]
    assert row.overall == pytest.approx(1.0) and row.pooled_overall == pytest.approx(11 / 11)
    two = two._replace(sse=np.ones((1, 1, 2, 9)) * np.array([10.0, 4.0])[:, None])
    row = summarize(two)[0]
    assert row.overall == pytest.approx((1.0 + 4.0) / 2) and row.pooled_overall == pytest.approx(14 / 11)


def test_units_come_from_the_dataset(tmp_path, rng):
    assert squared_unit("mm") == "mm²" and squared_unit("unitless") == "1" and squared_unit("N m") == "(N m)²"
    assert mse_units(("y", "d"), {"y": "unitless", "d": "mm"}) == ["1", "mm²"]
    assert mse_units(("y",), {}) == ["?"]
    names, units = ("y", "d"), {"t": "s", "y": "unitless", "d": "mm", "u": "V"}
    res = fake_result(rng)._replace(state_names=names)
    res = res._replace(sse=res.sse[..., :2])
    rows = summarize(res)
    md = markdown_table(rows, names, label="faster", units=units)
    assert "MSE y [1]" in md and "MSE d [mm²]" in md and "finger" not in md
    assert "MSE in mm²" not in md and "each column's unit squared" in md
    paths = write_tables(tmp_path, "f", rows, names, label="faster", units=units)
    data = json.loads(paths["json"].read_text())
    assert data["meta"]["mse_units"] == {"y": "1", "d": "mm²"}
    assert set(data["rows"][0]["mse_pooled"]) == {"y", "d"}
    assert data["rows"][0]["pooled_overall_mse"] == pytest.approx(rows[0].pooled_overall)
    with open(paths["csv"]) as fh:
        lines = list(csv.DictReader(fh))
    assert [ln["unit"] for ln in lines[:2]] == ["1", "mm²"]
    assert float(lines[1]["mse_pooled"]) == pytest.approx(rows[0].pooled[1], rel=1e-5)
    gripper = markdown_table(summarize(fake_result(rng)), NAMES, label="g", units={n: "mm" for n in NAMES})
    assert "MSE in mm²" in gripper and "MSE finger1 [mm²]" in gripper


def test_offline_rows_have_no_window_length(tmp_path, rng):
    res = fake_result(rng)
    offline = res._replace(n_t=(0,), sse=res.sse[:, :1], count=res.count[:, :1], skipped=res.skipped[:, :1])
    paths = write_tables(tmp_path, "o", summarize(offline), NAMES, label="offline")
    assert {r["n_t"] for r in json.loads(paths["json"].read_text())["rows"]} == {None}
    with open(paths["csv"]) as fh:
        assert {ln["n_t"] for ln in csv.DictReader(fh)} == {""}
    assert "| offline |" in paths["md"].read_text()
    online = write_tables(tmp_path, "n", summarize(res), NAMES, label="online")
    assert {r["n_t"] for r in json.loads(online["json"].read_text())["rows"]} == set(res.n_t)


def test_selection_uses_only_training_trials(rng):
    res = fake_result(rng, B=8)
    train, test = split_trials(res.trials, 0.25, seed=3)
    assert len(test) == 2 and not set(train) & set(test)
    sel = select_design(res, held_out=0.25, seed=3)
    with np.errstate(divide="ignore", invalid="ignore"):
        mse = res.sse / res.count[..., None]
    scores = {}
    counted = res.count[:, :, train].sum(-1)  # (D, K): rows scored on the training trials
    for d in range(3):
        for k in range(2):
            m = mse[d, k, train]
            m = m[np.isfinite(m).all(1)]
            if counted[d, k] >= 0.9 * counted[:, k].max():  # coverage rule
                scores[d, k] = m.mean(0).mean()
    d, k = min(scores, key=scores.get)
    assert (sel.chosen.design_index, sel.chosen.n_t) == (d, res.n_t[k])
    held = mse[d, k, test]
    assert sel.held_out.overall == pytest.approx(held[np.isfinite(held).all(1)].mean(0).mean())
    with pytest.raises(ConfigError, match="held_out"):
        split_trials(res.trials, 8)


def test_writers_round_trip(tmp_path, rng):
    res = fake_result(rng)
    rows = summarize(res)
    paths = write_tables(tmp_path, "t", rows, NAMES, label="demo")
    data = json.loads(paths["json"].read_text())
    assert data["rows"][1]["mse_mean"]["finger2"] == pytest.approx(list(rows[1].mean[3:6]))
    with open(paths["csv"]) as fh:
        lines = list(csv.DictReader(fh))
    assert len(lines) == 9 * len(rows)
    assert float(lines[10]["mse_mean"]) == pytest.approx(rows[1].mean[1], rel=1e-5)
    md = markdown_table(rows, NAMES)
    assert md.count("\n") == len(rows) + 2 and "MSE finger3" in md
    png = error_bar_figure(rows, NAMES, tmp_path / "eb.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_a_row_that_predicted_few_samples_is_not_ranked(rng):
    res = fake_result(rng, B=8)
    res.count[:] = 100
    res.sse[1, 0] = 1e-6        # design 1 at N_T 3: near-perfect, but on 5 of 100 samples per trial
    res.count[1, 0] = 5
    rows = summarize(res)
    cov = dict(zip([(r.design_index, r.n_t) for r in rows], coverage(rows)))
    assert cov[1, 3] == pytest.approx(0.05) and cov[0, 3] == 1.0
    best = best_row(rows)
    assert (best.design_index, best.n_t) != (1, 3) and best.overall > rows[2].overall
    assert (1, 3) not in {(r.design_index, r.n_t) for r in ranked_rows(rows)}
    sel = select_design(res, held_out=0.25, seed=3)
    assert (sel.chosen.design_index, sel.chosen.n_t) != (1, 3)
    table = markdown_table(rows, NAMES)
    assert table.count("not ranked") == 1 and "scored 5% of the samples" in table
    res.sse[:] = np.nan
    with pytest.raises(ValueError, match="no row can be ranked"):
        best_row(summarize(res))


def test_columns_of_different_units_are_ranked_relative_to_persistence(rng):
    """Design 0 wins on the raw mean (dominated by the large-unit columns); relative to each
    column's persistence MSE, design 1 is the better model, and it is ranked first."""
    res = fake_result(rng, D=2, K=2, B=4)
    res.count[:] = 10
    scale = np.array([1e-4] * 4 + [1.0] * 5)                 # e.g. a force (unitless) and mm²
    res.sse[0] = 10 * np.array([1e-4] * 4 + [1.0] * 5)       # at persistence everywhere: score 1
    res.sse[1] = 10 * np.array([1e-6] * 4 + [1.1] * 5)       # 100x better on the small columns
    rows = summarize(res)
    assert best_row(rows).design_index == 0                  # raw mean over columns
    assert best_row(rows, scale=scale).design_index == 1
    assert score(rows[0], scale) == pytest.approx(1.0)
    assert score(rows[2], scale) == pytest.approx((4 * 0.01 + 5 * 1.1) / 9)   # rows: designs outer, N_T inner
    X = np.cumsum(rng.normal(size=(3, 50, 2)), axis=1)
    X[1, 40:] = np.nan                                        # a shorter trial, NaN-padded
    units = {"a": "1", "b": "mm"}
    ref = np.nanmean(np.concatenate([np.diff(x, axis=0) for x in X]) ** 2, axis=0)
    np.testing.assert_allclose(persistence_scale(X, ("a", "b"), units), ref)
    assert persistence_scale(X, ("a", "b"), {"a": "mm", "b": "mm"}) is None
    sel = select_design(res, held_out=1, seed=0, scale=scale)
    assert sel.chosen.design_index == 1


def test_write_json_replaces_the_file_whole(tmp_path, monkeypatch):
    """A write that fails half-way (here: the rename) leaves the old file as it was and no
    temporary file beside it; a good write replaces it."""
    import os

    from koopjax.evaluation import report

    path = report.write_json(tmp_path / "run.json", {"trials": [1, 2]})
    assert json.loads(path.read_text()) == {"trials": [1, 2]}

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        report.write_json(path, {"trials": [1, 2, 3]})
    assert json.loads(path.read_text()) == {"trials": [1, 2]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]
    monkeypatch.undo()
    report.write_json(path, {"trials": []})
    assert json.loads(path.read_text()) == {"trials": []}
