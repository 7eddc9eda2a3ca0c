"""The batched sweep against per-configuration loops and the core API as oracles."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.errors import ConfigError, DataError, DatasetFormatError
from koopjax.evaluation.designs import Design, build_dictionary, designs_from_config, expand_grid
from koopjax.evaluation.sweep import (evaluate_loop, group_designs, run_sweep, select_columns, stack_trials,
                                      workspace_bounds)
from koopjax.evaluation.designs import build_design

# float32 sweeps: batched and looped XLA programs round differently, and SINDy's 60 ADMM
# iterations carry that difference (measured up to 3.9e-4 relative on one prediction of 6,048)
RTOL = 2e-3

DESIGNS = [
    Design("acd_edmd", "gripper"),                                   # exact pinv, vmap route
    Design("acd_edmd", "gripper", ridge=1e-3),                       # kernel route
    Design("acd_edmd", "gripper", ridge=1e-2),                       # same group as above
    Design("acd_edmd", "gripper", ridge=1e-3, prior="previous"),     # scan route
    Design("edmdc", "polynomial", ridge=1e-6),
    Design("sindy", alpha=1e-2),
    Design("persistence"),
]


@pytest.fixture
def batch(synthetic):
    return stack_trials(synthetic)


@pytest.mark.slow   # 47 s; test_online_matches_core_online_predictions checks the sweep per design in the default run
def test_sweep_equals_per_configuration_loop(batch):
    kw = dict(n_t=(3, 6))
    swept = run_sweep(DESIGNS, batch, **kw)
    looped = evaluate_loop(DESIGNS, batch, **kw)
    np.testing.assert_array_equal(swept.count, looped.count)
    np.testing.assert_array_equal(swept.skipped, looped.skipped)
    np.testing.assert_allclose(swept.sse, looped.sse, rtol=RTOL, atol=1e-4)
    np.testing.assert_allclose(swept.predictions, looped.predictions, rtol=RTOL, atol=1e-3)
    assert np.isfinite(swept.sse).all() and (swept.count > 0).all()


def test_grouping_by_shape(batch):
    bounds = workspace_bounds(batch)
    built = [build_design(d, 9, 2, state_bounds=bounds, input_bounds=(0.2, 0.35)) for d in DESIGNS]
    groups = group_designs(built)
    assert [1, 2] in groups  # two ridges of one dictionary: one vmapped call
    assert len(groups) == len(DESIGNS) - 1
    other = build_design(Design("acd_edmd", "gripper", coordinate="y", cross_terms=False, ridge=1e-3), 9, 2,
                         state_bounds=bounds, input_bounds=(0.2, 0.35))
    assert other.key != built[1].key and other.static.state_dim == 9 and len(other.static.terms) == 17
    assert built[1].route == "kernel" and built[0].route == "vmap" and built[3].route == "scan"


def test_online_matches_core_online_predictions(batch):
    """Each design's sweep predictions equal koopjax.online_predictions on the same dictionary."""
    designs = [Design("acd_edmd", "gripper", ridge=1e-3), Design("acd_edmd", "gripper", ridge=1e-3, prior="previous")]
    bounds = workspace_bounds(batch)
    res = run_sweep(designs, batch, n_t=(4,), state_bounds=bounds, input_bounds=(0.2, 0.35))
    for d_i, d in enumerate(designs):
        dic = build_dictionary(d, 9, 2).with_bounds(bounds, (0.2, 0.35))
        for b in range(len(batch.names)):
            L = int(batch.lengths[b])
            X, U = batch.X[b, :L].astype(np.float32), batch.U[b, :L - 1].astype(np.float32)
            P = np.asarray(kj.online_predictions(dic, X, U, 4, ridge=d.ridge,
                                                 prior="previous" if d.prior == "previous" else None,
                                                 method="scan"))
            np.testing.assert_allclose(res.predictions[d_i, 0, b, :L], P, rtol=1e-3, atol=2e-3)
            # metrics: an independent NumPy computation from the core's predictions
            rows = np.arange(L)
            ok = (rows >= 5) & np.isfinite(P).all(1) & np.isfinite(X).all(1)
            in_range = rows >= 5
            np.testing.assert_allclose(res.sse[d_i, 0, b], ((P[ok] - X[ok]) ** 2).sum(0), rtol=1e-3, atol=1e-4)
            assert res.count[d_i, 0, b] == ok.sum()
            assert res.skipped[d_i, 0, b] == (in_range & ~ok).sum()


