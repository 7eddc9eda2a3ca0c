"""Moving average against an explicit loop oracle."""

import numpy as np
import pytest

from koopjax.data import Dataset, Trial, filter_dataset, moving_average


def _oracle(x, w):
    n = len(x)
    out = np.empty(n)
    before, after = w // 2, (w - 1) // 2
    for k in range(n):
        seg = x[max(0, k - before):min(n, k + after + 1)]
        seg = seg[np.isfinite(seg)]
        out[k] = seg.mean() if seg.size else np.nan
    return out


@pytest.mark.parametrize("w", [1, 2, 4, 5, 8])
def test_matches_loop_oracle_with_nan(w):
    rng = np.random.default_rng(w)
    X = rng.normal(size=(33, 3))
    X[rng.random(X.shape) < 0.2] = np.nan
    X[10:17, 1] = np.nan  # a burst longer than the window
    got = moving_average(X, w)
    for j in range(3):
        np.testing.assert_allclose(got[:, j], _oracle(X[:, j], w), rtol=1e-12, equal_nan=True)


def test_window_one_is_identity_and_constant_is_fixed():
    x = np.linspace(0, 1, 9)
    np.testing.assert_array_equal(moving_average(x, 1), x)
    np.testing.assert_allclose(moving_average(np.full(12, 3.5), 5), 3.5)


def test_filter_dataset_smooths_states_only():
    t = np.arange(6) * 0.5
    X = np.arange(12.0).reshape(6, 2) ** 2
    U = np.ones((6, 1))
    ds = Dataset([Trial("a", t, X, U, {})], ("a", "b"), ("u",), 0.5, {}, {})
    out = filter_dataset(ds, 5)
    np.testing.assert_allclose(out.trials[0].X, moving_average(X, 5))
    np.testing.assert_array_equal(out.trials[0].U, U)
    assert out.trials[0].metadata["filter"]["window"] == 5 and ds.trials[0].metadata == {}
