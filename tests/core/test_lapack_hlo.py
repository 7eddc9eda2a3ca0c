"""No two independent LAPACK factorisations in one compiled loop body (issue 14 §1).

jaxlib 0.10.x runs a batched LAPACK custom call by splitting the batch into chunks queued on
XLA's intra-op thread pool and blocking the calling pool thread until they finish. Two such
calls that XLA may run concurrently (no data dependence between them) can block every pool
thread at once: a deadlock, seen on a 2-core machine. The checker below reads the optimised
HLO of a compiled function and enforces the rule:

    In every HLO computation, any two "LAPACK-bearing" instructions are ordered by data
    dependence (one is reachable from the other through operands).

An instruction is LAPACK-bearing when it is a ``custom-call`` whose ``custom_call_target``
contains ``lapack``, or when it calls a computation (``while`` body, ``call``, fusion,
conditional branch, ...) that contains one, transitively. Instructions of different
computations never run concurrently unless their callers do, which the rule on the caller
covers. A loop body with a single factorisation satisfies the rule trivially.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import koopjax as kj
from koopjax.estimators.base import make_window
from koopjax.estimators.edmd import EDMDOptions, fit_window
from koopjax.estimators.edmdc import edmdc_estimator
from koopjax.evaluation import sweep as sweep_module
from koopjax.evaluation.designs import Design
from koopjax.evaluation.sweep import TrialBatch, run_sweep
from koopjax.models import lstm_estimator, persistence_estimator, sindy_estimator

_HEADER = re.compile(r"^(?:ENTRY\s+)?%([\w.\-]+)\s*\(.*\)\s*->.*\{\s*$")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%([\w.\-]+)\s*=\s*(.*)$")
_NAME = re.compile(r"%([\w.\-]+)")


def parse_hlo(text: str) -> dict[str, dict[str, tuple[str, list[str]]]]:
    """Computations of an HLO module: ``{computation: {instruction: (text, referenced names)}}``."""
    comps: dict = {}
    current = None
    for line in text.splitlines():
        head = _HEADER.match(line)
        if head:
            current = comps.setdefault(head.group(1), {})
            continue
        if current is None:
            continue
        if line.strip() == "}":
            current = None
            continue
        ins = _INSTR.match(line)
        if ins:
            body = ins.group(2).split(", metadata=")[0]
            current[ins.group(1)] = (body, _NAME.findall(body))
    return comps


def unordered_lapack_pairs(text: str) -> list[tuple[str, str, str]]:
    """``(computation, a, b)`` for every pair of LAPACK-bearing instructions not ordered by data."""
    comps = parse_hlo(text)
    bearing: dict[str, bool] = {}

    def has_lapack(comp: str, stack=()) -> bool:
        if comp not in bearing:
            bearing[comp] = False
            bearing[comp] = any(_is_lapack(comp, i, stack) for i in comps.get(comp, {}))
        return bearing[comp]

    def _is_lapack(comp, name, stack=()) -> bool:
        body, refs = comps[comp][name]
        if "custom-call" in body and re.search(r'custom_call_target="[^"]*lapack', body):
            return True
        return any(r in comps and r != comp and r not in stack and has_lapack(r, stack + (comp,))
                   for r in refs)

    bad = []
    for comp, instrs in comps.items():
        marked = [n for n in instrs if _is_lapack(comp, n)]
        if len(marked) < 2:
            continue
        deps = {n: [r for r in refs if r in instrs and r != n] for n, (_, refs) in instrs.items()}
        ancestors: dict[str, set] = {}

        def anc(n):
            if n not in ancestors:
                ancestors[n] = set()
                out = set()
                for r in deps[n]:
                    out.add(r)
                    out |= anc(r)
                ancestors[n] = out
            return ancestors[n]

        for i, a in enumerate(marked):
            for b in marked[i + 1:]:
                if a not in anc(b) and b not in anc(a):
                    bad.append((comp, a, b))
    return bad


def lapack_count(text: str) -> int:
    return len(re.findall(r'custom_call_target="[^"]*lapack', text))


def compiled_text(fn, *args) -> str:
    return jax.jit(fn).lower(*args).compile().as_text()


# ----------------------------------------------------------------------------- the checker itself


def test_checker_flags_independent_and_accepts_dependent_factorisations():
    A = jnp.eye(4)[None].repeat(3, 0) * jnp.arange(1.0, 4.0)[:, None, None]
    independent = compiled_text(lambda a: (jnp.linalg.eigh(a)[0], jnp.linalg.eigh(2 * a + 1)[0]), A)
    dependent = compiled_text(lambda a: jnp.linalg.eigh(a + jnp.linalg.eigh(a)[0][..., :1, None])[0], A)
    in_loop = compiled_text(lambda a: jax.lax.map(lambda b: (jnp.linalg.eigh(b)[0], jnp.linalg.cholesky(b + 5)),
                                                  a[None].repeat(2, 0)), A)
    assert lapack_count(independent) == 2 and len(unordered_lapack_pairs(independent)) == 1
    assert lapack_count(dependent) == 2 and unordered_lapack_pairs(dependent) == []
    assert lapack_count(in_loop) >= 2 and len(unordered_lapack_pairs(in_loop)) >= 1


# ----------------------------------------------------------------------------- every estimator


def _windows(rng, batch=4, capacity=6, n=3, m=2, dtype=jnp.float32):
    ws = [make_window(rng.normal(size=(capacity, n)), rng.uniform(0.2, 0.35, (capacity, m)),
                      rng.normal(size=(capacity, n)), rng.uniform(0.2, 0.35, (capacity, m))) for _ in range(batch)]
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a).astype(dtype), *ws)


def _vmapped_fit_text(est, windows):
    one = jax.tree_util.tree_map(lambda a: a[0], windows)
    params = est.init(one)
    return compiled_text(jax.vmap(est.fit, in_axes=(None, 0)), params, windows)


@pytest.mark.parametrize("with_koopman", [False, True])
@pytest.mark.parametrize("capacity", [6, 40])     # dual (M < N) and primal routes
def test_edmd_fit_has_one_factorisation(rng, with_koopman, capacity):
    d = kj.polynomial_dictionary(3, 2, input_dim=2).with_bounds((-3, 3), (0.2, 0.35))
    windows = _windows(rng, capacity=capacity)
    prior = jnp.zeros((d.dim, 3), jnp.float32)
    fn = jax.vmap(lambda w: fit_window(d, w, EDMDOptions(ridge=1e-3), prior, with_koopman=with_koopman))
    text = compiled_text(fn, windows)
    assert lapack_count(text) >= 1
    assert unordered_lapack_pairs(text) == []


def test_edmd_fit_with_prior_koopman_has_one_factorisation(rng):
    """``fit_edmd(prior=model)`` pulls the readout and K toward the prior in one solve."""
    d = kj.polynomial_dictionary(3, 2, input_dim=2).with_bounds((-3, 3), (0.2, 0.35))
    prior, prior_k = jnp.ones((d.dim, 3), jnp.float32), jnp.ones((d.dim, d.dim), jnp.float32)
    fn = jax.vmap(lambda w: fit_window(d, w, EDMDOptions(ridge=1e-3), prior, with_koopman=True,
                                       prior_koopman=prior_k))
    text = compiled_text(fn, _windows(rng, capacity=40))
    assert lapack_count(text) >= 1
    assert unordered_lapack_pairs(text) == []


@pytest.mark.parametrize("capacity", [6, 40])
def test_structured_edmd_fit_has_one_factorisation(rng, capacity):
    """An input-structured fit solves its target groups with one batched factorisation."""
    from koopjax.dictionaries.structure import as_structure

    d = kj.polynomial_dictionary(3, 2, input_dim=2).with_bounds((-3, 3), (0.2, 0.35))
    structure = as_structure([[True, False, True], [False, True, False]], 2, 3)
    fn = jax.vmap(lambda w: fit_window(d, w, EDMDOptions(ridge=1e-3, structure=structure), None,
                                       with_koopman=True))
    text = compiled_text(fn, _windows(rng, capacity=capacity))
    assert lapack_count(text) >= 1
    assert unordered_lapack_pairs(text) == []


def test_edmd_estimator_and_edmdc_fits_have_one_factorisation(rng):
    windows = _windows(rng)
    d = kj.polynomial_dictionary(3, 2, input_dim=2).with_bounds((-3, 3), (0.2, 0.35))
    for est in (kj.edmd_estimator(d), edmdc_estimator(kj.polynomial_dictionary(3, 2).with_bounds((-3, 3)))):
        text = _vmapped_fit_text(est, windows)
        assert lapack_count(text) >= 1
        assert unordered_lapack_pairs(text) == []


@pytest.mark.parametrize("make", [lambda: sindy_estimator(solver="admm"), lambda: sindy_estimator(solver="fista"),
                                  lambda: lstm_estimator(hidden=4, num_steps=3), persistence_estimator],
                         ids=["sindy_admm", "sindy_fista", "lstm", "persistence"])
def test_baseline_fits_have_no_unordered_factorisations(rng, make):
    text = _vmapped_fit_text(make(), _windows(rng))
    assert unordered_lapack_pairs(text) == []


# ----------------------------------------------------------------------------- the sweep's group bodies


def _batch(rng, trials=3, rows=24):
    X = np.zeros((trials, rows, 9))
    U = rng.uniform(0.2, 0.35, (trials, rows - 1, 2))
    for b in range(trials):
        bend = rng.uniform(0.15, 0.3, 3)
        for t in range(rows):
            X[b, t] = np.concatenate([[40 * np.cos(1.5 * q), 40 * np.sin(1.5 * q), -80 + 30 * q] for q in bend])
            if t < rows - 1:
                bend = bend + 0.4 * (np.array([U[b, t, 0], U[b, t, 1], U[b, t, 0]]) * 2.5 - bend)
    names = tuple(f"x{i}" for i in range(9))
    return TrialBatch(tuple(f"trial{i}" for i in range(trials)), X, U, np.full(trials, rows), names, ("u1", "u2"))


def test_sweep_group_bodies_have_no_unordered_factorisations(rng, monkeypatch):
    """Lowers every compiled group of a design-sweep-shaped run (EDMDc as in the hang report)."""
    texts = []
    original = sweep_module._estimator_group

    def capture(*args, **kwargs):
        texts.append((kwargs.get("route"), original.lower(*args, **kwargs).compile().as_text()))
        return original(*args, **kwargs)

    monkeypatch.setattr(sweep_module, "_estimator_group", capture)
    designs = [Design("edmdc", "identity"), Design("edmdc", "polynomial"), Design("edmdc", "polynomial", ridge=1e-4),
               Design("acd_edmd", "gripper"), Design("acd_edmd", "gripper", ridge=1e-4, prior="previous"),
               Design("sindy", alpha=1e-2), Design("persistence")]
    run_sweep(designs, _batch(rng), n_t=(3, 5), common_rows=True)
    assert len(texts) >= 4
    for route, text in texts:
        assert unordered_lapack_pairs(text) == [], route


@pytest.mark.parametrize("kind", ["prior", "gated", "kalman"])
def test_adaptive_fits_have_no_unordered_factorisations(rng, kind):
    d = kj.polynomial_dictionary(3, 2, input_dim=2).with_bounds((-3, 3), (0.2, 0.35))
    X, U = rng.normal(size=(60, 3)), rng.uniform(0.2, 0.35, (60, 2))
    prior = kj.fit_prior(d, X[:-1], U[:-1], X[1:])
    est = kj.adaptive_estimator(d, prior, kind)
    text = _vmapped_fit_text(est, _windows(rng))
    assert unordered_lapack_pairs(text) == []
