"""Contracts of the GA operators (pure JAX, no physics)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_biped import config, genotype
from mjx_biped.evolution import ga

pytestmark = pytest.mark.fast  # make test-fast: this module's tests are all quick

SIG = slice(18, 114, 19)
PAPER = genotype.Layout()


def _cfg(preset="paper", **kw):
    over = {"ga.preset": preset, "ga.population": 150, "runs": 3}
    over.update({f"ga.{k}": v for k, v in kw.items()})
    return config.resolve(overrides=over)


def _evaluated(cfg, seed=0):
    s = ga.init(jax.random.PRNGKey(seed), cfg.ga, cfg.runs, PAPER)
    fit = jax.random.normal(jax.random.PRNGKey(seed + 1), s.fitness.shape)
    return ga.tell(s, s.genomes, s.legs, fit, cfg.ga)[0]


@pytest.mark.parametrize("preset,n_elite", [("paper", 30), ("original", 22)])
def test_elites_survive_unchanged(preset, n_elite):
    cfg = _cfg(preset)
    s = _evaluated(cfg)
    assert ga.sizes(cfg.ga) == (30, n_elite)
    g, b, _ = ga.ask(jax.random.PRNGKey(5), s, cfg.ga, PAPER)
    assert np.array_equal(g[:, :n_elite], s.genomes[:, :n_elite])
    assert np.array_equal(b[:, :n_elite], s.legs[:, :n_elite])
    assert not np.any(np.all(np.asarray(g[:, n_elite:]) == np.asarray(s.genomes[:, n_elite:]), axis=-1))


@pytest.mark.parametrize("preset", ["paper", "original"])
def test_children_come_from_the_top_20_percent(preset):
    cfg = _cfg(preset, mutation_scale=0.0)  # no noise: every gene is copied from a parent
    s = _evaluated(cfg)
    g, _, _ = ga.ask(jax.random.PRNGKey(7), s, cfg.ga, PAPER)
    par, el = ga.sizes(cfg.ga)
    for r in range(cfg.runs):
        top = np.asarray(s.genomes[r, :par])
        rest = np.asarray(s.genomes[r, par:])
        for child in np.asarray(g[r, el:]):
            from_top = np.any(np.isclose(child[None, :], top), axis=0)
            assert from_top.all()
            if rest.size:
                assert not np.any(np.all(np.isclose(child[None], rest), axis=1))


def test_tell_ranks_best_first_and_nonfinite_last():
    cfg = _cfg()
    s = ga.init(jax.random.PRNGKey(0), cfg.ga, cfg.runs, PAPER)
    fit = np.random.default_rng(0).normal(size=s.fitness.shape).astype(np.float32)
    fit[0, 3], fit[1, 0] = np.nan, np.inf
    t, order = ga.tell(s, s.genomes, s.legs, jnp.asarray(fit), cfg.ga)
    f = np.asarray(t.fitness)
    assert np.all(np.diff(f, axis=1) <= 0)
    assert f[0, -1] == -np.inf and f[1, -1] == -np.inf and np.isfinite(f[2]).all()
    best = np.argmax(np.where(np.isfinite(fit[2]), fit[2], -np.inf))
    assert np.array_equal(t.genomes[2, 0], s.genomes[2, best])
    # The order returned is the one imposed: slot i holds evaluated individual order[:, i].
    assert np.array_equal(np.asarray(t.genomes), np.take_along_axis(np.asarray(s.genomes), np.asarray(order)[..., None], 1))
    ranked = np.take_along_axis(np.where(np.isfinite(fit), fit, -np.inf), np.asarray(order), 1)
    assert np.array_equal(np.asarray(t.fitness)[:, :5], ranked[:, :5])


def test_mutation_rates_adapt_and_stay_positive():
    cfg = _cfg(mutation_scale=20.0)  # huge steps drive many rates below zero
    s = _evaluated(cfg)
    g, b, _ = ga.ask(jax.random.PRNGKey(3), s, cfg.ga, PAPER)
    sig = np.asarray(g[..., SIG])
    assert np.all(sig > 0) and np.any(sig == cfg.ga.sigma_floor)
    old = np.asarray(s.genomes[..., SIG])
    assert len(np.unique(sig)) > len(np.unique(old))  # rates evolve, per controller
    assert np.all(np.asarray(b[..., 1]) > 0)
    assert np.all((np.asarray(b[..., 0]) >= 1.0) & (np.asarray(b[..., 0]) <= 2.0))


def test_initial_population_per_preset():
    p, o = _cfg("paper"), _cfg("original")
    sp = ga.init(jax.random.PRNGKey(0), p.ga, p.runs, PAPER)
    so = ga.init(jax.random.PRNGKey(0), o.ga, o.runs, PAPER)
    assert np.all(np.asarray(sp.genomes[..., SIG]) == np.float32(0.1))   # paper: sigma 0.1
    sig = np.asarray(so.genomes[..., SIG])                                 # code: N(c0, 0.01) per run
    centres = sig.reshape(o.runs, -1).mean(1)
    assert np.allclose(centres, np.round(centres, 2), atol=0.004) and sig.std() > 0.005
    w = np.asarray(sp.genomes).reshape(-1, 6, 19)[..., :18]
    assert set(np.round(np.unique(w) * 100).astype(int)) <= set(range(-5, 6))
    assert np.allclose(w * 100, np.round(w * 100), atol=1e-4)
    legs = np.asarray(sp.legs[..., 0])
    assert np.allclose(legs * 10, np.round(legs * 10), atol=1e-4) and legs.min() >= 1 and legs.max() <= 2
    assert len(np.unique(np.round(legs, 3))) == 11


def _crossover_children(preset):
    cfg = _cfg(preset, mutation_scale=0.0, p_mutation_only=0.0, p_crossover_only=1.0)
    s = _evaluated(cfg)
    g, _, _ = ga.ask(jax.random.PRNGKey(11), s, cfg.ga, PAPER)
    par, el = ga.sizes(cfg.ga)
    return np.asarray(g[0, el:]), np.asarray(s.genomes[0, :par])


def _segments(child, parents):
    """Number of switches between parents along the genome for one child."""
    src = np.isclose(child[:, None], parents.T)  # (genes, parents): which parents gene j may come from
    # Greedy: count how often the set of possible sources must change.
    switches, cur = 0, src[0]
    for row in src[1:]:
        nxt = cur & row
        if not nxt.any():
            switches, nxt = switches + 1, row
        cur = nxt
    return switches


def test_crossover_modes_take_effect():
    single, parents = _crossover_children("paper")
    uniform, parents_u = _crossover_children("original")
    assert max(_segments(c, parents) for c in single) <= 1          # single point: one cut at most
    assert np.mean([_segments(c, parents_u) for c in uniform]) > 10  # uniform: many switches


def test_sigma_source_and_parent_pool_take_effect():
    base = _cfg("original")  # per-run sigma centres: parents' and slots' rates differ
    s = _evaluated(base)
    key = jax.random.PRNGKey(2)
    outs = {}
    for src in ("parent", "slot"):
        for pool in ("frozen", "in_place"):
            c = dataclasses.replace(base.ga, sigma_source=src, parent_pool=pool)
            outs[src, pool] = np.asarray(ga.ask(key, s, c, PAPER)[0])
    assert not np.allclose(outs["parent", "frozen"], outs["slot", "frozen"])
    assert not np.allclose(outs["parent", "frozen"], outs["parent", "in_place"])
    # With sigma from the slot, a mutation-only child's step scales with the replaced individual's sigma.
    c = dataclasses.replace(base.ga, sigma_source="slot", parent_pool="frozen", p_mutation_only=1.0,
                            p_crossover_only=0.0)
    genomes = s.genomes.at[:, 100:, 18::19].set(1e-9)
    s2 = dataclasses.replace(s, genomes=genomes)
    g = np.asarray(ga.ask(key, s2, c, PAPER)[0])
    top = np.asarray(s2.genomes[:, :30])
    # Children in slots >= 100 moved by ~1e-10 at most: they equal a parent to 1e-6.
    for child in g[0, 100:]:
        assert np.min(np.max(np.abs(top[0] - child), axis=1)[:, None]) < 1e-6


def test_winner_from_the_last_10_percent_of_generations():
    cfg = _cfg(generations=20)
    s = ga.init(jax.random.PRNGKey(0), cfg.ga, cfg.runs, PAPER)
    best_late = -np.inf
    for gen in range(21):
        fit = jnp.full(s.fitness.shape, 0.0).at[:, 0].set(100.0 - gen)  # early generations are better
        if gen == 0:
            g, b = s.genomes, s.legs
        else:
            g, b, _ = ga.ask(jax.random.PRNGKey(gen), s, cfg.ga, PAPER)
        s = ga.tell(s, g, b, fit, cfg.ga)[0]
        if gen > 20 - 2:
            best_late = max(best_late, 100.0 - gen)
    assert ga.n_winner_generations(cfg.ga) == 2
    assert np.all(np.asarray(s.winner_fitness) == best_late)   # 81 from gen 19, not 100 from gen 0
    assert np.all(np.asarray(s.winner_generation) == 19)