def test_nan_samples_are_skipped_and_counted(batch):
    res = run_sweep([Design("persistence")], batch, n_t=(3,))
    # trial 0 has finger 2 occluded at row 7: row 7 (truth NaN) and row 8 (input state NaN) are skipped
    assert res.skipped[0, 0, 0] == 2
    # trial 1 has a NaN input at row 4: the prediction of row 5 is skipped
    assert res.skipped[0, 0, 1] == 1
    # padding of shorter trials is never counted as skipped
    assert res.count[0, 0, 1] + res.skipped[0, 0, 1] == int(batch.lengths[1]) - 4


def test_persistence_rollout_oracle(batch):
    """Persistence predicts x_t at every horizon: rollout error = Σ (x_{t+h} - x_t)² over valid t."""
    H, k = 3, 3
    res = run_sweep([Design("persistence")], batch, n_t=(k,), horizon=H)
    for b in range(len(batch.names)):
        L = int(batch.lengths[b])
        X, U = batch.X[b, :L], batch.U[b, :L - 1]
        for h in range(1, H + 1):
            sse, cnt = np.zeros(9), 0
            for t in range(k, L - h):
                if np.isfinite(X[t]).all() and np.isfinite(X[t + h]).all() and np.isfinite(U[t:t + h]).all():
                    sse += (X[t + h] - X[t]) ** 2
                    cnt += 1
            assert res.rollout_count[0, 0, b, h - 1] == cnt
            np.testing.assert_allclose(res.rollout_sse[0, 0, b, h - 1], sse, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(res.rollout_sse[..., 0, :], res.sse, rtol=1e-5)


def test_rollout_horizon_one_equals_one_step(batch):
    designs = [Design("acd_edmd", "gripper", ridge=1e-3), Design("sindy")]
    one = run_sweep(designs, batch, n_t=(4,))
    two = run_sweep(designs, batch, n_t=(4,), horizon=2, kernel=False)
    np.testing.assert_allclose(two.rollout_sse[..., 0, :], two.sse, rtol=1e-5)
    np.testing.assert_allclose(two.sse, one.sse, rtol=RTOL, atol=1e-4)


def test_offline_matches_fit_edmd(batch, synthetic, x64):
    train = stack_trials(synthetic._replace(trials=synthetic.trials[:2]))
    test = stack_trials(synthetic._replace(trials=synthetic.trials[2:]))
    d = Design("acd_edmd", "gripper", ridge=1e-4)
    bounds = workspace_bounds(test, train)
    res = run_sweep([d, Design("persistence")], test, mode="offline", train=train, state_bounds=bounds,
                    input_bounds=(0.2, 0.35), dtype=jnp.float64)
    dic = build_dictionary(d, 9, 2).with_bounds(bounds, (0.2, 0.35))
    Xs, Us, Xn = [], [], []
    for i in range(2):
        L = int(train.lengths[i])
        Xs.append(train.X[i, :L - 1]); Us.append(train.U[i, :L - 1]); Xn.append(train.X[i, 1:L])
    Xs, Us, Xn = (np.concatenate(a) for a in (Xs, Us, Xn))
    # U_next = U: the one-step readout does not use the next input, so no pair is lost to a
    # missing next input (fit_edmd's default shift would mask the pair before a NaN input).
    model = kj.fit_edmd(dic, Xs, Us, Xn, U_next=Us, ridge=1e-4)
    L = int(test.lengths[0])
    X, U = test.X[0, :L], test.U[0, :L - 1]
    P = np.asarray(jax.vmap(lambda x, u: kj.predict(model, x, u))(jnp.asarray(np.nan_to_num(X[:-1])),
                                                                 jnp.asarray(np.nan_to_num(U))))
    ok = np.isfinite(X[:-1]).all(1) & np.isfinite(U).all(1)
    np.testing.assert_allclose(res.predictions[0, 0, 0, 1:L][ok], P[ok], rtol=1e-9, atol=1e-8)
    assert res.train["skipped"] > 0 and res.train["pairs"] == len(Xs) - res.train["skipped"]
    assert res.n_t == (0,)


def test_bad_input_is_refused_before_computation(batch, synthetic):
    with pytest.raises(DataError, match="trial0"):
        run_sweep([Design("persistence")], stack_trials(synthetic._replace(trials=synthetic.trials[:1])), n_t=(17,))
    with pytest.raises(ConfigError, match="unknown method 'kalman'"):
        expand_grid("kalman", {})
    with pytest.raises(ConfigError, match="dictionary 'fourier'"):
        expand_grid("acd_edmd", {"dictionary": ("fourier",)})
    with pytest.raises(ConfigError, match="unknown design field"):
        expand_grid("acd_edmd", {"dictionary": "gripper", "hermite": 2})
    with pytest.raises(DatasetFormatError, match="'q9'"):
        select_columns(synthetic, ["x1", "q9"], None)
    with pytest.raises(DataError, match="training dataset"):
        run_sweep([Design("persistence")], batch, mode="offline")


def test_designs_from_config_grid():
    from koopjax.evaluation.runner import base_config

    c = base_config()
    c.methods = ("acd_edmd,persistence",)  # as a dotted override delivers it
    c.acd_edmd.dictionary = ("gripper", "rbf")
    c.acd_edmd.coordinate = ("x", "z")
    c.acd_edmd.ridge = (0.0, 1e-3)
    c.acd_edmd.prior = ("none", "previous")
    designs = designs_from_config(c)
    grip = [d for d in designs if d.dictionary == "gripper"]
    rbf = [d for d in designs if d.dictionary == "rbf"]
    # coordinate x 2, (ridge, prior) pairs without (0, previous): 3
    assert len(grip) == 6 and len(rbf) == 3 and designs[-1].method == "persistence"
    assert len(set(designs)) == len(designs)


def test_common_rows_score_every_n_t_on_the_same_steps(unoccluded):
    # no occlusions: with them a short window can be empty (no prediction) where a long one is not
    batch = stack_trials(unoccluded)
    res = run_sweep([Design("persistence")], batch, n_t=(2, 5), common_rows=True)
    # persistence does not depend on N_T, so on common steps both windows score identically
    np.testing.assert_array_equal(res.count[0, 0], res.count[0, 1])
    np.testing.assert_allclose(res.sse[0, 0], res.sse[0, 1], rtol=1e-6)
    default = run_sweep([Design("persistence")], batch, n_t=(2, 5))
    assert (default.count[0, 0] > default.count[0, 1]).all()


def test_exact_designs_take_the_lapack_free_kernel_route_with_the_per_window_answers(batch):
    """ACD-EDMD at ridge 0: the kernel route's pseudo-inverse up to AUTO_KERNEL_MAX, same fits as LAPACK."""
    from koopjax.online.loop import AUTO_KERNEL_MAX

    exact = [Design("acd_edmd", "gripper"), Design("acd_edmd", "gripper", rcond=1e-3)]
    bounds = dict(state_bounds=workspace_bounds(batch), input_bounds=(0.2, 0.35))
    routes = [build_design(d, 9, 2, kernel_capacity=6, **bounds).route for d in exact]
    assert routes == ["kernel", "kernel"]
    too_big = build_design(exact[0], 9, 2, kernel_capacity=AUTO_KERNEL_MAX["jacobi"] + 1, **bounds)
    assert too_big.route == "vmap"
    kernel = run_sweep(exact, batch, n_t=(3, 6), **bounds)
    lapack = run_sweep(exact, batch, n_t=(3, 6), kernel=False, **bounds)
    np.testing.assert_array_equal(kernel.count, lapack.count)
    np.testing.assert_array_equal(np.isnan(kernel.predictions), np.isnan(lapack.predictions))
    scale = np.nanmax(np.abs(lapack.predictions))
    np.testing.assert_allclose(kernel.predictions, lapack.predictions, rtol=0, atol=1e-3 * scale, equal_nan=True)
    assert np.nanmax(np.abs(kernel.predictions[1] - kernel.predictions[0])) > 1e-3 * scale   # rcond reaches it


def test_a_kernel_design_below_float32_resolution_is_recomputed_on_the_lapack_route(tmp_path):
    """The real FASTER slice, order-2 ACD, ridge 1e-8, N_T = 20, float32: the kernel route's
    Cholesky drops unresolved samples; the sweep warns and scores that design on the per-window
    LAPACK route, so it equals the sweep run without the kernel route."""
    import pathlib

    from koopjax.data.dataset import read_dataset
    from koopjax.errors import RankWarning
    from koopjax.cli.main import main

    faster = pathlib.Path(__file__).resolve().parents[1] / "data" / "faster_slice.csv"
    assert main(["import", str(faster), "--out", str(tmp_path / "f"), "--time", "t", "--states", "y,d",
                 "--inputs", "u"]) == 0
    data = stack_trials(read_dataset(tmp_path / "f"))
    design = [Design("acd_edmd", "acd", order=2, ridge=1e-8, spaces="R R")]
    with pytest.warns(RankWarning, match="recomputed on the per-window LAPACK route"):
        res = run_sweep(design, data, n_t=(20,))
    ref = run_sweep(design, data, n_t=(20,), kernel=False)
    assert [g["route"] for g in res.groups] == ["kernel", "vmap"] and [g["route"] for g in ref.groups] == ["vmap"]
    np.testing.assert_array_equal(res.sse, ref.sse)
    np.testing.assert_array_equal(res.count, ref.count)
