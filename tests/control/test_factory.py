"""make_controller: the run loop's factory, from a rig-style controller config."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from koopjax.control import make_controller
from koopjax.errors import ConfigError


def _rig_controller_config():
    c = ml_collections.ConfigDict()
    c.name = "mpc"
    c.duty = (0.27, 0.27)  # the run loop's own key, ignored here
    c.method = "online_acd_edmd"
    c.mpc = ml_collections.ConfigDict(dict(n_t=3, initial_steps=3, iterations=10))
    rest = np.tile([0.0, 60.0, -100.0], 3)
    closed = rest + np.tile([0.0, -20.0, 15.0], 3)
    c.reference = ml_collections.ConfigDict(dict(kind="waypoints", waypoint_times_s=(0.0, 4.0),
                                                 waypoints_mm=(tuple(rest), tuple(closed))))
    return c


def test_make_controller_from_waypoints_runs_in_the_box():
    ctrl = make_controller(_rig_controller_config(), state_dim=9, input_dim=2)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    # The reference is the waypoint path at the grasp config's 0.5 s period.
    np.testing.assert_allclose(np.asarray(s.reference)[1, 2], -100.0 + 15.0 * 0.5 / 4.0, rtol=1e-6)
    x = jnp.tile(jnp.array([0.0, 60.0, -100.0]), 3)
    for k in range(6):
        s, u, info = step(s, x + 0.5 * k)
        assert np.all(np.asarray(u) >= 0.20) and np.all(np.asarray(u) <= 0.35)
    assert not bool(info.initial_phase) and not bool(info.nonfinite_model)
    assert s.buffer.X.shape == (3, 9)



def test_the_rig_s_reference_follows_the_run_s_steps_and_period():
    ctrl = make_controller(_rig_controller_config(), steps=26, sample_time=0.25)
    ref = np.asarray(ctrl.init(jax.random.PRNGKey(0)).reference)
    assert ref.shape == (27, 9)    # every step of the run, not the grasp config's 20
    t = 0.25 * np.arange(27)
    np.testing.assert_allclose(ref[:, 2], -100.0 + 15.0 * np.minimum(t, 4.0) / 4.0, rtol=1e-6)
    c = _rig_controller_config()
    c.reference = ml_collections.ConfigDict(dict(kind="free_space_schedule"))
    with pytest.raises(ConfigError, match=r"computed on the simulator, which samples every 0.5 s, not the run's 0.25 s"):
        make_controller(c, sample_time=0.25)

def test_make_controller_rejects_typos_and_wrong_plants():
    c = _rig_controller_config()
    c.mpc.horizn = 4
    with pytest.raises(ConfigError, match="horizn"):
        make_controller(c)
    with pytest.raises(ConfigError, match="9 states"):
        make_controller(_rig_controller_config(), state_dim=6, input_dim=2)
    c = _rig_controller_config()
    c.method = "magic"
    with pytest.raises(ConfigError, match="magic"):
        make_controller(c)


# --- the controller options and the adaptive method -----------------------------------------------


def _grasp_config():
    from koopjax.config import load_config

    return load_config("grasp")


def test_paper_methods_keep_the_unconstrained_mpc_and_adaptive_gets_its_block():
    from koopjax.control.factory import mpc_block

    c = _grasp_config()
    c.adaptive.mpc.trust_radius = 0.2
    c.adaptive.mpc.horizon = 5
    for method in ("online_acd_edmd", "offline_acd_edmd", "online_sindy"):
        m = mpc_block(c, method)
        assert m.trust_radius == 0.0 and m.rate_limit == 0.0 and m.horizon == 3
    m = mpc_block(c, "adaptive_acd_edmd")
    assert m.trust_radius == 0.2 and m.horizon == 5 and m.n_t == c.mpc.n_t


def test_adaptive_reference_block_overrides_only_the_adaptive_method():
    from koopjax.control.factory import reference_block

    c = _grasp_config()
    c.reference.schedule_duties = (0.22, 0.22, 0.33)
    c.adaptive.reference.schedule_duties = (0.22, 0.22, 0.29)
    for method in ("online_acd_edmd", "offline_acd_edmd", "online_sindy", None):
        r = reference_block(c, method)
        assert tuple(r.schedule_duties) == (0.22, 0.22, 0.33) and r.kind == c.reference.kind
    r = reference_block(c, "adaptive_acd_edmd")
    assert tuple(r.schedule_duties) == (0.22, 0.22, 0.29)
    assert tuple(r.schedule_times_s) == tuple(c.reference.schedule_times_s)   # untouched keys come through
    assert tuple(c.reference.schedule_duties) == (0.22, 0.22, 0.33)          # the shared block is not modified
    c.adaptive.reference.schedule_dutys = (0.3,)
    with pytest.raises(ConfigError, match=r"adaptive\.reference\.schedule_dutys"):
        reference_block(c, "adaptive_acd_edmd")


def test_reference_plates_entry_applies_on_its_plate_only():
    import ml_collections

    from koopjax.control.factory import reference_block

    c = _grasp_config()
    c.reference.schedule_duties = (0.22, 0.22, 0.32)
    c.adaptive.reference.schedule_duties = (0.22, 0.22, 0.29)
    c.adaptive.reference.plates = ml_collections.ConfigDict(
        {"asymmetric": {"schedule_duties": ((0.22, 0.22), (0.22, 0.22), (0.28, 0.29))}})
    a = "adaptive_acd_edmd"
    assert tuple(reference_block(c, a, "symmetric").schedule_duties) == (0.22, 0.22, 0.29)
    assert np.asarray(reference_block(c, a, "asymmetric").schedule_duties).tolist() == \
        [[0.22, 0.22], [0.22, 0.22], [0.28, 0.29]]
    assert tuple(reference_block(c, a).schedule_duties) == (0.22, 0.22, 0.29)      # no plate: entries unapplied
    assert tuple(reference_block(c, None, "asymmetric").schedule_duties) == (0.22, 0.22, 0.32)  # shared block
    # The shared block's own entry reaches every method but the adaptive one (whose block replaces it).
    c.reference.plates = ml_collections.ConfigDict({"symmetric": {"schedule_times_s": (0.0, 1.0, 5.0)}})
    assert tuple(reference_block(c, "online_acd_edmd", "symmetric").schedule_times_s) == (0.0, 1.0, 5.0)
    assert tuple(reference_block(c, "online_acd_edmd", "asymmetric").schedule_times_s) == \
        tuple(c.reference.schedule_times_s)
    assert tuple(reference_block(c, a, "symmetric").schedule_times_s) == tuple(c.reference.schedule_times_s)
    from koopjax.control.grasp_reference import schedule
    np.testing.assert_allclose(schedule(c, a, "asymmetric")[-1], [0.28, 0.29])
    np.testing.assert_allclose(schedule(c, a, "symmetric")[-1], [0.29, 0.29])
    for entry, match in [({"round": {"schedule_duties": (0.3,)}}, r"adaptive\.reference\.plates\.round: unknown plate"),
                         ({"asymmetric": {"schedule_dutys": (0.3,)}}, r"adaptive\.reference\.plates\.asymmetric\."
                                                                       r"schedule_dutys: not a per-plate key"),
                         ({"asymmetric": {"tracked": (2,)}}, r"plates\.asymmetric\.tracked: not a per-plate key")]:
        c.adaptive.reference.plates = ml_collections.ConfigDict(entry)
        with pytest.raises(ConfigError, match=match):
            reference_block(c, a, "symmetric")


@pytest.mark.parametrize("key, value, match", [
    ("mpc.trust_radius", -0.1, "mpc.trust_radius"),
    ("mpc.rate_limit", 1.5, "mpc.rate_limit"),
    ("adaptive.mpc.trust_radius", 2.0, "adaptive.mpc.trust_radius"),
    ("adaptive.ridge", 0.0, "adaptive.ridge"),
    ("adaptive.estimator", "magic", "adaptive.estimator"),
    ("adaptive.mpc.contact_lag_mm", 2.0, "adaptive.mpc.contact_lag_mm"),     # without indentation_mm
    ("mpc.indentation_mm", -1.0, "mpc.contact_lag_mm"),
    ("adaptive.mpc.effort_duty", 0.5, "adaptive.mpc.effort_duty"),            # outside the PWM box
    ("adaptive.mpc.initial_duty", 0.4, "adaptive.mpc.initial_duty"),          # outside the PWM box
    ("mpc.initial_duty", 0.1, "mpc.initial_duty"),
])
def test_bad_controller_options_are_config_errors_naming_the_key(key, value, match, make_offline_params):
    from koopjax.control.factory import controller_from_config

    c = _grasp_config()
    block, _, leaf = key.rpartition(".")
    node = c
    for part in block.split("."):
        node = node[part]
    node[leaf] = value
    method = "adaptive_acd_edmd" if key.startswith("adaptive") else "online_acd_edmd"
    with pytest.raises(ConfigError, match=match.replace(".", r"\.")):
        controller_from_config(c, method, np.zeros((10, 9)),
                               initial_params=make_offline_params() if method == "adaptive_acd_edmd" else None)


def test_the_adaptive_method_closes_at_its_initial_duty_and_the_paper_s_rows_start_at_random(make_offline_params):
    import jax
    import jax.numpy as jnp

    from koopjax.control.factory import controller_from_config

    c = _grasp_config()
    assert c.mpc.initial_duty is None and c.mpc.initial_steps == 5             # Alg. 1 as in the paper
    assert (c.adaptive.mpc.initial_steps, c.adaptive.mpc.initial_duty) == (3, 0.30)
    ref = np.full((21, 9), -95.0)

    def first_inputs(method):
        ctrl = controller_from_config(c, method, ref, initial_params=make_offline_params())
        s, out = ctrl.init(jax.random.PRNGKey(7)), []
        for _ in range(4):
            s, u, info = ctrl.step(s, jnp.full((9,), -100.0))
            out.append((np.asarray(u), bool(info.initial_phase)))
        return out

    adaptive = first_inputs("adaptive_acd_edmd")
    assert [phase for _, phase in adaptive] == [True, True, True, False]
    np.testing.assert_allclose(np.array([u for u, _ in adaptive[:3]]), 0.30, rtol=1e-6)
    offline = first_inputs("offline_acd_edmd")
    assert [phase for _, phase in offline] == [True] * 4
    assert np.std(np.array([u for u, _ in offline])) > 0.005                   # random, as in Alg. 1


@pytest.mark.parametrize("rig", ["rig", "emulated"])
def test_every_controller_setting_can_be_set_from_the_rig_config_s_command_line(rig):
    from koopjax.config import apply_overrides, load_config
    from koopjax.control.factory import merged_config

    c = load_config(rig)
    as_is = merged_config(c.controller)
    grasp = _grasp_config()
    for block in ("mpc", "adaptive", "reference", "edmd", "sindy", "offline"):   # defaults: the grasp config's
        assert as_is[block].to_dict() == grasp[block].to_dict(), block
    apply_overrides(c, ["--config.controller.adaptive.mpc.initial_duty=None", "--config.controller.mpc.horizon=4",
                        "--config.controller.reference.kind=waypoints"])
    m = merged_config(c.controller)
    assert m.adaptive.mpc.initial_duty is None and m.adaptive.mpc.initial_steps == 3   # the rest of the block kept
    assert m.mpc.horizon == 4 and m.mpc.n_t == grasp.mpc.n_t and m.reference.kind == "waypoints"
    assert m.adaptive.reference.plates.to_dict() == grasp.adaptive.reference.plates.to_dict()
    with pytest.raises(ConfigError, match="controller.adaptive.mpc.initial_dutty"):
        apply_overrides(c, ["--config.controller.adaptive.mpc.initial_dutty=0.3"])


def test_a_partial_nested_block_changes_only_its_keys():
    from koopjax.control.factory import merged_config

    c = ml_collections.ConfigDict(dict(name="mpc", method="adaptive_acd_edmd", adaptive=dict(
        mpc=dict(initial_duty=None), reference=dict(plates={}))))
    m, grasp = merged_config(c), _grasp_config()
    assert m.adaptive.mpc.initial_duty is None
    rest = {k: v for k, v in grasp.adaptive.mpc.items() if k != "initial_duty"}
    assert {k: m.adaptive.mpc[k] for k in rest} == rest            # initial_steps 3 etc. kept
    assert m.adaptive.ridge == grasp.adaptive.ridge
    assert not m.adaptive.reference.plates                          # a plates entry replaces the whole map
    assert m.adaptive.reference.schedule_duties == grasp.adaptive.reference.schedule_duties
    c.adaptive.mpc.horizn = 4
    with pytest.raises(ConfigError, match=r"unknown key adaptive\.mpc\.horizn"):
        merged_config(c)


def test_unknown_adaptive_mpc_key_and_missing_prior_are_config_errors(make_offline_params):
    from koopjax.control.factory import controller_from_config

    c = _grasp_config()
    c.adaptive.mpc.horizn = 4
    with pytest.raises(ConfigError, match="adaptive.mpc.horizn"):
        controller_from_config(c, "adaptive_acd_edmd", np.zeros((10, 9)), initial_params=make_offline_params())
    with pytest.raises(ConfigError, match="initial_params"):
        controller_from_config(_grasp_config(), "adaptive_acd_edmd", np.zeros((10, 9)))
    c = _rig_controller_config()
    c.method = "adaptive_acd_edmd"
    with pytest.raises(ConfigError, match="needs a model fitted offline: set controller.prior_data"):
        make_controller(c)


@pytest.mark.parametrize("method", ["adaptive_acd_edmd", "offline_acd_edmd"])
def test_make_controller_fits_the_offline_model_on_logged_unloaded_sets(tmp_path, method):
    """The rig's path: unloaded sets logged in the dataset format -> the prior methods' controller."""
    from koopjax.control import offline
    from koopjax.control.factory import gripper_model_dictionary, merged_config, model_structure
    from koopjax.data.dataset import Dataset, Trial, read_dataset, write_dataset
    from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES

    rng = np.random.default_rng(5)
    trials = []
    for k, duty in enumerate([(0.22, 0.30), (0.30, 0.22), (0.34, 0.34)]):
        T = 20
        z = -100.0 + 60.0 * (np.asarray(duty) - 0.2)[[0, 1, 0]] * (1 - np.exp(-np.arange(T + 1) / 4.0))[:, None]
        X = np.tile([0.0, 60.0, -100.0], (T + 1, 3)).astype(float)
        X[:, 2::3] = z + rng.normal(scale=0.1, size=z.shape)
        U = np.vstack([np.tile(duty, (T, 1)), np.full((1, 2), np.nan)])
        trials.append(Trial(f"set_{k}", 0.5 * np.arange(T + 1), X, U, {}))
    path = write_dataset(tmp_path / "unloaded", Dataset(trials, STATE_NAMES, INPUT_NAMES, 0.5, {}, {}))
    c = _rig_controller_config()
    c.method = method
    c.prior_data = str(path)
    with pytest.warns(RuntimeWarning, match=r"fitted on \d+ pairs from 3 unloaded set\(s\) for 29 features; "
                                             r"record at least 290"):
        ctrl = make_controller(c)   # 3 short sets: enough for the test, too few for a rig
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    for k in range(6):
        s, u, info = step(s, jnp.asarray(trials[0].X[k], jnp.float32))
        assert np.all(np.asarray(u) >= 0.20) and np.all(np.asarray(u) <= 0.35)
    # Its model is the offline fit of those sets (the adaptive one has refitted from it since).
    config = merged_config(c)
    fit = offline.fit_offline_model(config, offline.dataset_pairs(read_dataset(path), int(config.offline.filter_window)),
                                    gripper_model_dictionary(config), structure=model_structure(config, method))
    start = offline.initial_params(config, method, fit)
    if method == "offline_acd_edmd":
        np.testing.assert_allclose(np.asarray(s.params.model.readout), np.asarray(start.model.readout), rtol=1e-5)
    else:
        np.testing.assert_allclose(np.asarray(s.params.prior), np.asarray(start.prior), rtol=1e-5)
    c.prior_data = str(tmp_path / "missing")
    with pytest.raises(Exception, match="missing"):
        make_controller(c)


@pytest.mark.parametrize("estimator", ["prior", "recursive"])
def test_adaptive_refit_is_the_ridge_toward_its_anchor(x64, estimator, make_offline_params):
    """One step's refit against a float64 NumPy solve of ``min |Psi K - Y|^2/M + lam |K - K0|^2``.

    ``K0`` is the offline model (``prior``) or the model of the step before (``recursive``).
    """
    from koopjax.control.factory import controller_from_config
    from koopjax.online.buffer import buffer_window

    c = _grasp_config()
    c.dtype = "float64"
    c.adaptive.ridge = 0.7
    c.adaptive.estimator = estimator
    c.adaptive.structured = False  # the oracle below is the unconstrained solve (structured: tests/core/test_structure.py)
    c.adaptive.mpc.iterations = 3
    prior = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating)
                                   else a, make_offline_params())
    ctrl = controller_from_config(c, "adaptive_acd_edmd", np.full((30, 9), -90.0), initial_params=prior)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(1)
    x = np.tile([0.0, 60.0, -100.0], 3)
    for _ in range(7):
        before = s.params
        s, u, info = step(s, jnp.asarray(x + rng.normal(size=9)))
    window = buffer_window(s.buffer, int(c.adaptive.mpc.n_t))
    d = prior.model.dictionary
    Psi = np.asarray(jax.vmap(d.lift)(window.X, window.U))
    Y = np.asarray(d.normalize_state(window.X_next))
    w = np.asarray(window.weights)
    K0 = np.asarray(prior.prior if estimator == "prior" else before.model.readout)
    if estimator == "recursive":  # it has moved away from the offline model by now
        assert np.max(np.abs(K0 - np.asarray(prior.prior))) > 1e-3
    G = (Psi * w[:, None]).T @ Psi / w.sum() + 0.7 * np.eye(Psi.shape[1])
    K = K0 + np.linalg.solve(G, (Psi * w[:, None]).T @ (Y - Psi @ K0) / w.sum())
    assert not bool(info.refit_skipped)
    np.testing.assert_allclose(np.asarray(s.params.model.readout), K, rtol=1e-8, atol=1e-10)
    if estimator == "prior":
        np.testing.assert_array_equal(np.asarray(s.params.prior), K0)  # the anchor never moves
    assert step._cache_size() == 1


@pytest.mark.parametrize("kind", ["bayesian", "gated", "kalman"])
def test_gated_and_kalman_adaptive_controllers_start_from_the_offline_fit(kind):
    from koopjax.control.factory import (adaptive_initial_params, controller_from_config, estimator_for,
                                         gripper_model_dictionary)
    from koopjax.estimators.adaptive import fit_prior
    from koopjax.estimators.edmd import fit_edmd

    c = _grasp_config()
    c.adaptive.estimator = kind
    c.adaptive.ridge = 1.0
    c.adaptive.prior_weight = 0.1
    c.adaptive.structured = True
    with pytest.raises(ConfigError, match="adaptive.structured is for the prior and recursive"):
        estimator_for(c, "adaptive_acd_edmd", prior_model=object(), offline_prior=object())
    c.adaptive.structured = False
    d = gripper_model_dictionary(c)
    rng = np.random.default_rng(2)
    X = np.tile([0.0, 60.0, -100.0], 3) + rng.normal(scale=5.0, size=(200, 9))
    U = rng.uniform(0.2, 0.35, size=(200, 2))
    Xn = X + rng.normal(scale=0.5, size=X.shape)
    model, prior = fit_edmd(d, X, U, Xn, ridge=1e-6), fit_prior(d, X, U, Xn, ridge=1e-6)
    params = adaptive_initial_params(c, model, prior)
    np.testing.assert_allclose(np.asarray(params.model.readout), np.asarray(model.readout), rtol=1e-5, atol=1e-6)
    with pytest.raises(ConfigError, match="GaussianPrior"):
        controller_from_config(c, "adaptive_acd_edmd", np.zeros((20, 9)), initial_params=params)
    ctrl = controller_from_config(c, "adaptive_acd_edmd", np.full((20, 9), -90.0), initial_params=params,
                                  offline_prior=prior)
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    for k in range(8):
        s, u, info = step(s, jnp.asarray(X[k], jnp.float32))
        assert np.all(np.asarray(u) >= 0.20) and np.all(np.asarray(u) <= 0.35)
    assert not bool(info.refit_skipped) and not bool(info.nonfinite_model)
    # The online updates moved the model away from its offline start.
    assert np.max(np.abs(np.asarray(s.params.model.readout) - np.asarray(model.readout))) > 1e-6
    assert step._cache_size() == 1


def test_structured_adaptive_controller_keeps_each_board_on_its_fingers():
    """With adaptive.structured, every refit leaves board 2's features out of fingers 1 and 3 (and vice versa)."""
    from koopjax.control.factory import adaptive_initial_params, controller_from_config, gripper_model_dictionary
    from koopjax.dictionaries.structure import finger_structure, structure_groups
    from koopjax.estimators.edmd import fit_edmd

    c = _grasp_config()
    c.adaptive.structured = True  # the grasp config's default is unstructured (README, Table III)
    d = gripper_model_dictionary(c)
    rng = np.random.default_rng(4)
    X = np.tile([0.0, 60.0, -100.0], 3) + rng.normal(scale=5.0, size=(200, 9))
    U = rng.uniform(0.2, 0.35, size=(200, 2))
    Xn = X + rng.normal(scale=0.5, size=X.shape)
    structure = finger_structure(((1, 3), (2,)))
    model = fit_edmd(d, X, U, Xn, ridge=1e-6, structure=structure)
    ctrl = controller_from_config(c, "adaptive_acd_edmd", np.full((20, 9), -90.0),
                                  initial_params=adaptive_initial_params(c, model))
    step = jax.jit(ctrl.step)
    s = ctrl.init(jax.random.PRNGKey(0))
    for k in range(10):
        s, u, info = step(s, jnp.asarray(X[k], jnp.float32))
    masks, groups = structure_groups(d.spec, structure)
    W = np.asarray(s.params.model.readout)
    assert np.max(np.abs(W - np.asarray(model.readout))) > 1e-6  # it did adapt
    for mask, cols in zip(masks, groups):
        assert np.all(W[np.ix_(mask == 0, cols)] == 0)
    assert step._cache_size() == 1


