"""The grasp table's statistics against SciPy's independent implementations."""

import itertools

import numpy as np
import pytest
import scipy.stats

from koopjax.evaluation import stats


@pytest.mark.parametrize("n", [1, 2, 5, 10, 30, 120, 1200])
def test_wilson_interval_matches_scipy(n):
    for k in sorted({0, 1, n // 3, n // 2, n - 1, n}):
        for confidence in (0.8, 0.95, 0.99):
            want = scipy.stats.binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
            got = stats.wilson_interval(k, n, confidence)
            np.testing.assert_allclose(got, (want.low, want.high), rtol=1e-12, atol=1e-14)
            assert 0.0 <= got[0] <= k / n <= got[1] <= 1.0


def test_wilson_interval_ends_are_exact_at_zero_and_all():
    assert stats.wilson_interval(0, 10)[0] == 0.0 and stats.wilson_interval(10, 10)[1] == 1.0
    lo, hi = stats.wilson_interval(8, 10)
    assert (round(100 * lo), round(100 * hi)) == (49, 94)


def test_mcnemar_exact_is_the_two_sided_binomial_test_on_the_discordant_trials():
    for a_only, b_only in itertools.product(range(0, 13), range(0, 13)):
        n = a_only + b_only
        want = 1.0 if n == 0 else scipy.stats.binomtest(a_only, n, 0.5).pvalue
        assert stats.mcnemar_exact(a_only, b_only) == pytest.approx(want, rel=1e-10)
    # Large counts stay finite (log-space), and symmetric in the two methods.
    assert stats.mcnemar_exact(600, 540) == pytest.approx(scipy.stats.binomtest(600, 1140).pvalue, rel=1e-9)
    assert stats.mcnemar_exact(3, 9) == stats.mcnemar_exact(9, 3)


def test_paired_test_counts_each_kind_of_trial():
    a = np.array([1, 1, 1, 0, 0, 1, 0, 1], bool)
    b = np.array([1, 0, 0, 0, 1, 0, 0, 1], bool)
    t = stats.paired_test(a, b)
    assert (t.both, t.a_only, t.b_only, t.neither, t.trials) == (2, 3, 1, 2, 8)
    assert t.p_value == pytest.approx(scipy.stats.binomtest(3, 4).pvalue)
    same = stats.paired_test(a, a)
    assert same.p_value == 1.0 and same.a_only == same.b_only == 0


def test_paired_by_trial_uses_the_shared_trials_only():
    a = {("s", 1, 7, 0): True, ("s", 1, 7, 1): True, ("s", 1, 7, 2): False, ("s", 2, 9, 0): True}
    b = {("s", 1, 7, 2): True, ("s", 1, 7, 1): False, ("s", 1, 7, 0): True}     # other order, one trial fewer
    t = stats.paired_by_trial(a, b)
    assert (t.both, t.a_only, t.b_only, t.neither, t.trials) == (1, 1, 1, 0, 3)
    assert stats.paired_by_trial(a, {("x", 0, 0, 0): True}) is None


def test_fisher_exact_matches_scipy():
    rng = np.random.default_rng(7)
    cases = [(8, 10, 10, 10), (0, 10, 10, 10), (10, 10, 10, 10), (0, 1, 0, 1), (3, 10, 9, 10), (5, 10, 5, 10)]
    for _ in range(40):
        n1, n2 = rng.integers(1, 40, size=2)
        cases.append((int(rng.integers(0, n1 + 1)), int(n1), int(rng.integers(0, n2 + 1)), int(n2)))
    cases.append((500, 1000, 540, 1000))
    for k1, n1, k2, n2 in cases:
        want = scipy.stats.fisher_exact([[k1, n1 - k1], [k2, n2 - k2]])[1]
        assert stats.fisher_exact(k1, n1, k2, n2) == pytest.approx(want, rel=1e-9), (k1, n1, k2, n2)


@pytest.mark.parametrize("call, match", [
    (lambda: stats.wilson_interval(11, 10), "successes <= trials"),
    (lambda: stats.wilson_interval(0, 0), "trials >= 1"),
    (lambda: stats.wilson_interval(2.5, 10), "successes must be a non-negative whole number"),
    (lambda: stats.wilson_interval(True, 10), "successes"),
    (lambda: stats.wilson_interval("3", 10), "successes must be a non-negative whole number"),
    (lambda: stats.fisher_exact(1, float("nan"), 1, 2), "n1"),
    (lambda: stats.wilson_interval(5, 10, 1.0), "confidence"),
    (lambda: stats.mcnemar_exact(-1, 3), "a_only"),
    (lambda: stats.fisher_exact(3, 2, 1, 5), "more successes than trials"),
    (lambda: stats.paired_test([True, False], [True]), "same trials"),
])
def test_bad_counts_are_refused_by_name(call, match):
    with pytest.raises(ValueError, match=match):
        call()
