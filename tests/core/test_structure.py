"""Input-structured EDMD fits (a board's duty moves only the fingers it drives) against float64 NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.dictionaries.structure import as_structure, finger_structure, structure_groups
from koopjax.errors import ConfigError
from koopjax.estimators.base import make_window
from koopjax.estimators.numpy_reference import gripper_lift

RIG = ((1, 3), (2,))  # board 1: fingers 1 and 3; board 2: finger 2 (DESIGN.md §3)
# Columns of numpy_reference.gripper_lift: 9 states, 4 products, u1 * D_xi (8), u2 * D_xi (8).
U1_COLS, U2_COLS = np.arange(13, 21), np.arange(21, 29)
F13_STATES, F2_STATES = np.array([0, 1, 2, 6, 7, 8]), np.array([3, 4, 5])


def _data(rng, M):
    X = rng.normal(size=(M, 9))
    U = rng.uniform(-1, 1, (M, 2))
    Xn = X + 0.1 * rng.normal(size=(M, 9))
    return X, U, Xn


def _oracle(Psi, Y, lam=0.0, W0=None):
    """Per state group: least squares on the allowed columns only (pinv of G, or the ridge solve)."""
    M, N = Psi.shape
    W0 = np.zeros((N, Y.shape[1])) if W0 is None else W0
    W = np.zeros((N, Y.shape[1]))
    for states, banned in ((F13_STATES, U2_COLS), (F2_STATES, U1_COLS)):
        keep = np.setdiff1d(np.arange(N), banned)
        P = Psi[:, keep]
        G, A = P.T @ P / M, P.T @ Y[:, states] / M
        if lam == 0.0:
            W[np.ix_(keep, states)] = np.linalg.pinv(G, rcond=1e-12, hermitian=True) @ A
        else:
            W[np.ix_(keep, states)] = np.linalg.solve(G + lam * np.eye(len(keep)),
                                                      A + lam * W0[np.ix_(keep, states)])
    return W


def test_groups_of_the_rig_ban_the_other_boards_features():
    d = kj.gripper_dictionary()
    masks, groups = structure_groups(d.spec, finger_structure(RIG), False)
    names = np.array(d.spec.names)
    assert [list(g) for g in groups] == [list(F13_STATES), list(F2_STATES)]
    assert set(names[masks[0] == 0]) == {n for n in names if n.startswith("u2")}
    assert set(names[masks[1] == 0]) == {n for n in names if n.startswith("u1")}


@pytest.mark.parametrize("M", [6, 200])  # fewer pairs than features (dual route) and many (primal)
def test_structured_readout_matches_numpy_oracle(x64, rng, M):
    d = kj.gripper_dictionary()  # identity normalisation: gripper_lift is its features
    X, U, Xn = _data(rng, M)
    model = kj.fit_edmd(d, X, U, Xn, rcond=1e-12, structure=finger_structure(RIG))
    Psi = np.stack([gripper_lift(x, u) for x, u in zip(X, U)])
    W = np.asarray(model.readout)
    np.testing.assert_allclose(W, _oracle(Psi, Xn), rtol=1e-8, atol=1e-8)
    # The other board's features are exactly zero in each finger's columns.
    assert np.all(W[np.ix_(U2_COLS, F13_STATES)] == 0) and np.all(W[np.ix_(U1_COLS, F2_STATES)] == 0)
    # Unstructured, the same data give the other board an effect.
    free = np.asarray(kj.fit_edmd(d, X, U, Xn, rcond=1e-12).readout)
    assert np.abs(free[np.ix_(U2_COLS, F13_STATES)]).max() > 1e-3


def test_structured_ridge_toward_prior_matches_numpy_oracle(x64, rng):
    d = kj.gripper_dictionary()
    X, U, Xn = _data(rng, 8)
    prior_X, prior_U, prior_Xn = _data(rng, 300)
    prior = kj.fit_edmd(d, prior_X, prior_U, prior_Xn, structure=finger_structure(RIG))
    lam = 0.3
    model = kj.fit_edmd(d, X, U, Xn, ridge=lam, prior=prior, structure=finger_structure(RIG))
    Psi = np.stack([gripper_lift(x, u) for x, u in zip(X, U)])
    np.testing.assert_allclose(np.asarray(model.readout), _oracle(Psi, Xn, lam, np.asarray(prior.readout)),
                               rtol=1e-8, atol=1e-10)


def test_structured_koopman_agrees_with_its_readout(x64, rng):
    d = kj.gripper_dictionary()
    X, U, Xn = _data(rng, 120)
    Un = np.concatenate([U[1:], U[-1:]])
    model = kj.fit_edmd(d, X, U, Xn, Un, structure=finger_structure(RIG))
    K, R = np.asarray(model.K), np.asarray(model.readout)
    np.testing.assert_allclose(K[:, :9], R, rtol=1e-8, atol=1e-10)  # the state features are the states
    names = list(d.spec.names)
    # Target u1*z1 (states {z1}: board 1's finger) takes no u2 feature; target z1*z2 takes both boards'.
    assert np.all(K[U2_COLS, names.index("u1*z1")] == 0)
    assert np.abs(K[U2_COLS, names.index("z1*z2")]).max() > 0 and np.abs(K[U1_COLS, names.index("z1*z2")]).max() > 0


def test_structured_estimator_jits_vmaps_and_matches_host_fit(rng):
    d = kj.gripper_dictionary().with_bounds((-3, 3), (-1, 1))
    est = kj.edmd_estimator(d, ridge=1e-3, structure=finger_structure(RIG))
    wins = [make_window(*_data(rng, 6)[:2], _data(rng, 6)[2]) for _ in range(4)]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a).astype(jnp.float32), *wins)
    params = est.init(wins[0])
    fit = jax.jit(jax.vmap(est.fit, in_axes=(None, 0)))
    out = fit(params, batch)
    for i, w in enumerate(wins):
        one = kj.fit_edmd(d, np.asarray(w.X), np.asarray(w.U), np.asarray(w.X_next), ridge=1e-3,
                          structure=finger_structure(RIG))
        np.testing.assert_allclose(np.asarray(out.model.readout[i]), np.asarray(one.readout), rtol=2e-4, atol=2e-5)
    fit(params, batch)
    assert fit._cache_size() == 1


def test_bad_structures_are_named():
    with pytest.raises(ConfigError, match=r"\(2, 9\) boolean"):
        as_structure(np.ones((9, 2), bool), 2, 9, "here")
    with pytest.raises(ConfigError, match=r"input\(s\) \[2\] may act on no state"):
        as_structure([[True] * 9, [False] * 9], 2, 9)
    with pytest.raises(ConfigError, match=r"input_fingers\[1\]: fingers must be in 1..3"):
        finger_structure(((1, 3), (4,)))
    with pytest.raises(ConfigError, match="structure"):
        kj.fit_edmd(kj.gripper_dictionary(), np.zeros((5, 9)), np.zeros((5, 2)), np.zeros((5, 9)),
                    structure=np.ones((2, 3), bool))


def test_config_structure_and_its_errors():
    from koopjax.config import load_config
    from koopjax.control.factory import estimator_for, model_structure

    c = load_config("grasp")
    assert model_structure(c, "adaptive_acd_edmd") is None  # the grasp config's choice: unstructured
    assert model_structure(c, "online_acd_edmd") is None
    c.adaptive.structured = True
    assert model_structure(c, "adaptive_acd_edmd") == finger_structure(RIG)
    assert model_structure(c, "offline_acd_edmd") is None  # the paper's fits stay unconstrained
    c.input_fingers = "1,3"
    with pytest.raises(ConfigError, match="names 1 board"):
        model_structure(c, "adaptive_acd_edmd")
    c.input_fingers = "1,x;2"
    with pytest.raises(ConfigError, match="must read like '1,3;2'"):
        model_structure(c, "adaptive_acd_edmd")
    c.input_fingers = "1,3;2"
    c.adaptive.estimator = "kalman"
    with pytest.raises(ConfigError, match="adaptive.structured is for the prior and recursive"):
        estimator_for(c, "adaptive_acd_edmd", prior_model=object(), offline_prior=object())
