"""Batched evaluation: many designs × ``N_T`` values × trials in one jitted, vmapped call.

Two modes:

* **online** (paper Alg. 1): at every step ``t`` refit on the last ``N_T`` pairs and predict
  ``x_{t+1}`` (optionally roll the fitted model out ``k`` steps on the logged inputs);
* **offline** (paper Table I, unloaded/loaded rows): fit once on every pair of a training
  dataset and predict every step of the evaluation trials.

Designs (:mod:`koopjax.evaluation.designs`) are grouped by their static structure
(dictionary spec, solver options, estimator closures): within a group shapes are equal, so
the design arrays (normalisation, RBF centres, ridge) are stacked and the whole group —
every (design, ``N_T``, trial) *item* — is one ``vmap`` inside one ``jit``; groups are looped
over. The item axis is sharded over the devices (:mod:`koopjax.evaluation.sharding`).
Every item is one trial, so a window never spans two trials (no NaN separators are needed).
Trials of different lengths are padded with NaN past their end, which the masks already
handle; the padding never counts as skipped.

Normalisation: unless fixed by the caller, the state and input boxes of the dictionaries are
the data's per-column ``[min, max]`` widened by 10 % on each side (:func:`data_bounds`),
taken from the training trials in offline mode and from the evaluated trials online — never
a rig's nominal range (so a 0–7 psi input is not scaled as a 20–35 % PWM duty).

Interruption: if a group raises (or ``KeyboardInterrupt`` arrives) after at least one group
finished, :class:`SweepInterrupted` carries the finished designs' results and the cause, so a
caller can write partial tables before re-raising.

Metrics are accumulated inside the compiled call: per item, the one-step squared error
summed per state coordinate over the evaluated rows, the number of rows evaluated and the
number *skipped* (a row to evaluate whose prediction or truth is not finite — an occluded
marker); for rollouts the same per horizon. :mod:`koopjax.evaluation.metrics` turns them
into MSE tables.

Not jittable: host-side orchestration (the per-group cores are pure and jitted).
"""

from __future__ import annotations

import time
import warnings
from functools import partial
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.errors import DataError, DatasetFormatError, RankWarning
from koopjax.estimators.base import make_window
from koopjax.evaluation import sharding as S
from koopjax.evaluation.designs import ADAPTIVE_METHODS, BuiltDesign, Design, build_design
from koopjax.online.kernel import kernel_online_fit
from koopjax.online.windows import pair_arrays, sliding_window

MODES = ("online", "offline")


class TrialBatch(NamedTuple):
    """Trials of a dataset stacked into padded arrays.

    Attributes:
      names: ``B`` trial names.
      X: ``(B, L, n)`` states, NaN-padded past each trial's end (the dataset's units).
      U: ``(B, L - 1, m)`` inputs, NaN-padded.
      lengths: ``(B,)`` number of real rows of each trial.
      state_names, input_names: column names.
      units: column name -> unit string, from the dataset's ``dataset.json`` (or None).
    """

    names: tuple
    X: np.ndarray
    U: np.ndarray
    lengths: np.ndarray
    state_names: tuple
    input_names: tuple
    units: dict | None = None


def select_columns(dataset, states: Sequence[str] | None = None, inputs: Sequence[str] | None = None,
                   where: str = "dataset"):
    """The dataset restricted to the named state/input columns, in that order.

    Raises:
      DatasetFormatError: a named column is absent (all columns listed).
    """
    from koopjax.data.dataset import Dataset, Trial

    states = tuple(dataset.state_names if not states else states)
    inputs = tuple(dataset.input_names if not inputs else inputs)
    for names, have, what in ((states, dataset.state_names, "state"), (inputs, dataset.input_names, "input")):
        missing = [c for c in names if c not in have]
        if missing:
            raise DatasetFormatError(f"{where}: needed {what} column(s) {missing} are not in the dataset "
                                     f"(its {what} columns: {list(have)})")
    si = [dataset.state_names.index(c) for c in states]
    ui = [dataset.input_names.index(c) for c in inputs]
    trials = [Trial(t.name, t.t, t.X[:, si], t.U[:, ui], t.metadata) for t in dataset.trials]
    return Dataset(trials, states, inputs, dataset.sample_time, dataset.units, dataset.metadata)


