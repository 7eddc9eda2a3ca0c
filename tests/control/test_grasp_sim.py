"""Closed loop on the MuJoCo simulator (one short trial) and the grasp table writer."""

from __future__ import annotations

import json

import numpy as np
import scipy.stats
import pytest

from koopjax.config import load_config
from koopjax.data.dataset import Dataset, read_dataset, write_dataset
from koopjax.evaluation import grasping
from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES, GraspOutcome

mujoco = pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def small_config():
    c = load_config("grasp")
    c.steps = 8
    c.mpc.initial_steps = 5
    c.mpc.iterations = 20
    c.objects = (1,)
    c.plates = ("symmetric",)
    c.trials = 1
    return c


def test_one_short_trial_on_the_simulator(small_config, tmp_path):
    from koopjax.plants.sim import GripperSim

    c = small_config
    sim = GripperSim(grasping.sim_params(c))
    reference = grasping.build_reference(sim, "symmetric", c)
    assert reference.shape == (c.steps + 1, 9) and np.all(np.isfinite(reference))
    # Free space: the schedule raises every tip (pressurised fingers bend up toward the plate).
    assert np.all(reference[-1, [2, 5, 8]] > reference[0, [2, 5, 8]] + 1.0)
    runner = grasping.build_method(c, "online_acd_edmd", c.steps + 1)
    log = grasping.run_grasp_trial(sim, runner, c, "symmetric", 1, 0, reference)
    # Another plate swaps the reference array only: the compiled step is reused (one trace).
    other = grasping.build_reference(sim, "asymmetric", c)
    grasping.run_grasp_trial(sim, runner, c, "asymmetric", 2, 0, other)
    assert runner.step._cache_size() == 1
    sim.close()
    U = log.trial.U[:-1]
    assert U.shape == (c.steps, 2)
    assert np.all(np.isfinite(U)) and np.all(U >= c.mpc.u_min - 1e-6) and np.all(U <= c.mpc.u_max + 1e-6)
    assert log.flags["initial_phase"].tolist() == [True] * 5 + [False] * (c.steps - 5)
    # After the random phase the MPC ran on a finite refit model (no safe-input fallbacks).
    assert not log.flags["nonfinite_model"].any()
    assert isinstance(log.outcome, GraspOutcome)
    assert log.tips_true.shape == (c.steps + 1, 9)
    # The trial round-trips through the dataset format.
    ds = Dataset([log.trial], STATE_NAMES, INPUT_NAMES, 0.5, {}, {"source": "test"})
    back = read_dataset(write_dataset(tmp_path / "ds", ds)).trials[0]
    np.testing.assert_allclose(back.U[:-1], U, rtol=1e-6)
    assert back.metadata["grasp"]["reason"] == log.outcome.reason


def test_adaptive_method_runs_at_smoke_size_anchored_to_the_offline_model(small_config):
    from koopjax.plants.sim import GripperSim

    c = small_config.copy_and_resolve_references()
    c.offline.n_sets, c.offline.duration_s = 4, 8.0
    c.adaptive.mpc.trust_radius, c.adaptive.mpc.rate_limit = 0.2, 0.15
    sim = GripperSim(grasping.sim_params(c))
    reference = grasping.build_reference(sim, "symmetric", c)
    models = {"symmetric": grasping.fit_offline_model(c, "symmetric", grasping.gripper_model_dictionary(c))}
    runner = grasping.build_method(c, "adaptive_acd_edmd", c.steps + 1, models)
    log = grasping.run_grasp_trial(sim, runner, c, "symmetric", 1, 0, reference)
    log2 = grasping.run_grasp_trial(sim, runner, c, "symmetric", 1, 1, reference)
    sim.close()
    assert runner.step._cache_size() == 1  # a second trial (new seed, new prior arrays) reuses the compile
    U = log.trial.U[:-1]
    assert np.all(np.isfinite(U)) and np.all(U >= c.mpc.u_min - 1e-6) and np.all(U <= c.mpc.u_max + 1e-6)
    mpc_phase = ~log.flags["initial_phase"]
    M = c.adaptive.mpc.initial_steps   # its own closing: a fixed duty, not Alg. 1's random inputs
    assert mpc_phase.sum() == c.steps - M
    np.testing.assert_allclose(U[:M], c.adaptive.mpc.initial_duty, rtol=1e-6)
    # It refits (unlike the offline model) on a finite model at every MPC step.
    assert not log.flags["refit_skipped"][mpc_phase & ~log.flags["held_input"]].any()
    assert not log.flags["nonfinite_model"].any()
    # The rate limit holds on the applied duties from the first MPC step on.
    rate = np.abs(np.diff(U, axis=0))[mpc_phase[1:]] / (c.mpc.u_max - c.mpc.u_min)
    assert np.all(rate <= 0.15 + 1e-5)
    assert isinstance(log2.outcome, GraspOutcome)


