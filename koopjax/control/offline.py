"""The model fitted once offline that ``offline_acd_edmd`` uses and ``adaptive_acd_edmd`` is anchored to.

From logged unloaded sets (the simulator's, or a rig's recorded with ``koopjax run``): the
pairs of every trial, the moving-average filter of paper §V-A, then ACD-EDMD with the
method's input structure, and the :class:`~koopjax.estimators.adaptive.GaussianPrior` of the
same pairs for the gated, Kalman and Bayesian adaptive estimators.

Not jittable (host-side set-up before a run); the fits inside are the jitted core's.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from koopjax.errors import ConfigError, DataError, PriorDataNote, RankWarning, listed


class OfflineFit(NamedTuple):
    """A model fitted once on unloaded sets, with the evidence behind it."""

    model: object  # EDMDModel (with K)
    prior: object  # GaussianPrior of the same pairs


def dataset_pairs(dataset, filter_window: int = 1) -> tuple:
    """``(X, U, X_next, U_next)`` of every trial of ``dataset``, filtered first when ``filter_window > 1``.

    ``U_next`` repeats a trial's last input at its end (the square ``K`` needs one).

    Raises:
      DataError: no trial with at least one pair.
    """
    from koopjax.data.filters import filter_dataset

    if int(filter_window) > 1:
        dataset = filter_dataset(dataset, int(filter_window))
    X, U, Xn, Un = [], [], [], []
    for tr in dataset.trials:
        x, u = tr.pairs()
        if len(u) == 0:
            continue
        X.append(x[:-1]), U.append(u), Xn.append(x[1:])
        Un.append(np.concatenate([u[1:], u[-1:]], axis=0))
    if not X:
        raise DataError("offline fit: the dataset has no trial with two samples or more")
    return tuple(np.concatenate(a) for a in (X, U, Xn, Un))


def _count(k: int, what: str) -> str:
    return f"{k} {what}{'' if k == 1 else 's'}"


def read_unloaded_sets(path, *, interrupted: str = "keep"):
    """The logged unloaded sets at ``path`` (a dataset, or a folder of ``koopjax run`` datasets, merged).

    A trial whose metadata says it was loaded (``"loaded": true``: an object was in the
    grasp, as in every grasp run) is refused: fitted into the prior, it would make the
    "unloaded" model a mixture. Trials without that key (imported logs) are taken as they are.

    How each run ended comes from its ``run.json``
    (:func:`~koopjax.data.dataset.run_faults`; a log without one, or older than its end
    fields, counts as complete):

    * a trial a fault stopped (a device error, a safety trip) is left out: the rig
      misbehaved around its last samples, and the logged duty need not be what the boards
      did;
    * a trial an interrupt stopped (Ctrl-C, SIGTERM) is kept: its samples before the stop
      were logged as in any run, and a constant-duty set cut short is the early part of
      that duty's response; with ``interrupted="drop"`` it is left out too.

    Every read issues one :class:`PriorDataNote` naming the runs, trials and pairs merged, the
    folders and trials skipped and the interrupted trials kept or dropped.

    Args:
      path: a dataset directory, or a directory of ``koopjax run`` dataset directories.
      interrupted: ``"keep"`` (default) or ``"drop"`` the trials an interrupt cut short
        (the rig configs' ``controller.prior_interrupted``).

    Raises:
      DataError: no dataset there, datasets with different columns or sample times, loaded
        trials among the sets (named), or no trial left once the faulted ones are left out.
      DatasetFormatError: a defective dataset or ``run.json``.
    """
    if interrupted not in ("keep", "drop"):
        raise ConfigError(f"offline fit: interrupted={interrupted!r} (controller.prior_interrupted): choose 'keep' "
                          "or 'drop' for the unloaded sets a Ctrl-C cut short")
    from koopjax.data.dataset import read_runs

    ds, merged = read_runs(path, where="offline fit")
    loaded = [tr.name for tr in ds.trials if tr.metadata.get("loaded") is True]
    if loaded:
        raise DataError(f"offline fit: {path} holds {len(loaded)} loaded trial(s) (an object in the grasp): "
                        f"{listed(loaded)}. The prior is fitted on unloaded sets only: record the constant-duty sets "
                        "(controller.name='hold', no object) into their own out_dir and point prior_data there")
    faulted = set(merged.faulted)
    dropped = set(merged.interrupted) if interrupted == "drop" else set()
    kept = [tr for tr in ds.trials if tr.name not in faulted | dropped]
    if not kept:
        raise DataError(f"offline fit: every trial at {path} ended on a fault or was dropped as interrupted "
                        "(run.json): " + listed(f"{n} ({merged.faults[n]})" for n in merged.faults)
                        + "; record the unloaded sets again")
    ds = ds._replace(trials=kept)
    runs = {tr.name.split("/")[0] for tr in kept} if merged.runs else set()
    pairs = sum(max(tr.num_samples - 1, 0) for tr in kept)
    note = (f"offline fit: prior data {path}: " + (_count(len(runs), "run") + ", " if merged.runs else "")
            + f"{_count(len(kept), 'trial')}, {pairs} pairs")
    skipped = list(merged.skipped_named)
    skipped += [f"{n} (ended on a fault: {merged.faults[n]})" for n in merged.faulted]
    skipped += [f"{n} (interrupted, dropped: {merged.faults[n]})" for n in merged.interrupted if n in dropped]
    if skipped:
        note += f"; skipped: {listed(skipped)}"
    if merged.interrupted and not dropped:
        size = {tr.name: tr.num_samples - 1 for tr in kept}
        note += ("; kept though interrupted (a constant-duty set cut short: its early response): "
                 + listed(f"{n} ({size[n]} pairs, {merged.faults[n]})" for n in merged.interrupted)
                 + "; controller.prior_interrupted='drop' leaves them out")
    warnings.warn(note, PriorDataNote, stacklevel=2)
    return ds


def fit_offline_model(config, pairs: tuple, dictionary, *, structure=None) -> OfflineFit:
    """ACD-EDMD on ``pairs`` with the offline fit's tolerance and ridge, and its ``GaussianPrior``.

    ``config.offline.rcond`` / ``config.offline.ridge`` when the config has them (None for
    ``rcond``: the default tolerance rule), else ``config.edmd``'s.

    Args:
      config: a config with the ``edmd`` block of ``configs/grasp.py``.
      pairs: ``(X, U, X_next, U_next)`` (:func:`dataset_pairs`).
      dictionary: the model's dictionary.
      structure: the input structure of the fit (:func:`~koopjax.control.factory.model_structure`),
        or None. The prior's Gram and noise are those of the same pairs (unstructured).
    """
    from koopjax.estimators.adaptive import fit_prior
    from koopjax.estimators.edmd import fit_edmd

    X, U, Xn, Un = pairs
    o = config.get("offline", {})
    rcond = o["rcond"] if "rcond" in o else config.edmd.rcond
    ridge = float(o["ridge"] if "ridge" in o else config.edmd.ridge)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RankWarning)
        model = fit_edmd(dictionary, X, U, Xn, Un, rcond=rcond, ridge=ridge, structure=structure)
        prior = fit_prior(dictionary, X, U, Xn, rcond=rcond, ridge=ridge)
    explained = rcond is None    # the default tolerance's rank loss on these sets is by design: one note
    ranks = [w for w in caught if issubclass(w.category, RankWarning)]
    for w in caught:
        if not (explained and w in ranks):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if explained and ranks:
        warnings.warn(f"offline fit: kept rank {int(model.rank)} of {dictionary.dim} on {int(model.count)} pairs. On "
                      "constant-duty sets (the unloaded protocol: each holds both boards at one duty) the default "
                      "tolerance drops the directions they barely excite, on purpose: kept, they gave one board an "
                      "effect on fingers it does not drive (README, 'Why the structure and the tolerance'). Set "
                      "offline.rcond to keep them.", RankWarning, stacklevel=2)
    return OfflineFit(model, prior)


def initial_params(config, method: str, fit: OfflineFit):
    """``method``'s starting parameters from ``fit``, in the config's dtype.

    ``offline_acd_edmd``: the fixed ``EDMDParams`` of the offline model; ``adaptive_acd_edmd``:
    :func:`~koopjax.control.factory.adaptive_initial_params` (its anchor and start).
    """
    from koopjax.control.controller import cast_floating
    from koopjax.control.factory import PRIOR_METHODS, adaptive_initial_params, config_dtype
    from koopjax.estimators.edmd import EDMDParams

    if method not in PRIOR_METHODS:
        raise ConfigError(f"{method} does not start from an offline model (those that do: {', '.join(PRIOR_METHODS)})")
    if method == "adaptive_acd_edmd":
        return adaptive_initial_params(config, fit.model, fit.prior)
    model = fit.model._replace(K=None)
    return cast_floating(EDMDParams(model, model.readout), config_dtype(config))
