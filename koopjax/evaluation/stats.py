"""How sure a grasp-success table is: intervals per cell and exact tests between rows.

A grasp cell is ``k`` successes in ``n`` trials (10 in the paper's Table III, §V-D: "each
grasping task is repeated 10 times"). At that size one trial moves a cell by 10 points, so a
difference between two rows means little until it is set against the spread of a binomial
draw. Three standard tools, written out in float64 NumPy so that they do not depend on a
statistics package's version:

* :func:`wilson_interval`: the Wilson score interval of one success rate (it stays inside
  ``[0, 1]`` and keeps its coverage at ``k = 0`` or ``k = n``, where the normal
  approximation collapses to a point);
* :func:`paired_test`: two methods run on the *same* trials (``koopjax grasp`` gives every
  method the same trial seeds, so the same placements and noise): the exact McNemar test,
  a two-sided binomial test with probability 1/2 on the trials where exactly one of them
  succeeded;
* :func:`fisher_exact`: two independent samples (our simulator's cell against the paper's
  rig, whose trials are not ours): Fisher's exact test, two-sided, summing every table with
  the same margins that is no more probable than the one observed.

References: E. B. Wilson, "Probable inference, the law of succession, and statistical
inference", J. Am. Stat. Assoc. 22 (1927); Q. McNemar, Psychometrika 12 (1947); R. A. Fisher,
*Statistical Methods for Research Workers* (1925), §21.02.

Not jittable: host-side NumPy on a handful of integers.
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import NamedTuple

import numpy as np

# The paper's Table III repeats each grasp 10 times (§V-D).
PAPER_TRIALS = 10

# Relative slack when comparing table probabilities in the two-sided exact tests: tables
# whose probability equals the observed one up to rounding count as "as extreme".
_TIE = 1.0 + 1e-7


def _count(value, name: str, where: str) -> int:
    """``value`` as a non-negative int, or a ValueError that names it."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not ok or not float(value).is_integer() or value < 0:
        raise ValueError(f"{where}: {name} must be a non-negative whole number; got {value!r}")
    return int(value)