def test_prior_data_may_be_a_directory_of_runs(tmp_path):
    """Each `koopjax run` writes its own dataset; a directory of them is merged."""
    from koopjax.control.offline import PriorDataNote, read_unloaded_sets
    from koopjax.data.dataset import Dataset, Trial, write_dataset
    from koopjax.errors import DataError
    from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES

    X = np.tile([0.0, 60.0, -100.0], (5, 3)).astype(float)
    U = np.vstack([np.full((4, 2), 0.25), np.full((1, 2), np.nan)])
    for k in range(2):
        write_dataset(tmp_path / "runs" / f"run_{k}", Dataset([Trial("trial_00", 0.5 * np.arange(5), X, U, {})],
                                                              STATE_NAMES, INPUT_NAMES, 0.5, {}, {}))
    with pytest.warns(PriorDataNote, match=r"prior data .*runs: 2 runs, 2 trials, 8 pairs$"):
        ds = read_unloaded_sets(tmp_path / "runs")
    assert [t.name for t in ds.trials] == ["run_0/trial_00", "run_1/trial_00"]
    with pytest.raises(DataError, match="no logged dataset"):
        read_unloaded_sets(tmp_path / "nothing")
    # A grasp run logged into the same folder (an object in the grasp) is refused by name,
    # not fitted into the "unloaded" prior.
    write_dataset(tmp_path / "runs" / "run_2", Dataset([Trial("trial_00", 0.5 * np.arange(5), X, U,
                                                              {"loaded": True, "object": 3})],
                                                       STATE_NAMES, INPUT_NAMES, 0.5, {}, {}))
    with pytest.raises(DataError, match=r"1 loaded trial\(s\) .*: run_2/trial_00\. The prior"):
        read_unloaded_sets(tmp_path / "runs")