def stack_trials(dataset, names: Sequence[str] | None = None) -> TrialBatch:
    """Pads the trials of ``dataset`` (all, or those ``names``) into a :class:`TrialBatch`."""
    trials = dataset.trials if names is None else [dataset.trial(n) for n in names]
    if not trials:
        raise DataError("the dataset has no trials to evaluate")
    L = max(t.num_samples for t in trials)
    n, m = len(dataset.state_names), len(dataset.input_names)
    X = np.full((len(trials), L, n), np.nan)
    U = np.full((len(trials), L - 1, m), np.nan)
    for i, t in enumerate(trials):
        Xt, Ut = t.pairs()
        X[i, : Xt.shape[0]] = Xt
        U[i, : Ut.shape[0]] = Ut
    units = dict(dataset.units) if getattr(dataset, "units", None) else None
    return TrialBatch(tuple(t.name for t in trials), X, U, np.array([t.num_samples for t in trials]),
                      tuple(dataset.state_names), tuple(dataset.input_names), units)


def split_short_trials(batch: TrialBatch, n_t: Sequence[int]) -> tuple[TrialBatch, list[str]]:
    """Drops the trials too short to score the largest ``N_T`` (see :func:`check_windows`).

    Returns:
      ``(kept, skipped)``: the batch without those trials and their names.

    Raises:
      DataError: no trial is long enough.
    """
    need = max(int(v) for v in n_t) + 2  # N_T pairs to fit, one more step to predict
    keep = [i for i, rows in enumerate(batch.lengths) if int(rows) >= need]
    skipped = [batch.names[i] for i in range(len(batch.names)) if i not in keep]
    if not keep:
        raise DataError(f"every trial is shorter than N_T + 2 = {need} samples (N_T = {max(n_t)}); "
                        f"lower --config.n_t")
    L = max(int(batch.lengths[i]) for i in keep)
    kept = batch._replace(names=tuple(batch.names[i] for i in keep), X=batch.X[keep, :L], U=batch.U[keep, :L - 1],
                          lengths=batch.lengths[keep])
    return kept, skipped


def data_bounds(*batches: TrialBatch, field: str = "X", margin: float = 0.1):
    """Per-column box ``(lo, hi)`` of the data (NaN ignored), widened by ``margin`` of its span.

    Args:
      batches: trial batches whose rows are pooled.
      field: ``"X"`` (states) or ``"U"`` (inputs).
      margin: fraction of the span added on each side (a column with no spread gets a
        span of ``max(1e-6, 1e-6·|value|)``; a column with no finite value ``[-1, 1]``).

    Returns:
      ``(lo, hi)``, each ``(n,)`` (or ``(m,)``), in the data's units.
    """
    A = np.concatenate([np.asarray(getattr(b, field)).reshape(-1, getattr(b, field).shape[-1]) for b in batches])
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns are handled below
        lo, hi = np.nanmin(A, axis=0), np.nanmax(A, axis=0)
    lo = np.where(np.isfinite(lo), lo, -1.0)
    hi = np.where(np.isfinite(hi), hi, 1.0)
    span = np.maximum(hi - lo, np.maximum(1e-6, 1e-6 * np.abs(lo)))
    return lo - margin * span, hi + margin * span


def workspace_bounds(*batches: TrialBatch, margin: float = 0.1):
    """Per-coordinate state box ``(lo, hi)`` of the data: :func:`data_bounds` of the states."""
    return data_bounds(*batches, field="X", margin=margin)


class SweepResult(NamedTuple):
    """Per-item sums of a sweep, indexed ``[design, N_T, trial, ...]``.

    Attributes:
      mode: ``"online"`` or ``"offline"``.
      designs: the ``D`` designs.
      n_t: the ``K`` window lengths (``(0,)`` offline).
      trials: the ``B`` trial names.
      state_names: the ``n`` state columns.
      sse: ``(D, K, B, n)`` one-step squared error summed over evaluated rows (mm²).
      count: ``(D, K, B)`` rows evaluated.
      skipped: ``(D, K, B)`` rows that should have been evaluated but were not (NaN).
      predictions: ``(D, K, B, L, n)`` one-step predictions (NaN where none).
      rollout_sse: ``(D, K, B, H, n)`` squared error of the ``h``-step rollout, or None.
      rollout_count: ``(D, K, B, H)`` rollouts evaluated per horizon, or None.
      train: offline only: ``{"pairs": valid training pairs, "skipped": non-finite ones}``.
      groups: one record per compiled group (designs, route, items, seconds, dtype, and for EDMD
        designs their ``numerics``: features, ridge, rcond as applied, solver, route).
      units: the data's column -> unit map (or None).
      normalisation: the boxes used, ``{"state": (lo, hi), "input": (lo, hi), "state_source",
        "input_source"}`` (``"training data"``, ``"evaluation data"`` or ``"given"``).
      partial: True when only some designs were evaluated (see :class:`SweepInterrupted`).
    """

    mode: str
    designs: list
    n_t: tuple
    trials: tuple
    state_names: tuple
    sse: np.ndarray
    count: np.ndarray
    skipped: np.ndarray
    predictions: np.ndarray
    rollout_sse: np.ndarray | None
    rollout_count: np.ndarray | None
    train: dict | None
    groups: list
    units: dict | None = None
    normalisation: dict | None = None
    partial: bool = False