def test_open_loop_plays_the_schedule(small_config):
    from koopjax.plants.sim import GripperSim

    c = small_config
    sim = GripperSim(grasping.sim_params(c))
    runner = grasping.build_method(c, "open_loop", c.steps + 1)
    log = grasping.run_grasp_trial(sim, runner, c, "symmetric", 1, 0, np.zeros((c.steps + 1, 9)))
    sim.close()
    np.testing.assert_allclose(log.trial.U[:-1], grasping.schedule(c), atol=1e-12)


def test_each_method_tracks_its_own_reference_block(small_config):
    from koopjax.plants.sim import GripperSim

    c = small_config.copy_and_resolve_references()
    c.adaptive.reference.schedule_duties = (0.22, 0.22, 0.26)
    sim = GripperSim(grasping.sim_params(c))
    refs = grasping.build_references(sim, c, ["online_acd_edmd", "offline_acd_edmd", "adaptive_acd_edmd"])
    shared = grasping.build_reference(sim, "symmetric", c)
    c_low = c.copy_and_resolve_references()
    c_low.reference.schedule_duties = (0.22, 0.22, 0.26)
    low = grasping.build_reference(sim, "symmetric", c_low)
    sim.close()
    assert refs["online_acd_edmd"] is refs["offline_acd_edmd"]     # one block, built once
    np.testing.assert_array_equal(refs["online_acd_edmd"]["symmetric"], shared)
    np.testing.assert_array_equal(refs["adaptive_acd_edmd"]["symmetric"], low)
    # A lower final duty bends the free fingers less: the adaptive method's tips stop short.
    assert np.all(low[-1, [2, 5, 8]] < shared[-1, [2, 5, 8]] - 0.2)
    with pytest.raises(grasping.ConfigError, match=r"no desired trajectory for method\(s\) \['online_sindy'\]"):
        grasping.run_grasp_trials(c, {"online_sindy": None}, refs)


def test_a_plate_entry_changes_that_plate_s_trajectory_and_open_loop(small_config):
    import ml_collections

    from koopjax.plants.sim import GripperSim

    c = small_config.copy_and_resolve_references()
    c.plates, c.steps = ("symmetric", "asymmetric"), 14     # 7 s: past the schedule's last waypoint (6 s)
    c.adaptive.reference.schedule_duties = (0.22, 0.22, 0.29)
    c.adaptive.reference.plates = ml_collections.ConfigDict(
        {"asymmetric": {"schedule_duties": ((0.22, 0.22), (0.22, 0.22), (0.26, 0.29))}})
    c.reference.plates = ml_collections.ConfigDict({"asymmetric": {"schedule_duties": (0.22, 0.22, 0.26)}})
    sim = GripperSim(grasping.sim_params(c))
    refs = grasping.build_references(sim, c, ["adaptive_acd_edmd"])["adaptive_acd_edmd"]
    flat = c.copy_and_resolve_references()
    flat.adaptive.reference.plates = ml_collections.ConfigDict()
    flat_refs = grasping.build_references(sim, flat, ["adaptive_acd_edmd"])["adaptive_acd_edmd"]
    runner = grasping.build_method(c, "open_loop", c.steps + 1)
    log = grasping.run_grasp_trial(sim, runner, c, "asymmetric", 1, 0, np.zeros((c.steps + 1, 9)))
    sim.close()
    np.testing.assert_array_equal(refs["symmetric"], flat_refs["symmetric"])   # the other plate is untouched
    # Board 1 (fingers 1 and 3) pressed less on the asymmetric plate: their tips stop short, finger 2's not.
    dz = refs["asymmetric"][-1, [2, 5, 8]] - flat_refs["asymmetric"][-1, [2, 5, 8]]
    assert dz[0] < -0.2 and dz[2] < -0.2 and abs(dz[1]) < 0.05
    # The open loop plays its own block's entry for the plate it runs on.
    np.testing.assert_allclose(log.trial.U[:-1], grasping.schedule(c, plate="asymmetric"), atol=1e-12)
    assert np.allclose(log.trial.U[-2], 0.26) and not np.allclose(grasping.schedule(c)[-1], 0.26)


def _fake_log(method, plate, obj, success):
    from koopjax.data.dataset import Trial

    trial = Trial("x", np.zeros(2), np.zeros((2, 9)), np.zeros((2, 2)),
                  {"plate": plate, "object": obj})
    return grasping.GraspTrialLog(method, trial, None, None, {}, GraspOutcome(success, 0.0, 0.0, ""), None)