def test_prior_data_says_what_it_merged_and_leaves_the_sets_a_fault_stopped_out(tmp_path):
    """One note per read names the runs, trials and pairs merged and what was skipped; run.json
    says how each run ended: a set a fault stopped is left out, one an interrupt cut short kept
    (and said so), an older log without the end fields taken as complete."""
    import json
    import warnings

    from koopjax.control.offline import PriorDataNote, read_unloaded_sets
    from koopjax.data.dataset import Dataset, Trial, write_dataset
    from koopjax.errors import DataError
    from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES

    def run(name, rows, **end):
        X = np.tile([0.0, 60.0, -100.0], (rows, 3)).astype(float)
        U = np.vstack([np.full((rows - 1, 2), 0.25), np.full((1, 2), np.nan)])
        write_dataset(root / name, Dataset([Trial("trial_00", 0.5 * np.arange(rows), X, U,
                                                  {"loaded": False, "object": None})],
                                           STATE_NAMES, INPUT_NAMES, 0.5, {}, {}))
        (root / name / "run.json").write_text(json.dumps({"plant": "emulated", "config": {}, **end}))

    root = tmp_path / "unloaded"
    run("run_0", 9, trials=[{"trial": "trial_00", "rows": 9, "deadline_misses": 0, "lift": None}], exit_code=0,
        ended_by=None)
    run("run_1", 9)                                               # older: no end fields
    run("run_2", 4, trials=[{"trial": "trial_00", "rows": 4, "fault": "interrupted (SIGINT) at step 3",
                             "unconfirmed_stops": []}], exit_code=130, ended_by=None)
    run("run_3", 6, trials=[{"trial": "trial_00", "rows": 6, "fault": "HardwareError at step 5: board 1: no reply",
                             "unconfirmed_stops": []}], exit_code=1, ended_by=None)
    (root / "run_4").mkdir()                                      # a run that logged nothing
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = read_unloaded_sets(root)
    notes = [str(w.message) for w in caught if w.category is PriorDataNote]
    assert len(caught) == len(notes) == 1
    assert notes[0] == (f"offline fit: prior data {root}: 3 runs, 3 trials, 19 pairs; skipped: run_4 (no "
                        "dataset.json), run_3/trial_00 (ended on a fault: HardwareError at step 5: board 1: no reply); "
                        "kept though interrupted (a constant-duty set cut short: its early response): run_2/trial_00 "
                        "(3 pairs, interrupted (SIGINT) at step 3); controller.prior_interrupted='drop' leaves them "
                        "out")
    assert [t.name for t in ds.trials] == ["run_0/trial_00", "run_1/trial_00", "run_2/trial_00"]
    assert ds.trial("run_2/trial_00").metadata["fault"] == "interrupted (SIGINT) at step 3"
    with pytest.warns(PriorDataNote, match=r"run_2: 1 trial, 3 pairs; kept though interrupted"):
        read_unloaded_sets(root / "run_2")                        # one run's folder: its own run.json
    with pytest.raises(DataError, match=r"every trial at .*run_3 ended on a fault or was dropped as interrupted "
                                        r"\(run.json\): trial_00 \(HardwareError at step 5"):
        read_unloaded_sets(root / "run_3")
    # the switch: interrupted sets dropped, and said so
    with pytest.warns(PriorDataNote) as dropped:
        ds = read_unloaded_sets(root, interrupted="drop")
    assert [t.name for t in ds.trials] == ["run_0/trial_00", "run_1/trial_00"]
    assert "run_2/trial_00 (interrupted, dropped: interrupted (SIGINT) at step 3)" in str(dropped[0].message)
    assert "kept though interrupted" not in str(dropped[0].message)
    with pytest.raises(ConfigError, match=r"interrupted='drop ' \(controller.prior_interrupted\): choose 'keep' "
                                          r"or 'drop'"):
        read_unloaded_sets(root, interrupted="drop ")