class SweepInterrupted(Exception):
    """A sweep stopped part-way; ``partial`` holds the designs whose groups finished.

    Attributes:
      partial: a :class:`SweepResult` restricted to the finished designs (``partial=True``).
      cause: the exception (or ``KeyboardInterrupt``) that stopped the sweep.
      missing: labels of the designs not evaluated.
    """

    def __init__(self, partial: SweepResult, cause: BaseException, missing: list):
        super().__init__(f"sweep interrupted by {type(cause).__name__} after {len(partial.designs)} of "
                         f"{len(partial.designs) + len(missing)} designs; not evaluated: {missing}")
        self.partial, self.cause, self.missing = partial, cause, missing


# ----------------------------------------------------------------------------- pure cores


def _metrics(P, R, X, U, length, n_t, horizon):
    """One-step and rollout error sums of one item (pure)."""
    L = X.shape[0]
    rows = jnp.arange(L)
    x_ok = jnp.all(jnp.isfinite(X), -1)
    in_range = (rows >= n_t + 1) & (rows < length)
    ok = in_range & jnp.all(jnp.isfinite(P), -1) & x_ok
    err = jnp.where(ok[:, None], P - jnp.where(ok[:, None], X, 0.0), 0.0)
    out = {"sse": jnp.sum(err * err, 0), "count": jnp.sum(ok), "skipped": jnp.sum(in_range & ~ok)}
    if R is not None:
        T = U.shape[0]
        t = jnp.arange(T)
        u_ok = jnp.all(jnp.isfinite(U), -1)
        sse_h, cnt_h = [], []
        inputs_ok = jnp.ones((T,), bool)
        for h in range(1, horizon + 1):
            inputs_ok = inputs_ok & u_ok[jnp.minimum(t + h - 1, T - 1)]
            target = X[jnp.minimum(t + h, L - 1)]
            valid = ((t >= n_t) & (t + h < length) & inputs_ok & x_ok[jnp.minimum(t + h, L - 1)]
                     & jnp.all(jnp.isfinite(R[:, h - 1]), -1))
            e = jnp.where(valid[:, None], R[:, h - 1] - jnp.where(valid[:, None], target, 0.0), 0.0)
            sse_h.append(jnp.sum(e * e, 0))
            cnt_h.append(jnp.sum(valid))
        out["rollout_sse"] = jnp.stack(sse_h)
        out["rollout_count"] = jnp.stack(cnt_h)
    return out


def online_item(fit, predict, params0, X, U, n_t, *, capacity: int, route: str, horizon: int = 1,
                refit: bool = True):
    """Online predictions and ``horizon``-step rollouts of one trajectory (pure).

    At step ``t`` the model fitted on pairs ``t - n_t .. t - 1`` (``refit=False``: ``params0``
    as given, the offline mode) predicts ``x_{t+1} .. x_{t+horizon}`` from ``x_t`` on the
    logged inputs ``u_t ..``.

    Args:
      fit, predict: an estimator's pure functions.
      params0: initial (or, with ``refit=False``, fitted) parameters.
      X: ``(T + 1, n)``; U: ``(T, m)``; NaN allowed.
      n_t: ``()`` window length (traced ok; ignored without refit).
      capacity: static window capacity.
      route: ``"scan"`` (carries the previous fit) or ``"vmap"`` (steps in parallel).
      horizon: static rollout length ``H >= 1``.

    Returns:
      ``(P, R)``: ``P (T + 1, n)`` one-step predictions aligned with ``X`` (row 0 NaN) and
      ``R (T, H, n)`` rollouts, ``R[t, h - 1]`` predicting ``x_{t+h}``; NaN where undefined.
    """
    X = jnp.asarray(X)
    U = jnp.asarray(U, X.dtype)
    T = U.shape[0]
    Uz = jnp.where(jnp.isfinite(U), U, 0.0)
    pairs = pair_arrays(X, U, capacity) if refit else None

    def _at(params, t):
        x_t, u_t = X[t], U[t]
        ok = jnp.all(jnp.isfinite(x_t)) & jnp.all(jnp.isfinite(u_t))
        if refit:
            window = sliding_window(pairs, t, n_t, capacity)
            params = fit(params, window)
            ok = ok & (t >= n_t) & (window.count() > 0)

        def _roll(x, j):
            x = predict(params, x, Uz[jnp.minimum(t + j, T - 1)])
            return x, x

        _, xs = jax.lax.scan(_roll, jnp.where(jnp.isfinite(x_t), x_t, 0.0), jnp.arange(horizon))
        return params, jnp.where(ok, xs, jnp.nan)

    steps = jnp.arange(T)
    if route == "scan" and refit:
        _, R = jax.lax.scan(_at, params0, steps)
    else:
        R = jax.vmap(lambda t: _at(params0, t)[1])(steps)
    P = jnp.concatenate([jnp.full((1, X.shape[1]), jnp.nan, R.dtype), R[:, 0]], axis=0)
    return P, R


