"""Pump and chamber model: deadband, saturation, modes and time constants against oracles."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from koopjax.plants.params import PneumaticParams, board_time_constants

PN = PneumaticParams()


def test_stall_pressure_deadband_and_saturation():
    d = np.array([0.0, PN.duty_deadband, 0.5 * (PN.duty_deadband + PN.duty_full_pressure), 0.9])
    p = PN.stall_pressure_kpa(d)
    np.testing.assert_allclose(p, [0.0, 0.0, 0.5 * PN.max_pressure_kpa, PN.max_pressure_kpa])
    assert np.all(np.diff(PN.stall_pressure_kpa(np.linspace(0, 1, 50))) >= 0)


@pytest.mark.parametrize("duty", [0.22, 0.3, 0.35])
@pytest.mark.parametrize("fingers", [1, 2])
def test_time_constant_matches_pump_curve_ode(duty, fingers):
    """tau from the formula equals the 63 % time of C dp/dt = Q_free (1 - p / p_stall), integrated."""
    c = fingers * PN.compliance_inflate_ml_kpa
    q, ps = float(PN.free_flow_ml_s(duty)), float(PN.stall_pressure_kpa(duty))
    sol = solve_ivp(lambda t, p: q * (1 - p / ps) / c, (0, 30), [0.0], dense_output=True, rtol=1e-10, atol=1e-12)
    ts = np.linspace(0, 30, 300001)
    t63 = ts[np.argmax(sol.sol(ts)[0] >= (1 - np.exp(-1)) * ps)]
    assert t63 == pytest.approx(PN.pump_time_constant_s(fingers), rel=1e-3)


def _pressure_trace(sim, duty, seconds, dt=0.02, mode="pressurise", initial=None):
    sim.reset(object_id=None, seed=0, descend=False, initial_pressure_kpa=initial)
    sim.set_mode(mode)
    out = []
    for _ in range(int(round(seconds / dt))):
        sim.advance(dt, duty)
        out.append(sim.true_pressures_kpa())
    return np.arange(1, len(out) + 1) * dt, np.array(out)


def test_step_response_settles_with_documented_time_constants(sim):
    t, P = _pressure_trace(sim, [0.30, 0.30], 12.0)
    target = float(PN.stall_pressure_kpa(0.30))
    for board, n_fingers in ((0, 2), (1, 1)):
        tau = board_time_constants(PN, n_fingers)["inflate"]
        # first-order oracle at a few times, including the 2 % settling time 4 tau
        for mult in (0.5, 1.0, 2.0, 4.0):
            k = int(round(mult * tau / 0.02)) - 1
            assert P[k, board] == pytest.approx(target * (1 - np.exp(-t[k] / tau)), rel=2e-3, abs=0.02)
    # one pump feeding two fingers is twice as slow as one feeding one
    t63 = [t[np.argmax(P[:, b] >= 0.632 * target)] for b in (0, 1)]
    assert t63[0] == pytest.approx(2 * t63[1], rel=0.03)


def test_deadband_saturation_and_depressurise(wide_sim):
    _, P = _pressure_trace(wide_sim, [0.10, 1.0], 10.0, dt=0.5)
    assert np.all(P[:, 0] == 0.0)                        # below the deadband the pump does not run
    assert P[:, 1].max() <= PN.max_pressure_kpa + 1e-9   # saturation at the board limit
    assert P[-1, 1] == pytest.approx(PN.max_pressure_kpa, rel=1e-3)
    _, P = _pressure_trace(wide_sim, [0.30, 1.0], 10.0, dt=0.5, mode="depressurise", initial=(30.0, 30.0))
    assert P[-1, 0] == pytest.approx(-PN.stall_pressure_kpa(0.30), rel=0.01)
    assert P[-1, 1] == pytest.approx(-PN.max_pressure_kpa, rel=1e-3) and P.min() >= -PN.max_pressure_kpa - 1e-9
    # deflating is faster than inflating (no wall ballooning under vacuum)
    tc = board_time_constants(PN, 1)
    assert tc["deflate"] < tc["inflate"]


def test_vent_and_leak(sim):
    sim.reset(object_id=None, seed=0, descend=False, initial_pressure_kpa=(30.0, 30.0))
    sim.set_mode("vent")
    sim.advance(1.0, [0.3, 0.3])
    taus = [board_time_constants(PN, n)["vent"] for n in (2, 1)]
    np.testing.assert_allclose(sim.true_pressures_kpa(), 30.0 * np.exp(-1.0 / np.array(taus)), rtol=1e-3)
    # pressurising toward a lower stall pressure leaks down slowly, with the leak constant
    sim.reset(object_id=None, seed=0, descend=False, initial_pressure_kpa=(30.0, 30.0))
    sim.advance(2.0, [0.20, 0.20])
    low = float(PN.stall_pressure_kpa(0.20))
    tl = np.array([board_time_constants(PN, n)["leak"] for n in (2, 1)])
    np.testing.assert_allclose(sim.true_pressures_kpa(), low + (30.0 - low) * np.exp(-2.0 / tl), rtol=1e-3)
