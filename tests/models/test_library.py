"""SINDy library: values, ordering and names against pysindy's libraries (float64)."""

from __future__ import annotations

import numpy as np
import pysindy as ps
import pytest

from koopjax.models.library import LibrarySpec, library_size, sindy_feature_names, sindy_library


def _pysindy_library(spec: LibrarySpec):
    poly = ps.PolynomialLibrary(degree=2, include_interaction=spec.pairwise)
    return poly + ps.FourierLibrary(n_frequencies=spec.frequencies)


@pytest.mark.parametrize("spec", [LibrarySpec(), LibrarySpec(frequencies=2),
                                  LibrarySpec(pairwise=True), LibrarySpec(True, 2)])
def test_library_matches_pysindy_by_name(x64, spec):
    rng = np.random.default_rng(1)
    X, U = rng.normal(size=(7, 3)), rng.normal(size=(7, 2))
    ours = np.asarray(sindy_library(X, U, spec))
    names = sindy_feature_names(["a", "b", "c"], ["u", "v"], spec)
    assert ours.shape == (7, library_size(3, 2, spec)) == (7, len(names))
    lib = _pysindy_library(spec).fit(np.hstack([X, U]))
    ref = lib.transform(np.hstack([X, U]))
    ref_names = lib.get_feature_names(["a", "b", "c", "u", "v"])
    assert sorted(names) == sorted(ref_names)
    order = [ref_names.index(nm) for nm in names]
    np.testing.assert_allclose(ours, np.asarray(ref)[:, order], rtol=1e-13, atol=1e-13)
    if not spec.pairwise:  # same column order as pysindy without products
        assert names == ref_names


def test_library_paper_size_and_broadcasting():
    assert library_size(9, 2) == 45  # [1, z, z², sin z, cos z] over 11 variables
    x, u = np.ones((4, 5, 9), np.float32), np.zeros((4, 5, 2), np.float32)
    out = sindy_library(x, u)
    assert out.shape == (4, 5, 45) and out.dtype == np.float32
    single = sindy_library(x[0, 0], u[0, 0])
    np.testing.assert_array_equal(np.asarray(out[2, 3]), np.asarray(single))


def test_library_without_inputs():
    out = np.asarray(sindy_library(np.array([0.5, -1.0]), np.zeros((0,))))
    np.testing.assert_allclose(out, [1, .5, -1, .25, 1, np.sin(.5), np.cos(.5),
                                     np.sin(-1.), np.cos(-1.)], rtol=1e-6)
