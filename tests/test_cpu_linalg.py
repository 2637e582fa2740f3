"""Issue 13: CPU linear algebra without LAPACK (no thread-pool deadlock), with the same results."""

from __future__ import annotations

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import random_genomes
from mjx_biped import cpu_linalg


def _custom_calls(compiled_text: str) -> set[str]:
    return set(re.findall(r'custom_call_target="([^"]+)"', compiled_text))


@pytest.mark.parametrize("n", [12, 15])
def test_cholesky_solve_matches_float64_reference(n):
    rng = np.random.default_rng()  # fresh inputs on every run: the function must hold for any
    x = rng.normal(size=(7, n, n))
    a = (x @ np.swapaxes(x, 1, 2) + n * np.eye(n)).astype(np.float32)
    b = rng.normal(size=(7, n)).astype(np.float32)
    solve = jax.jit(jax.vmap(lambda a, b: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b)))
    assert not any(t.startswith("lapack") for t in _custom_calls(solve.lower(a, b).compile().as_text()))
    want = np.linalg.solve(a.astype(np.float64), b.astype(np.float64)[..., None])[..., 0]
    got = np.asarray(solve(a, b), np.float64)
    assert np.max(np.abs(got - want)) / np.max(np.abs(want)) < 1e-5
    lo = np.asarray(jax.jit(jnp.linalg.cholesky)(a), np.float64)
    assert np.allclose(np.triu(lo, 1), 0) and np.allclose(lo @ np.swapaxes(lo, 1, 2), a, rtol=1e-4, atol=1e-4)
    assert np.isnan(np.asarray(cpu_linalg.cholesky(jnp.asarray(-a[0])))).all()  # not positive definite


@pytest.mark.parametrize("left_side", [True, False])
@pytest.mark.parametrize("lower", [True, False])
@pytest.mark.parametrize("transpose_a", [True, False])
def test_triangular_solve_every_form(left_side, lower, transpose_a):
    rng = np.random.default_rng()
    a = rng.normal(size=(3, 9, 9)) + 9 * np.eye(9)
    a = np.tril(a) if lower else np.triu(a)
    b = rng.normal(size=(3, 9, 4) if left_side else (3, 4, 9))
    got = cpu_linalg.triangular_solve(jnp.asarray(a), jnp.asarray(b), left_side=left_side, lower=lower,
                                      transpose_a=transpose_a, conjugate_a=False, unit_diagonal=False)
    op = np.swapaxes(a, 1, 2) if transpose_a else a
    want = np.linalg.solve(op, b) if left_side else np.swapaxes(np.linalg.solve(np.swapaxes(op, 1, 2),
                                                                                np.swapaxes(b, 1, 2)), 1, 2)
    assert np.allclose(np.asarray(got), want, rtol=1e-4, atol=1e-5)


def test_the_400_world_batch_that_hung_compiles_without_lapack_and_runs():
    """The sq + sq-r batch of the smoke protocol (400 worlds, per-world legs), which wedged XLA-CPU:
    its program holds no LAPACK call (so no pool worker can block waiting on the pool) and runs."""
    from mjx_biped.evolution import evaluator
    from mjx_biped.studies import protocol
    from mjx_biped import genotype

    cfgs = [protocol.condition_config(n, Path("unused"), "smoke", overrides={"sim.lifetime": 0.1})
            for n in ("sq", "sq-r")]
    ev = evaluator.Evaluator(cfgs)
    rng = np.random.default_rng(0)
    shape = (cfgs[0].runs, cfgs[0].ga.population)
    genomes = [random_genomes(rng, shape) for _ in cfgs]
    bodies = [np.stack([rng.uniform(1, 2, shape), np.full(shape, 0.1)], -1).astype(np.float32) for _ in cfgs]
    assert sum(g.shape[0] * g.shape[1] for g in genomes) == 400
    weights = genotype.weights(np.concatenate([g.reshape(-1, 114) for g in genomes]), genotype.layout_of(cfgs[0]))
    mx = ev.model_for(bodies)
    compiled = ev.fn.lower(mx, ev.data0, weights).compile()
    calls = _custom_calls(compiled.as_text())
    assert not [t for t in calls if "lapack" in t], calls
    out = compiled(mx, ev.data0, weights)[0]
    assert np.isfinite(np.asarray(out.fitness)).all() and (np.asarray(out.steps) == cfgs[0].n_steps).all()
