"""Model selection: pick the design on training trials, report it on held-out trials.

A sweep evaluates every (design, ``N_T``) on every trial; trials are independent, so the
per-trial results of one sweep can be split. The design (dictionary, ``N_T``,
regularisation, prior) with the smallest mean-over-coordinates MSE on the *training* trials
is chosen, and its error is reported on the *held-out* trials, which took no part in the
choice — a defensible default for a new rig without hand-tuning.

Not jittable: host-side bookkeeping.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from koopjax.errors import ConfigError
from koopjax.evaluation.metrics import MIN_COVERAGE, SummaryRow, ranked_rows, summarize


class Selection(NamedTuple):
    """Outcome of :func:`select_design`.

    Attributes:
      train_trials, test_trials: trial names of each split.
      chosen: the winning row scored on the training trials.
      held_out: the same design and ``N_T`` scored on the held-out trials.
      ranking: every rankable (design, ``N_T``) row on the training trials, best first (a finite
        MSE on at least :data:`~koopjax.evaluation.metrics.MIN_COVERAGE` of the samples).
    """

    train_trials: tuple
    test_trials: tuple
    chosen: SummaryRow
    held_out: SummaryRow
    ranking: list


def split_trials(names: Sequence[str], held_out: int | float = 0.25, seed: int = 0) -> tuple[list, list]:
    """Splits trial indices into (train, held-out) at random with ``seed``.

    Args:
      names: trial names.
      held_out: number (int) or fraction (float in (0, 1)) of held-out trials.

    Raises:
      ConfigError: when the split leaves either side empty.
    """
    B = len(names)
    k = int(round(held_out * B)) if isinstance(held_out, float) and held_out < 1 else int(held_out)
    if not 1 <= k < B:
        raise ConfigError(f"selection.held_out={held_out!r} leaves {B - k} training and {k} held-out trials "
                          f"of {B}; both need at least one")
    order = np.random.default_rng(seed).permutation(B)
    return sorted(order[k:].tolist()), sorted(order[:k].tolist())


def select_design(result, held_out: int | float = 0.25, seed: int = 0, methods: Sequence[str] | None = None,
                  scale=None) -> Selection:
    """Chooses the best (design, ``N_T``) on training trials and scores it on held-out ones.

    Args:
      result: a :class:`~koopjax.evaluation.sweep.SweepResult`.
      held_out: held-out trials, a count or a fraction.
      seed: seed of the split.
      methods: restrict the choice to these paper method names (e.g. ``["ACD-EDMD"]``).
      scale: per-column ranking scale (:func:`~koopjax.evaluation.metrics.persistence_scale`)
        for columns of different units; None ranks by the overall MSE.
    """
    train, test = split_trials(result.trials, held_out, seed)
    rows = summarize(result, train)
    ranking = ranked_rows(rows, scale=scale)  # coverage is judged against every row, before the method filter
    if methods:
        ranking = [r for r in ranking if r.method in methods]
    if not ranking:
        raise ValueError(f"design selection: no (design, N_T) of {list(methods) if methods else 'any method'} "
                         f"has a finite MSE on at least {MIN_COVERAGE:.0%} of the training samples")
    chosen = ranking[0]
    test_rows = summarize(result, test)
    k = list(result.n_t).index(chosen.n_t)
    held = test_rows[chosen.design_index * len(result.n_t) + k]
    return Selection(tuple(result.trials[i] for i in train), tuple(result.trials[i] for i in test), chosen,
                     held, ranking)
