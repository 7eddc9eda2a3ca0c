"""The sklearn-style facade agrees with the functional core it wraps."""

import jax
import numpy as np
import pytest

import koopjax as kj
from koopjax.facade import EDMD, EDMDc, EstimatorRegressor, NotFittedError, r2_score
from koopjax.models import persistence_estimator, sindy_estimator
from tests.conftest import gripper_like_trajectory


def test_edmd_facade_matches_fit_edmd(x64, rng):
    X, U = gripper_like_trajectory(rng, T=40)
    est = EDMD(rcond=1e-10)
    assert est.fit(X, U) is est
    lo, hi = X.min(0), X.max(0)  # the default boxes: the data's range plus 10 % on each side
    ulo, uhi = U.min(0), U.max(0)
    d = kj.gripper_dictionary().with_bounds((lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo)),
                                            (ulo - 0.1 * (uhi - ulo), uhi + 0.1 * (uhi - ulo)))
    model = kj.fit_edmd(d, X[:-1], U, X[1:], np.vstack([U[1:], U[-1:]]), rcond=1e-10)
    np.testing.assert_allclose(est.readout_, model.readout, rtol=1e-10, atol=1e-12)
    assert est.koopman_matrix_.shape == (29, 29) and len(est.feature_names_) == 29
    direct = np.asarray(jax.vmap(lambda x, u: kj.predict(model, x, u))(X[:-1], U))
    np.testing.assert_allclose(est.predict(X[:-1], U), direct, rtol=1e-10, atol=1e-9)
    assert est.score(X, U) == pytest.approx(r2_score(X[1:], direct))
    assert est.simulate(X[0], U[:5]).shape == (6, 9)
    fixed = EDMD(rcond=1e-10, state_bounds=(-100, 100), input_bounds=(0.2, 0.35)).fit(X, U)
    boxed = kj.fit_edmd(kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35)), X[:-1], U, X[1:],
                        np.vstack([U[1:], U[-1:]]), rcond=1e-10)
    np.testing.assert_allclose(fixed.readout_, boxed.readout, rtol=1e-10, atol=1e-12)


def test_edmdc_facade_recovers_linear_system(x64, rng):
    A = np.array([[0.9, 0.1], [0.0, 0.8]])
    B = np.array([[0.0], [0.5]])
    X = rng.normal(size=(30, 2))
    U = rng.normal(size=(30, 1))
    Xn = X @ A.T + U @ B.T
    m = EDMDc(kj.identity_dictionary(2)).fit(X, U, Xn)
    np.testing.assert_allclose(m.A_, A, atol=1e-12)
    np.testing.assert_allclose(m.B_, B, atol=1e-12)
    assert m.score(X, U, Xn) == pytest.approx(1.0)


def test_estimator_regressor_wraps_any_estimator(rng):
    X, U = gripper_like_trajectory(rng, T=30)
    pers = EstimatorRegressor(persistence_estimator()).fit(X, U)
    np.testing.assert_allclose(pers.predict(X[:-1], U), X[:-1], rtol=1e-6)
    sindy = EstimatorRegressor(sindy_estimator()).fit(X, U)
    assert sindy.score(X, U) > pers.score(X, U) - 1.0  # finite and comparable
    assert np.all(np.isfinite(sindy.simulate(X[0], U[:4])))


def test_facade_errors_are_clear(rng):
    with pytest.raises(NotFittedError, match="not fitted"):
        EDMD().predict(np.zeros((1, 9)), np.zeros((1, 2)))
    X, U = gripper_like_trajectory(rng, T=10)
    with pytest.raises(kj.ShapeError, match="one row less"):
        EDMD().fit(X, U[:-2])
    with pytest.raises(TypeError, match="Estimator"):
        EstimatorRegressor("sindy")