def wilson_interval(successes, trials, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a success rate.

    Args:
      successes: ``k``, successes (whole number, ``0 <= k <= n``).
      trials: ``n``, trials (whole number ``>= 1``).
      confidence: two-sided coverage in (0, 1).

    Returns:
      ``(low, high)``, fractions in ``[0, 1]``.

    Raises:
      ValueError: counts that are not whole numbers, ``k > n``, ``n = 0``, or a confidence
        outside (0, 1).
    """
    where = "wilson_interval"
    k, n = _count(successes, "successes", where), _count(trials, "trials", where)
    if n == 0 or k > n:
        raise ValueError(f"{where}: need 0 <= successes <= trials and trials >= 1; got {k} of {n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"{where}: confidence must lie in (0, 1); got {confidence!r}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denom
    # At k = 0 or k = n one end is exactly 0 or 1; say so rather than leave rounding there.
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return low, high


def _log_comb(n: int, k) -> np.ndarray:
    """``log C(n, k)`` elementwise, float64 (log-space, so large trial counts do not overflow)."""
    k = np.asarray(k, float)
    return math.lgamma(n + 1) - np.vectorize(math.lgamma)(k + 1) - np.vectorize(math.lgamma)(n - k + 1)


def _binom_pmf(n: int) -> np.ndarray:
    """``P(X = j)`` for ``X ~ Bin(n, 1/2)``, ``j = 0..n``."""
    return np.exp(_log_comb(n, np.arange(n + 1)) - n * math.log(2.0))


class PairedTest(NamedTuple):
    """Two methods on the same trials.

    Attributes:
      both: trials both methods succeeded on.
      a_only: trials only the first succeeded on.
      b_only: trials only the second succeeded on.
      neither: trials neither succeeded on.
      p_value: exact two-sided McNemar p-value (1.0 when no trial tells them apart).
    """

    both: int
    a_only: int
    b_only: int
    neither: int
    p_value: float

    @property
    def trials(self) -> int:
        return self.both + self.a_only + self.b_only + self.neither


def mcnemar_exact(a_only, b_only) -> float:
    """Exact two-sided McNemar p-value from the two discordant counts.

    Under the null hypothesis each of the ``a_only + b_only`` trials that only one method won
    is equally likely to be won by either, so ``a_only ~ Bin(a_only + b_only, 1/2)``; the
    p-value sums the probabilities of every count no more likely than the one observed.

    Args:
      a_only: trials only the first method succeeded on.
      b_only: trials only the second method succeeded on.

    Returns:
      The p-value in ``(0, 1]``.
    """
    where = "mcnemar_exact"
    b, c = _count(a_only, "a_only", where), _count(b_only, "b_only", where)
    n = b + c
    if n == 0:
        return 1.0
    pmf = _binom_pmf(n)
    return float(min(1.0, pmf[pmf <= pmf[b] * _TIE].sum()))


def paired_test(a, b, *, where: str = "paired_test") -> PairedTest:
    """Exact McNemar test of two methods' outcomes on the same trials.

    Args:
      a: ``(T,)`` bool, the first method's success per trial.
      b: ``(T,)`` bool, the second method's, trial ``i`` the same trial as in ``a``.
      where: names the caller in error messages.

    Returns:
      :class:`PairedTest`.

    Raises:
      ValueError: ``a`` and ``b`` of different shapes, or not one-dimensional.
    """
    a = np.asarray(a, bool)
    b = np.asarray(b, bool)
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(f"{where}: need two 1-D outcome arrays over the same trials; got shapes "
                         f"{a.shape} and {b.shape}")
    a_only, b_only = int(np.sum(a & ~b)), int(np.sum(~a & b))
    return PairedTest(int(np.sum(a & b)), a_only, b_only, int(np.sum(~a & ~b)), mcnemar_exact(a_only, b_only))


def paired_by_trial(a: dict, b: dict, *, where: str = "paired_by_trial") -> PairedTest | None:
    """:func:`paired_test` of two ``{trial key: success}`` maps on the trials both hold.

    Args:
      a: the first method's outcome per trial (any hashable key).
      b: the second method's, keyed the same way.
      where: names the caller in error messages.

    Returns:
      :class:`PairedTest`, or None when the two share no trial.
    """
    shared = [k for k in a if k in b]
    if not shared:
        return None
    return paired_test([a[k] for k in shared], [b[k] for k in shared], where=where)


def fisher_exact(k1, n1, k2, n2) -> float:
    """Two-sided Fisher exact p-value of ``k1`` of ``n1`` against ``k2`` of ``n2``.

    Conditional on both margins, the first sample's successes follow the hypergeometric law;
    the p-value sums the probabilities of every table no more likely than the observed one.

    Args:
      k1, n1: successes and trials of the first sample.
      k2, n2: successes and trials of the second, independent, sample.

    Returns:
      The p-value in ``(0, 1]``.

    Raises:
      ValueError: counts that are not whole numbers, or more successes than trials.
    """
    where = "fisher_exact"
    k1, n1 = _count(k1, "k1", where), _count(n1, "n1", where)
    k2, n2 = _count(k2, "k2", where), _count(n2, "n2", where)
    if k1 > n1 or k2 > n2:
        raise ValueError(f"{where}: more successes than trials ({k1} of {n1}, {k2} of {n2})")
    total, succ = n1 + n2, k1 + k2
    lo, hi = max(0, succ - n2), min(succ, n1)
    j = np.arange(lo, hi + 1)
    probs = np.exp(_log_comb(n1, j) + _log_comb(n2, succ - j) - _log_comb(total, np.array(succ)))
    observed = probs[k1 - lo]
    return float(min(1.0, probs[probs <= observed * _TIE].sum()))