def test_offline_fit_takes_its_own_tolerance_and_ridge():
    """`offline.ridge` / `offline.rcond` reach the offline fit (default rule: rcond None, ridge 0)."""
    from koopjax.control import offline
    from koopjax.control.factory import gripper_model_dictionary
    from koopjax.estimators.edmd import fit_edmd

    c = _grasp_config()
    assert c.offline.ridge == 0.0 and c.offline.rcond is None
    d = gripper_model_dictionary(c)
    rng = np.random.default_rng(6)
    X = np.tile([0.0, 60.0, -100.0], 3) + rng.normal(scale=5.0, size=(120, 9))
    U = rng.uniform(0.2, 0.35, size=(120, 2))
    Xn = X + rng.normal(scale=0.5, size=X.shape)
    pairs = (X, U, Xn, np.vstack([U[1:], U[-1:]]))
    for ridge, rcond in ((0.0, None), (1e-3, 1e-6)):
        c.offline.ridge, c.offline.rcond = ridge, rcond
        fit = offline.fit_offline_model(c, pairs, d)
        ref = fit_edmd(d, *pairs, rcond=rcond, ridge=ridge)
        np.testing.assert_allclose(np.asarray(fit.model.readout), np.asarray(ref.readout), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(np.asarray(fit.prior.readout), np.asarray(ref.readout), rtol=1e-4, atol=1e-6)


def test_the_offline_fit_explains_its_rank_loss_once_and_passes_other_tolerances_through():
    """Constant-duty sets: the default tolerance's truncation is by design and says so, once."""
    import warnings

    from koopjax.control import offline
    from koopjax.control.factory import gripper_model_dictionary
    from koopjax.errors import RankWarning

    c = _grasp_config()
    d = gripper_model_dictionary(c)
    rng = np.random.default_rng(8)
    X, U = [], []
    for duty in ((0.22, 0.30), (0.30, 0.22), (0.34, 0.34)):       # each set holds both boards at one duty
        z = -100.0 + 60.0 * (np.asarray(duty) - 0.2)[[0, 1, 0]] * (1 - np.exp(-np.arange(21) / 4.0))[:, None]
        x = np.tile([0.0, 60.0, -100.0], (21, 3)).astype(float)
        x[:, 2::3] = z + rng.normal(scale=0.1, size=z.shape)
        X.append(x)
        U.append(np.tile(duty, (21, 1)))
    pairs = (np.vstack([x[:-1] for x in X]), np.vstack([u[:-1] for u in U]),
             np.vstack([x[1:] for x in X]), np.vstack([u[1:] for u in U]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = offline.fit_offline_model(c, pairs, d)
    ranks = [w for w in caught if issubclass(w.category, RankWarning)]
    assert len(ranks) == 1 and "on purpose" in str(ranks[0].message) and "offline.rcond" in str(ranks[0].message)
    assert f"kept rank {int(fit.model.rank)} of {d.dim}" in str(ranks[0].message) and int(fit.model.rank) < d.dim
    c.offline.rcond = 1e-2                              # a user's own tolerance: the fits' own reports
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        offline.fit_offline_model(c, pairs, d)
    ranks = [str(w.message) for w in caught if issubclass(w.category, RankWarning)]
    assert ranks and all(m.startswith("fit_edmd:") for m in ranks)


def test_make_controller_refuses_an_unknown_plate():
    with pytest.raises(ConfigError, match="unknown plate 'foo'"):
        make_controller(None, plate="foo")


@pytest.mark.parametrize("key, value, match", [
    ("adaptive.structured", True, "adaptive.structured is for the prior and recursive"),
    ("adaptive.mpc.rate_limit", 2.0, "adaptive.mpc.rate_limit must be 0"),
    ("adaptive.mpc.initial_duty", 0.5, "adaptive.mpc.initial_duty must be None"),
    ("adaptive.mpc.contact_lag_mm", 2.0, "contact_lag_mm and adaptive.mpc.indentation_mm"),
])
def test_a_bad_controller_setting_fails_before_anything_is_simulated(tmp_path, monkeypatch, key, value, match):
    from koopjax.evaluation import grasping

    c = _grasp_config()
    c.adaptive.estimator = "gated"
    c.adaptive.structured = False
    block, name = key.rsplit(".", 1)
    node = c
    for part in block.split("."):
        node = node[part]
    node[name] = value

    def _simulated(*args, **kwargs):
        raise AssertionError("the grasp experiment simulated before checking its controller settings")

    monkeypatch.setattr(grasping, "build_references", _simulated)
    monkeypatch.setattr(grasping, "offline_fits", _simulated)
    with pytest.raises(ConfigError, match=match):
        grasping.run_grasp_experiment(c, tmp_path / "grasp")


def test_a_setting_the_adaptive_method_does_not_read_is_named():
    from koopjax.config import load_config
    from koopjax.control.factory import merged_config, unused_settings

    assert unused_settings(_grasp_config(), "adaptive_acd_edmd", "asymmetric") == []
    c = load_config("grasp", ["--config.mpc.horizon=4", "--config.reference.schedule_duties=(0.22,0.22,0.30)"])
    assert unused_settings(c, "adaptive_acd_edmd", "symmetric") == [
        ("mpc.horizon", "adaptive.mpc.horizon"), ("reference.schedule_duties", "adaptive.reference.schedule_duties")]
    # on the asymmetric plate the adaptive reference's plate entry is what is read
    assert unused_settings(c, "adaptive_acd_edmd", "asymmetric")[1] == (
        "reference.schedule_duties", "adaptive.reference.plates.asymmetric.schedule_duties")
    assert unused_settings(c, "online_acd_edmd", "asymmetric") == []   # the paper's rows read mpc, reference
    c = load_config("grasp", ["--config.adaptive.mpc.horizon=4", "--config.mpc.horizon=4"])
    assert unused_settings(c, "adaptive_acd_edmd", "symmetric") == []  # the key that is read changed too
    rig = load_config("configs/rig.py", ["--config.controller.mpc.horizon=4"])
    assert unused_settings(merged_config(rig.controller), "adaptive_acd_edmd", "symmetric") == [
        ("mpc.horizon", "adaptive.mpc.horizon")]


def test_grasp_and_the_rig_factory_warn_of_a_setting_that_is_not_read(tmp_path, monkeypatch):
    from koopjax.config import load_config
    from koopjax.control.factory import merged_config, warn_unused_settings
    from koopjax.errors import UnusedSettingWarning
    from koopjax.evaluation import grasping

    c = _grasp_config()
    c.mpc.horizon = 4
    c.methods = ("online_acd_edmd", "adaptive_acd_edmd")

    def _stop(*args, **kwargs):
        raise RuntimeError("stop after the checks")

    monkeypatch.setattr(grasping, "build_references", _stop)
    with pytest.warns(UnusedSettingWarning, match=r"mpc.horizon is set, but adaptive_acd_edmd reads "
                                                  r"adaptive.mpc.horizon \(= 3\)"):
        with pytest.raises(RuntimeError, match="stop after the checks"):
            grasping.run_grasp_experiment(c, tmp_path / "grasp")
    rig = load_config("configs/rig.py", ["--config.controller.reference.schedule_duties=(0.22,0.22,0.30)"])
    with pytest.warns(UnusedSettingWarning, match=r"controller.reference.schedule_duties is set, but adaptive_acd_edmd "
                                                  r"reads controller.adaptive.reference.plates.asymmetric"
                                                  r".schedule_duties on the asymmetric plate"):
        msgs = warn_unused_settings(merged_config(rig.controller), "adaptive_acd_edmd", ("asymmetric",),
                                    prefix="controller.")
    assert len(msgs) == 1 and "--config.controller.adaptive.reference.plates.asymmetric.schedule_duties=" in msgs[0]


def test_the_installed_command_prints_koopjax_warnings_in_one_line(monkeypatch, capsys):
    import warnings

    from koopjax.cli import main as cli
    from koopjax.errors import UnusedSettingWarning

    passed_on = []
    monkeypatch.setattr(warnings, "showwarning", lambda message, category, *rest: passed_on.append(category))
    cli._one_line_warnings("grasp")
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.warn_explicit("mpc.horizon is set", UnusedSettingWarning, "x.py", 1)
        warnings.warn_explicit("another library's", UserWarning, "y.py", 2)
    assert capsys.readouterr().err == "koopjax grasp: warning: mpc.horizon is set\n"
    assert passed_on == [UserWarning]   # other warnings keep Python's format


def test_the_rig_config_s_prior_interrupted_key_reaches_the_prior_reader(monkeypatch):
    from koopjax.control import offline

    seen = {}

    def reader(path, *, interrupted="keep"):
        seen.update(path=path, interrupted=interrupted)
        raise RuntimeError("read")

    monkeypatch.setattr(offline, "read_unloaded_sets", reader)
    c = _rig_controller_config()
    c.method, c.prior_data, c.prior_interrupted = "adaptive_acd_edmd", "/runs/unloaded", "drop"
    with pytest.raises(RuntimeError, match="read"):
        make_controller(c)
    assert seen == {"path": "/runs/unloaded", "interrupted": "drop"}