def _take(tree, i):
    return jax.tree_util.tree_map(lambda a: a[i], tree)


def _map_items(item_fn, item_d, item_k, item_b, lanes: int, inner: int):
    """Applies ``item_fn`` to every item, ``inner`` items per device at a time.

    The item axis (length ``lanes · chunks · inner``, sharded over ``lanes`` devices) is cut
    into chunks; a ``lax.map`` runs over the chunks and each step evaluates ``lanes × inner``
    items vectorised (the ``lanes`` axis stays sharded). Chunking keeps the many small
    intermediates of an item (the unrolled kernel-route Cholesky holds hundreds of ``(T,)``
    arrays) in cache: one ``vmap`` over every item is memory-bound and measured 4-5× slower
    on a CPU. The scanned axis is leading, so no data are transposed inside the loop.
    """
    size = item_d.shape[0]
    chunks = size // (lanes * inner)
    to_chunks = lambda a: jnp.swapaxes(a.reshape((lanes, chunks, inner) + a.shape[1:]), 0, 1)
    # One flat vmap per step (a nested vmap with a size-1 outer axis measured 4× slower).
    step = lambda c: jax.vmap(item_fn)(*(a.reshape(-1) for a in c))
    out = jax.lax.map(step, (to_chunks(item_d), to_chunks(item_k), to_chunks(item_b)))
    back = lambda a: jnp.swapaxes(a.reshape((chunks, lanes, inner) + a.shape[2:]), 0, 1)
    return jax.tree_util.tree_map(lambda a: back(a).reshape((size,) + a.shape[2:]), out)


@partial(jax.jit, static_argnames=("fit", "predict", "capacity", "route", "horizon", "refit", "lanes", "inner"))
def _estimator_group(stacked, X, U, lengths, n_ts, score_from, item_d, item_k, item_b, *, fit, predict, capacity,
                     route, horizon, refit, lanes=1, inner=16):
    def _item(d, k, b):
        nt = jnp.where(refit, n_ts[k], 0)
        P, R = online_item(fit, predict, _take(stacked, d), X[b], U[b], nt, capacity=capacity, route=route,
                           horizon=horizon, refit=refit)
        out = _metrics(P, R if horizon > 1 else None, X[b], U[b], lengths[b], jnp.maximum(nt, score_from), horizon)
        out["P"] = P
        return out

    return _map_items(_item, item_d, item_k, item_b, lanes, inner)


@partial(jax.jit, static_argnames=("capacity", "solver", "lanes", "inner"))
def _kernel_group(stacked, X, U, lengths, n_ts, score_from, item_d, item_k, item_b, *, capacity, solver,
                  lanes=1, inner=16):
    def _item(d, k, b):
        dictionary, ridge, rcond = _take(stacked, d)
        nt = n_ts[k]
        fit = kernel_online_fit(dictionary, X[b], U[b], nt, capacity=capacity, ridge=ridge, rcond=rcond,
                                solver=solver)
        out = _metrics(fit.predictions, None, X[b], U[b], lengths[b], jnp.maximum(nt, score_from), 1)
        out["P"] = fit.predictions
        out["unresolved"] = jnp.sum(fit.dropped > 0)   # windows whose ridge the precision does not resolve
        return out

    return _map_items(_item, item_d, item_k, item_b, lanes, inner)


