"""Mocap noise and occlusion statistics, determinism for a seed, interface contracts."""

import numpy as np
import pytest

from koopjax.errors import ConfigError, ShapeError
from koopjax.plants.batch import TrialSpec, run_trials
from koopjax.plants.sim import GripperSim, OcclusionProcess


@pytest.mark.parametrize("rate, burst", [(0.05, 1.0), (0.2, 4.0), (0.5, 10.0)])
def test_occlusion_process_rate_and_burst_length(rate, burst):
    proc = OcclusionProcess(4, rate, burst, np.random.default_rng(1))
    hidden = np.array([proc.sample() for _ in range(60_000)])
    assert hidden.mean() == pytest.approx(rate, abs=0.01)
    # mean run length of hidden samples (geometric with mean `burst`)
    runs = []
    for col in hidden.T:
        edges = np.diff(np.concatenate([[0], col.astype(int), [0]]))
        runs += list(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1))
    assert np.mean(runs) == pytest.approx(burst, rel=0.06)


def test_occlusion_rejects_bad_settings():
    with pytest.raises(ConfigError):
        OcclusionProcess(3, 1.0, 3.0, np.random.default_rng(0))
    with pytest.raises(ConfigError):
        OcclusionProcess(3, 0.1, 0.5, np.random.default_rng(0))


def test_sim_occlusion_makes_whole_markers_nan_at_the_rate():
    sim = GripperSim(occlusion_rate=0.25, mean_burst_samples=3.0)
    sim.reset(object_id=None, seed=3, descend=False)
    X = np.array([sim.observe().tips for _ in range(1500)]).reshape(-1, 3, 3)
    nan = np.isnan(X)
    assert np.all(nan.all(axis=2) == nan.any(axis=2))  # x, y, z of a marker vanish together
    assert nan[:, :, 0].mean() == pytest.approx(0.25, abs=0.04)


def test_noise_has_the_configured_std_and_truth_is_exposed():
    sim = GripperSim(noise_mm=0.5)
    sim.reset(object_id=None, seed=0, descend=False)
    err = np.array([(lambda o: o.tips - o.info["tips_true"])(sim.observe()) for _ in range(2000)])
    assert err.std() == pytest.approx(0.5, rel=0.05) and abs(err.mean()) < 0.03
    obs = sim.observe()
    assert obs.pressures.shape == (2,) and obs.info["pressures_true"].shape == (2,)


def _trace(sim, seed, object_id=1, n=6):
    obs = [sim.reset(object_id=object_id, seed=seed)]
    obs += [sim.step([0.2 + 0.02 * k, 0.35 - 0.02 * k]) for k in range(n)]
    return np.array([o.tips for o in obs]), np.array([o.pressures for o in obs])


def test_same_seed_same_trial_other_seed_other_noise():
    a = GripperSim(occlusion_rate=0.1)
    b = GripperSim(occlusion_rate=0.1)
    xa, pa = _trace(a, 5)
    xb, pb = _trace(b, 5)
    np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(pa, pb)
    xa2, _ = _trace(a, 5)  # a reused simulator resets completely
    np.testing.assert_array_equal(xa, xa2)
    xc, _ = _trace(a, 6)
    assert not np.allclose(xa, xc, equal_nan=True)


def test_threads_give_the_same_results_as_serial():
    specs = [TrialSpec(f"t{i}", np.full((4, 2), 0.3), object_id=1 + i % 2, seed=i, lift=True, hold_s=0.5)
             for i in range(4)]
    serial = run_trials(specs, threads=1)
    threaded = run_trials(specs, threads=2)
    for s, t in zip(serial, threaded):
        assert s.trial.name == t.trial.name
        np.testing.assert_array_equal(s.trial.X, t.trial.X)
        np.testing.assert_array_equal(s.pressures, t.pressures)
        assert s.outcome == t.outcome
    assert serial[0].trial.X.shape == (5, 9) and np.isnan(serial[0].trial.U[-1]).all()


def test_step_contract(sim):
    obs0 = sim.reset(object_id=2, seed=0)
    assert obs0.t == 0.0 and np.all(obs0.duty == 0.0)
    obs = sim.step(np.array([0.9, -1.0]))
    assert obs.t == pytest.approx(sim.sample_time)
    np.testing.assert_array_equal(obs.duty, [0.35, 0.20])  # clamped to the usable range
    obs = sim.step([np.nan, 0.3])
    np.testing.assert_array_equal(obs.duty, [0.20, 0.30])
    with pytest.raises(ShapeError):
        sim.step([0.3])
    with pytest.raises(ConfigError):
        sim.set_mode("inflate")
    with pytest.raises(ConfigError):
        sim.reset(object_id=99)
    with pytest.raises(ConfigError):
        sim.reset(plate="round")
    sim.safe_stop()
    sim.safe_stop()  # idempotent
    assert sim.modes == ["vent", "vent"]


def test_step_before_reset_is_an_error():
    with pytest.raises(ConfigError, match="reset"):
        GripperSim().step([0.3, 0.3])


def test_object_placement_is_where_reset_puts_the_object():
    """``object_placement`` is the one draw ``reset`` makes: scripts that select trials by
    placement (experiments/placement_probe.py) see the simulator's own offsets."""
    from koopjax.plants.sim import object_placement

    sim = GripperSim()
    for seed in (1, 2, 3):
        sim.reset(object_id=3, plate="asymmetric", seed=seed)
        xy, _ = object_placement(seed, sim.params)
        np.testing.assert_allclose(sim.object_position_mm()[:2], xy * 1000.0, atol=0.05)
    draws = np.array([object_placement(s, sim.params)[0] for s in range(2000)]) * 1000.0
    assert draws.std(0) == pytest.approx([sim.params.object_jitter_mm] * 2, rel=0.06)