def test_success_table_counts_and_places_paper_numbers(small_config, tmp_path):
    c = small_config.copy_and_resolve_references()
    c.objects, c.plates, c.trials = (1, 2), ("symmetric", "asymmetric"), 2
    c.methods = ("online_acd_edmd",)
    ref = {"table_III_grasp_success_rate": {"objects": [1, 2], "symmetric": [1.0, 0.5], "asymmetric": [0.9, 0.8]}}
    (tmp_path / "paper.json").write_text(json.dumps(ref))
    c.paper_reference = str(tmp_path / "paper.json")
    logs = [_fake_log("online_acd_edmd", "symmetric", 1, True), _fake_log("online_acd_edmd", "symmetric", 1, False),
            _fake_log("online_acd_edmd", "symmetric", 2, True), _fake_log("online_acd_edmd", "symmetric", 2, True),
            _fake_log("online_acd_edmd", "asymmetric", 1, False), _fake_log("online_acd_edmd", "asymmetric", 1, False)]
    table = grasping.success_table(logs, c)
    assert table["methods"]["online_acd_edmd"]["symmetric"] == [0.5, 1.0]
    assert table["methods"]["online_acd_edmd"]["asymmetric"] == [0.0, None]
    assert table["paper"] == {"symmetric": [1.0, 0.5], "asymmetric": [0.9, 0.8]}
    md = grasping.table_markdown(table, {"online_sindy": "not merged"})
    assert "| 50 % | 100 % |" in md and "n/a" in md and "not run" in md
    assert "2 trial(s) per cell: a smoke run" in md                   # below SMOKE_TRIALS it says so
    assert "smoke run" not in grasping.table_markdown({**table, "trials": grasping.SMOKE_TRIALS})
    # How sure: counts and Wilson intervals per cell, Fisher against the paper's 10 real trials.
    assert table["counts"]["online_acd_edmd"]["symmetric"] == [[1, 2], [2, 2]]
    assert table["counts"]["online_acd_edmd"]["asymmetric"] == [[0, 2], None]
    np.testing.assert_allclose(table["intervals"]["online_acd_edmd"]["symmetric"][0],
                               scipy.stats.binomtest(1, 2).proportion_ci(method="wilson"), rtol=1e-12)
    assert table["vs_paper"]["online_acd_edmd"]["asymmetric"][0] == pytest.approx(
        scipy.stats.fisher_exact([[0, 2], [9, 1]])[1])
    assert "## How sure these numbers are" in md and "| online ACD-EDMD MPC (ours, Alg. 1) | asymmetric | 1 | 0 of 2 | 9 of 10 |" in md


def test_success_table_pairs_methods_on_the_same_trials(small_config):
    c = small_config.copy_and_resolve_references()
    c.objects, c.plates, c.trials = (1,), ("symmetric",), 4
    c.methods = ("online_acd_edmd", "open_loop")
    a, b = [True, True, True, False], [False, False, True, False]
    logs = []
    for repeat in (3, 2, 1, 0):   # logged out of order: paired by repeat, not by position
        for method, won in (("online_acd_edmd", a[repeat]), ("open_loop", b[repeat])):
            lg = _fake_log(method, "symmetric", 1, won)
            lg.trial.metadata["repeat"] = repeat
            logs.append(lg)
    table = grasping.success_table(logs, c)
    (pair,) = table["paired"]
    assert (pair["a"], pair["b"], pair["both"], pair["a_only"], pair["b_only"], pair["neither"]) == \
        ("online_acd_edmd", "open_loop", 1, 2, 0, 1)
    assert pair["p_value"] == pytest.approx(scipy.stats.binomtest(2, 2).pvalue)
    assert table["paper"]["symmetric"] == [1.0]     # the shipped paper reference: 10 of 10
    assert table["vs_paper"]["open_loop"]["symmetric"][0] == pytest.approx(scipy.stats.fisher_exact([[1, 3], [10, 0]])[1])
    with pytest.raises(ValueError, match="two open_loop logs of the same trial"):
        grasping.success_table(logs + [logs[1]], c)
    md = grasping.table_markdown(table)
    assert "| 1 | 2 | 0 | 1 | 0.5 |" in md and "| open loop (desired PWM schedule) | symmetric | 1 | 1 of 4 | 10 of 10 |" in md


def test_paper_reference_is_found_from_the_repo():
    path = grasping.find_paper_reference(None)
    if path is None:
        pytest.skip("no ../shared/paper_reference.json beside this checkout")
    ref = json.loads(path.read_text())["table_III_grasp_success_rate"]
    assert ref["objects"] == [1, 2, 3, 4, 5, 6]


def test_unknown_method_is_a_config_error(small_config):
    from koopjax.errors import ConfigError

    c = small_config.copy_and_resolve_references()
    c.methods = ("online_acd_edmd,magic",)
    with pytest.raises(ConfigError, match="magic"):
        grasping.method_names(c)


@pytest.mark.slow
def test_grasp_cli_quick(tmp_path):
    from koopjax.cli.main import main

    rc = main(["grasp", "--out", str(tmp_path), "--quick", "--config.objects=1", "--config.plates=symmetric"])
    assert rc == 0
    table = json.loads((tmp_path / "table.json").read_text())
    assert set(table["methods"]) == set(grasping.METHODS)
    for method in grasping.METHODS:
        assert read_dataset(tmp_path / "trials" / method).trials
    assert any((tmp_path / "plots").glob("*.png"))