@partial(jax.jit, static_argnames=("fit",))
def _fit_group(stacked, window, *, fit):
    return jax.vmap(lambda p: fit(p, window))(stacked)


def _offline_ranks(stacked, designs) -> dict:
    """``{design label: {"rank", "pairs", "features"}}`` of offline EDMD fits, and one RankWarning per
    fit that truncated directions its data have (as ``fit_edmd`` warns; the tables would not show it)."""
    from koopjax.estimators.edmd import EDMDParams, warn_rank_loss
    from koopjax.estimators.linalg import choose_route

    if not isinstance(stacked, EDMDParams):
        return {}
    model = stacked.model
    ranks = {}
    for g, design in enumerate(designs):
        rank, count = int(model.rank[g]), int(model.count[g])
        features = int(model.readout.shape[-2])
        ranks[design.label] = {"rank": rank, "pairs": count, "features": features}
        warn_rank_loss(f"offline fit of {design.label} (config keys {design.method}.rcond, .solver, .ridge)",
                       rank, count, features, float(design.ridge), np.asarray(model.discarded_energy[g]),
                       choose_route(count, features, design.solver), getattr(design, "rcond", None))
    return ranks


# ----------------------------------------------------------------------------- orchestration


def _stack(trees):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)


def group_designs(built: Sequence[BuiltDesign]) -> list[list[int]]:
    """Indices of ``built`` grouped by static key, in order of first appearance."""
    groups: dict = {}
    for i, b in enumerate(built):
        groups.setdefault(b.key, []).append(i)
    return list(groups.values())


def check_windows(batch: TrialBatch, n_t: Sequence[int]) -> None:
    """Raises :class:`DataError` if some ``N_T`` leaves a trial without a prediction to score."""
    n_t = [int(v) for v in n_t]
    if not n_t or min(n_t) < 1:
        raise DataError(f"N_T values must be integers >= 1; got {n_t}")
    for name, rows in zip(batch.names, batch.lengths):
        pairs = int(rows) - 1
        if max(n_t) > pairs - 1:
            raise DataError(f"N_T = {max(n_t)} is too large for trial {name!r}: it has {rows} samples "
                            f"({pairs} pairs), so N_T must be at most {pairs - 1} to leave a step to predict. "
                            f"Lower --config.n_t or drop the trial.")


def _train_window(train: TrialBatch, dtype):
    Xs, Us, Xn, Un = [], [], [], []
    for i in range(train.X.shape[0]):
        T = int(train.lengths[i]) - 1
        X, U = train.X[i, : T + 1], train.U[i, :T]
        U_next = np.concatenate([U[1:], U[-1:]], axis=0)
        U_next = np.where(np.isfinite(U_next), U_next, U)
        Xs.append(X[:-1]); Us.append(U); Xn.append(X[1:]); Un.append(U_next)
    window = make_window(*(jnp.asarray(np.concatenate(a), dtype) for a in (Xs, Us, Xn, Un)))
    total = sum(len(a) for a in Xs)
    return window, {"pairs": int(window.count()), "skipped": total - int(window.count())}


