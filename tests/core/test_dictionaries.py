"""Dictionaries against hand-written NumPy formulas, finite differences and jit."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.polynomial import hermite_e

import koopjax as kj
from koopjax.estimators.numpy_reference import gripper_lift
from koopjax.errors import ShapeError

PAPER_29 = ("x1 y1 z1 x2 y2 z2 x3 y3 z3 z1*z2 z1*z3 z2*z3 z1*z2*z3 "
            "u1 u1*z1 u1*z2 u1*z3 u1*z1*z2 u1*z1*z3 u1*z2*z3 u1*z1*z2*z3 "
            "u2 u2*z1 u2*z2 u2*z3 u2*z1*z2 u2*z1*z3 u2*z2*z3 u2*z1*z2*z3").split()


def test_gripper_dictionary_has_the_papers_29_terms():
    d = kj.gripper_dictionary()
    assert d.dim == 29
    assert list(d.names) == PAPER_29
    assert d.state_features == tuple(range(9))


def test_gripper_dictionary_values_match_hand_written_formula(x64, rng):
    d = kj.gripper_dictionary()
    for _ in range(5):
        x, u = rng.normal(size=9), rng.normal(size=2)
        np.testing.assert_allclose(d.lift(x, u), gripper_lift(x, u), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("n_fingers,coordinate", [(2, "x"), (4, "y"), (5, "z")])
def test_gripper_dictionary_generalises(n_fingers, coordinate):
    d = kj.gripper_dictionary(n_fingers, coordinate)
    n = 3 * n_fingers
    cross = 2 ** n_fingers - 1 - n_fingers
    assert d.dim == n + cross + 2 * 2 ** n_fingers
    axis = "xyz".index(coordinate)
    names = d.names
    assert f"u1*{coordinate}1" in names and f"{coordinate}1*{coordinate}2" in names
    other = "xyz"[(axis + 1) % 3]
    assert not any(f"{other}1*" in nm for nm in names)


def test_acd_dictionary_is_kronecker_of_subspaces(x64, rng):
    d = kj.acd_dictionary(("R", "S1", "R"), order=2, input_dim=2)
    x, u = rng.normal(size=3), rng.normal(size=2)
    he = lambda v: np.array([hermite_e.hermeval(v, [0] * k + [1]) for k in range(3)])
    s1 = lambda th: np.kron([1, np.sin(th)], [1, np.cos(th)])
    d_x = np.kron(np.kron(he(x[0]), s1(x[1])), he(x[2]))
    d_u = np.kron([1, u[0]], [1, u[1]])
    np.testing.assert_allclose(d.lift(x, u), np.kron(d_u, d_x), rtol=1e-12, atol=1e-12)
    assert d.dim == 3 * 4 * 3 * 4


def test_duplicate_terms_are_eliminated():
    d = kj.acd_dictionary(("R", "R"), order=1, input_dim=0, include_state=True)
    # raw x1, x2 first; kron([1,x1],[1,x2]) repeats them, so only 1 and x1*x2 are added.
    assert d.names == ("x1", "x2", "1", "x1*x2")
    assert len(set(d.spec.terms)) == d.dim


def test_polynomial_dictionary_counts_and_values(x64, rng):
    d = kj.polynomial_dictionary(3, 3)
    assert d.dim == 20  # C(3 + 3, 3)
    x = rng.normal(size=3)
    expected = sorted(np.prod(x ** np.array(ks)) for ks in itertools.product(range(4), repeat=3) if sum(ks) <= 3)
    np.testing.assert_allclose(sorted(np.asarray(d.lift(x))), expected, rtol=1e-12)
    assert d.names[:3] == ("x1", "x2", "x3")


def test_rbf_thin_plate_values_zero_at_centre_and_finite_gradient(x64, rng):
    centers = rng.uniform(-1, 1, (4, 2))
    d = kj.rbf_dictionary(centers)
    x = rng.normal(size=2)
    r = np.linalg.norm(x[None] - centers, axis=1)
    np.testing.assert_allclose(d.lift(x)[3:], r ** 2 * np.log(r), rtol=1e-12)
    at_centre = d.lift(jnp.asarray(centers[0]))
    assert at_centre[3] == 0.0
    g = jax.jacfwd(d.lift)(jnp.asarray(centers[0]))
    assert np.all(np.isfinite(g))


def test_identity_dictionary_is_state_then_inputs():
    d = kj.identity_dictionary(3, 2)
    assert d.names == ("x1", "x2", "x3", "u1", "u2")


@pytest.mark.parametrize("make", [
    lambda: kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35)),
    lambda: kj.acd_dictionary(("R", "S1"), order=3, input_dim=1),
    lambda: kj.polynomial_dictionary(2, 3, input_dim=1, basis="hermite"),
])
def test_lift_gradient_matches_finite_differences(x64, rng, make):
    d = make()
    n, m = d.state_dim, d.input_dim
    x = rng.normal(size=n) * (30 if n == 9 else 1)
    u = rng.uniform(0.2, 0.35, m)
    J = jax.jacfwd(d.lift, argnums=(0, 1))(x, u)
    eps = 1e-6
    for argnum, base in ((0, x), (1, u)):
        fd = np.stack([(np.asarray(d.lift(*[(base + eps * e) if k == argnum else a
                                             for k, a in enumerate((x, u))]))
                        - np.asarray(d.lift(*[(base - eps * e) if k == argnum else a
                                              for k, a in enumerate((x, u))]))) / (2 * eps)
                       for e in np.eye(len(base))], axis=1)
        np.testing.assert_allclose(J[argnum], fd, rtol=1e-6, atol=1e-6)


def test_lift_jit_equals_no_jit(rng):
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    x, u = rng.normal(size=9) * 40, rng.uniform(0.2, 0.35, 2)
    np.testing.assert_allclose(jax.jit(d.lift)(x, u), d.lift(x, u), rtol=1e-6)


def test_dictionary_is_a_pytree_with_static_spec():
    d = kj.gripper_dictionary().with_bounds((-100, 100), (0.2, 0.35))
    leaves, treedef = jax.tree_util.tree_flatten(d)
    assert all(isinstance(leaf, jax.Array) for leaf in leaves)
    d2 = jax.tree_util.tree_unflatten(treedef, leaves)
    assert d2.spec == d.spec and hash(d2.spec) == hash(d.spec)
    stacked = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), d, d.with_bounds((-50, 50)))
    out = jax.vmap(lambda dd: dd.lift(jnp.ones(9), jnp.ones(2) * 0.3))(stacked)
    assert out.shape == (2, 29)


def test_with_bounds_maps_box_to_unit_interval(x64):
    d = kj.identity_dictionary(2, 1).with_bounds(([0, 10], [10, 30]), (0.2, 0.4))
    np.testing.assert_allclose(d.lift(jnp.array([10.0, 10.0]), jnp.array([0.2])), [1.0, -1.0, -1.0])


def test_lift_shape_errors_name_the_argument():
    d = kj.gripper_dictionary()
    with pytest.raises(ShapeError, match="x must have shape"):
        d.lift(jnp.ones(8), jnp.ones(2))
    with pytest.raises(ShapeError, match="pass u"):
        d.lift(jnp.ones(9))
    with pytest.raises(ValueError, match="coordinate"):
        kj.gripper_dictionary(coordinate="w")


@pytest.mark.parametrize("build, error, message", [
    (lambda: kj.acd_dictionary(("R",), 1, -1), ValueError, "input_dim must be an int >= 0; got -1"),
    (lambda: kj.acd_dictionary(("R", "R"), 1, 1, var_names=["a"]), ValueError, r"3 names\); got 1"),
    (lambda: kj.polynomial_dictionary(3, -1), ValueError, "degree must be an int >= 0"),
    (lambda: kj.identity_dictionary(0), ValueError, "state_dim must be an int >= 1"),
    (lambda: kj.rbf_dictionary(np.full((3, 2), np.nan)), ValueError, r"centers\[0, 0\] = nan"),
    (lambda: kj.gripper_dictionary().with_bounds((np.nan, 100), (0.2, 0.35)), ValueError, "must be finite"),
    (lambda: kj.gripper_dictionary().with_bounds((np.zeros(8), np.ones(8))), ShapeError, "have 9 entries"),
    (lambda: kj.gripper_dictionary().with_bounds(5), ShapeError, r"must be \(lo, hi\)"),
])
def test_a_dictionary_with_impossible_sizes_or_boxes_is_refused(build, error, message):
    with pytest.raises(error, match=message):
        build()