def run_sweep(designs: Sequence[Design], data: TrialBatch, *, mode: str = "online",
              n_t: Sequence[int] = (5,), train: TrialBatch | None = None, horizon: int = 1,
              state_bounds=None, input_bounds=None, dtype=jnp.float32, devices=None,
              chunk_size: int | None = None, kernel: bool = True, capacity: int | None = None,
              inner_batch: int = 16, common_rows: bool = False, progress_fn: Callable[[int, int, str], None] | None = None,
              prior_data: TrialBatch | None = None) -> SweepResult:
    """Evaluates every design × ``N_T`` × trial (see module docstring).

    Args:
      designs: the designs (:func:`koopjax.evaluation.designs.designs_from_config`).
      data: evaluation trials (:func:`stack_trials`).
      mode: ``"online"`` or ``"offline"`` (then ``train`` is required and ``n_t`` unused).
      n_t: window lengths (online).
      train: training trials (offline).
      horizon: rollout length ``H``; 1 computes one-step errors only.
      state_bounds, input_bounds: ``(lo, hi)`` normalisation boxes of the states and inputs
        (default: the data's, :func:`data_bounds` — of ``train`` offline, of ``data`` online).
      dtype: computation dtype (float32; float64 needs ``jax_enable_x64``).
      devices: devices to shard the item axis over (default ``jax.devices()``).
      chunk_size: items per compiled call (default: a whole group at once); equal-size chunks
        share one compilation.
      kernel: use the kernel route for ACD-EDMD designs (online, ``H = 1``): with ridge > 0 its
        Cholesky, at ridge 0 its LAPACK-free pseudo-inverse up to ``AUTO_KERNEL_MAX["jacobi"]``.
      capacity: online window capacity (default ``max(n_t)``); results do not depend on it.
      inner_batch: items vectorised together inside one device's share (a ``lax.map`` over
        chunks of this size); results do not depend on it, speed does.
      common_rows: score every ``N_T`` on the same steps ``t >= max(n_t)`` (for comparing
        or selecting across ``N_T``); default: each ``N_T`` from ``t = N_T`` (the paper's MSE).
      progress_fn: called ``progress_fn(done_items, total_items, group_label)``.
      prior_data: trials the adaptive methods fit their prior on (online mode; default
        ``train``). It does not change the normalisation bounds, so the other rows are
        unaffected by it.

    Returns:
      :class:`SweepResult`.

    Raises:
      ConfigError: an invalid design. DataError: ``N_T`` too large for a trial, or a mode or
      training set that does not fit. SweepInterrupted: a later group failed or was
      interrupted after earlier groups finished (it carries their results).
    """
    if mode not in MODES:
        raise DataError(f"mode must be one of {MODES}; got {mode!r}")
    designs = list(designs)
    if not designs:
        raise DataError("run_sweep: no designs to evaluate")
    n, m = data.X.shape[-1], data.U.shape[-1]
    if mode == "online":
        check_windows(data, n_t)
        n_t = tuple(int(v) for v in n_t)
    else:
        if train is None:
            raise DataError("offline mode needs a training dataset (train=...)")
        if train.state_names != data.state_names or train.input_names != data.input_names:
            raise DatasetFormatError(f"training and evaluation datasets have different columns: "
                                     f"{train.state_names + train.input_names} vs {data.state_names + data.input_names}")
        n_t = (0,)
    source = train if mode == "offline" else data
    from_data = "training data" if mode == "offline" else "evaluation data"
    norm = {"state_source": from_data if state_bounds is None else "given",
            "input_source": from_data if input_bounds is None else "given"}
    state_bounds = data_bounds(source, field="X") if state_bounds is None else state_bounds
    input_bounds = data_bounds(source, field="U") if input_bounds is None else input_bounds
    norm.update(state=tuple(np.broadcast_to(np.asarray(b, float), (n,)) for b in state_bounds),
                input=tuple(np.broadcast_to(np.asarray(b, float), (m,)) for b in input_bounds))
    use_kernel = kernel and mode == "online" and horizon == 1
    prior_batch = train if prior_data is None else prior_data
    prior_window = None
    if prior_batch is not None and any(d.method in ADAPTIVE_METHODS for d in designs):
        prior_window = _train_window(prior_batch, dtype)[0]
    D, K, B, L = len(designs), len(n_t), data.X.shape[0], data.X.shape[1]
    if mode == "online":
        capacity = max(n_t) if capacity is None else int(capacity)
        if capacity < max(n_t):
            raise DataError(f"run_sweep: capacity {capacity} is smaller than the largest N_T {max(n_t)}")
    built = [build_design(d, n, m, state_bounds=state_bounds, input_bounds=input_bounds, dtype=dtype,
                          kernel=use_kernel, prior_window=prior_window,
                          kernel_capacity=capacity if use_kernel else None) for d in designs]
    mesh = S.batch_mesh(devices)
    lanes = int(mesh.devices.size)
    inner = max(1, min(int(inner_batch), -(-D * K * B // lanes)))  # never pad far past the items
    Xd = S.replicate(jnp.asarray(data.X, dtype), mesh)
    Ud = S.replicate(jnp.asarray(data.U, dtype), mesh)
    lengths = S.replicate(jnp.asarray(data.lengths, jnp.int32), mesh)
    n_ts = S.replicate(jnp.asarray(n_t, jnp.int32), mesh)
    score_from = S.replicate(jnp.asarray(max(n_t) if common_rows else 0, jnp.int32), mesh)
    out = {"sse": np.zeros((D, K, B, n)), "count": np.zeros((D, K, B), np.int64),
           "skipped": np.zeros((D, K, B), np.int64), "P": np.full((D, K, B, L, n), np.nan),
           "unresolved": np.zeros((D, K, B), np.int64)}
    if horizon > 1:
        out["rollout_sse"] = np.zeros((D, K, B, horizon, n))
        out["rollout_count"] = np.zeros((D, K, B, horizon), np.int64)
    train_info, window = None, None
    if mode == "offline":
        window, train_info = _train_window(train, dtype)
        if train_info["pairs"] == 0:
            raise DataError("offline mode: the training dataset has no finite snapshot pair")
        capacity = int(window.X.shape[0])
    groups = group_designs(built)
    total = D * K * B
    records = []
    finished: list[int] = []
    try:
        _run_groups(groups, built, designs, data, mode, dtype, capacity, window, lanes, inner, mesh, K, B,
                    chunk_size, horizon, (Xd, Ud, lengths, n_ts, score_from), out, records, finished,
                    progress_fn, total)
        # Kernel-route designs whose ridge the precision does not resolve in some window (their
        # Cholesky dropped samples): recomputed on the per-window LAPACK route, as
        # online_predictions(method="auto") does.
        redo = [i for i in range(D) if built[i].route == "kernel" and out["unresolved"][i].any()]
        if redo:
            for i in redo:
                built[i] = build_design(designs[i], n, m, state_bounds=state_bounds, input_bounds=input_bounds,
                                        dtype=dtype, kernel=False, prior_window=prior_window, kernel_capacity=None)
            again = [[i for i in g if i in redo] for g in group_designs(built)]
            _run_groups([g for g in again if g], built, designs, data, mode, dtype, capacity, window, lanes, inner,
                        mesh, K, B, chunk_size, horizon, (Xd, Ud, lengths, n_ts, score_from), out, records,
                        finished, progress_fn, len(redo) * K * B)
    except BaseException as err:  # noqa: BLE001 - re-raised, with the finished part attached
        if not finished:
            raise
        keep = sorted(set(finished))
        part = SweepResult(mode, [designs[i] for i in keep], n_t, data.names, data.state_names, out["sse"][keep],
                           out["count"][keep], out["skipped"][keep], out["P"][keep],
                           out["rollout_sse"][keep] if "rollout_sse" in out else None,
                           out["rollout_count"][keep] if "rollout_count" in out else None,
                           train_info, records, data.units, norm, True)
        missing = [designs[i].label for i in range(D) if i not in set(keep)]
        raise SweepInterrupted(part, err, missing) from err
    return SweepResult(mode, designs, n_t, data.names, data.state_names, out["sse"], out["count"],
                       out["skipped"], out["P"], out.get("rollout_sse"), out.get("rollout_count"),
                       train_info, records, data.units, norm)


def _run_groups(groups, built, designs, data, mode, dtype, capacity, window, lanes, inner, mesh, K, B, chunk_size,
                horizon, device_data, out, records, finished, progress_fn, total):
    """The group loop of :func:`run_sweep`: fills ``out``, ``records`` and ``finished`` in place."""
    Xd, Ud, lengths, n_ts, score_from = device_data
    done = 0
    for members in groups:
        first = built[members[0]]
        t0 = time.perf_counter()
        offline_ranks = None
        if first.route == "kernel":
            stacked = _stack([built[i].arrays for i in members])
            run = partial(_kernel_group, capacity=capacity, solver=first.key[2], lanes=lanes, inner=inner)
        else:
            est = first.static
            init_window = (sliding_window(pair_arrays(jnp.asarray(data.X[0], dtype), jnp.asarray(data.U[0], dtype),
                                                      capacity), 0, capacity, capacity)
                           if mode == "online" else window)
            stacked = _stack([built[i].static.init(init_window) for i in members])
            if mode == "offline" and first.design.method not in ADAPTIVE_METHODS:
                stacked = _fit_group(stacked, window, fit=est.fit)  # adaptive designs start at their prior
                offline_ranks = _offline_ranks(stacked, [designs[i] for i in members])
            run = partial(_estimator_group, fit=est.fit, predict=est.predict, capacity=capacity,
                          route=first.route, horizon=horizon, refit=mode == "online", lanes=lanes, inner=inner)
        stacked = S.replicate(stacked, mesh)
        items = np.array([(g, k, b) for g in range(len(members)) for k in range(K) for b in range(B)], np.int32)
        size = len(items) if chunk_size is None else int(chunk_size)
        for start in range(0, len(items), size):
            chunk = items[start:start + size]
            # pad every call to the same multiple of (devices x inner): one compilation per group
            padded = -(-size // (lanes * inner)) * lanes * inner
            full = np.concatenate([chunk, np.repeat(chunk[:1], padded - len(chunk), 0)])
            res = run(stacked, Xd, Ud, lengths, n_ts, score_from, *(S.shard_batch(full[:, j], mesh) for j in range(3)))
            res = S.gather(res, len(chunk))
            dd = np.asarray([members[g] for g in chunk[:, 0]])
            kk, bb = chunk[:, 1], chunk[:, 2]
            for name, arr in res.items():
                out[name][dd, kk, bb] = arr
            done += len(chunk)
            if progress_fn is not None:
                progress_fn(done, total, first.design.label)
        records.append({"designs": [designs[i].label for i in members], "route": first.route,
                        "items": len(items), "seconds": time.perf_counter() - t0, "dtype": np.dtype(dtype).name})
        numerics = {designs[i].label: built[i].numerics for i in members if built[i].numerics is not None}
        if numerics:
            records[-1]["numerics"] = numerics
        if offline_ranks:
            records[-1]["offline_rank"] = offline_ranks
        for i in members if first.route == "kernel" else ():
            bad = int(out["unresolved"][i].sum())
            if bad:
                records[-1].setdefault("unresolved_windows", {})[designs[i].label] = bad
                warnings.warn(f"sweep: {designs[i].label}: its ridge is below what {np.dtype(dtype).name} resolves "
                              f"in {bad} window fits (the kernel route's Cholesky dropped samples there); "
                              "recomputed on the per-window LAPACK route. Raise the ridge, or compute in float64",
                              RankWarning, stacklevel=2)
        finished.extend(members)


def evaluate_loop(designs: Sequence[Design], data: TrialBatch, **kwargs) -> SweepResult:
    """The same sweep one design, one ``N_T`` and one trial at a time (a reference; slow).

    Every (design, ``N_T``, trial) is a separate :func:`run_sweep` call with a single item,
    so nothing is batched across designs, ``N_T`` values or trials; the results are assembled in
    the same layout. Tests compare it with :func:`run_sweep`.
    """
    designs = list(designs)
    mode = kwargs.get("mode", "online")
    n_t = tuple(kwargs.pop("n_t", (5,))) if mode == "online" else (0,)
    if mode == "online":
        kwargs.setdefault("capacity", max(n_t))
    source = kwargs.get("train") if mode == "offline" else data
    if kwargs.get("state_bounds") is None:
        kwargs["state_bounds"] = data_bounds(source, field="X")
    if kwargs.get("input_bounds") is None:
        kwargs["input_bounds"] = data_bounds(source, field="U")
    parts = {}
    for di, d in enumerate(designs):
        for ki, k in enumerate(n_t):
            for bi, name in enumerate(data.names):
                one = data._replace(names=(name,), X=data.X[bi:bi + 1], U=data.U[bi:bi + 1],
                                    lengths=data.lengths[bi:bi + 1])
                if mode == "online":
                    r = run_sweep([d], one, n_t=(k,), **kwargs)
                else:
                    r = run_sweep([d], one, **kwargs)
                parts[di, ki, bi] = r
    first = next(iter(parts.values()))
    D, K, B, L, n = len(designs), len(n_t), len(data.names), data.X.shape[1], data.X.shape[2]
    sse, count, skipped = np.zeros((D, K, B, n)), np.zeros((D, K, B), np.int64), np.zeros((D, K, B), np.int64)
    P = np.full((D, K, B, L, n), np.nan)
    H = None if first.rollout_sse is None else first.rollout_sse.shape[3]
    rs = None if H is None else np.zeros((D, K, B, H, n))
    rc = None if H is None else np.zeros((D, K, B, H), np.int64)
    for (di, ki, bi), r in parts.items():
        sse[di, ki, bi], count[di, ki, bi], skipped[di, ki, bi] = r.sse[0, 0, 0], r.count[0, 0, 0], r.skipped[0, 0, 0]
        P[di, ki, bi, : r.predictions.shape[3]] = r.predictions[0, 0, 0]
        if H is not None:
            rs[di, ki, bi], rc[di, ki, bi] = r.rollout_sse[0, 0, 0], r.rollout_count[0, 0, 0]
    return SweepResult(first.mode, designs, n_t, data.names, data.state_names, sse, count, skipped, P, rs, rc,
                       first.train, [], data.units, first.normalisation)
