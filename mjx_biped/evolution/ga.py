"""The self-adaptive genetic algorithm as pure JAX functions: ``init / ask / tell``.

Independent runs are stacked on a leading axis R; every function works on all runs at once.
Genotypes (:mod:`mjx_biped.genotype`): the controller genome (114 genes: 6 controllers x 19 input
weights, the 19th being the controller's own mutation rate sigma_c; any
:class:`~mjx_biped.genotype.Layout`, e.g. the lateral body's 7 x 21) and the body genotype
(:class:`~mjx_biped.genotype.BodyLayout`: the paper's [leg multiplier, sigma_b], or a ``[morph]``
table's genes, each with its own mutation rate, mutated and crossed over as the leg gene is).
Follows section 5 of the paper and the original code (docs/deviations.md); the paper/original differences are
fields of :class:`~mjx_biped.config.GAConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp

from .. import genotype
from ..config import GAConfig
from ..genotype import LEG_MIN, BodyLayout

PAPER_BODY = BodyLayout()  # the paper's leg genotype


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class GAState:
    """Population of R runs, sorted best-first within each run after every :func:`tell`."""

    genomes: jax.Array           # (R, P, G): G = 114 in the paper's layout
    legs: jax.Array              # (R, P, 2K): the body genotype (genotype.BodyLayout; the paper's leg: K = 1)
    fitness: jax.Array           # (R, P); -inf before the first evaluation
    generation: jax.Array        # int32: index of the last evaluated generation (-1 before)
    winner_genome: jax.Array     # (R, 114)
    winner_legs: jax.Array       # (R, 2K)
    winner_fitness: jax.Array    # (R,)
    winner_generation: jax.Array  # (R,) int32


def sizes(cfg: GAConfig) -> tuple[int, int]:
    """(number of parents, number of elites) for the population size."""
    return int(round(cfg.parent_fraction * cfg.population)), int(cfg.elite_fraction * cfg.population)


def n_winner_generations(cfg: GAConfig) -> int:
    """How many final evaluated generations the winner is drawn from (the last 10 %)."""
    return max(1, int(round(cfg.winner_last_fraction * cfg.generations)))


def repair(genomes: jax.Array, legs: jax.Array, cfg: GAConfig,
           layout: genotype.Layout, body: BodyLayout = PAPER_BODY) -> tuple[jax.Array, jax.Array]:
    """Persistent fix-ups applied before evaluation: sigma <= 0 -> floor; body genes into their ranges."""
    w = genotype.weights(genomes, layout)
    s = w[..., layout.sigma]
    w = w.at[..., layout.sigma].set(jnp.where(s <= 0, cfg.sigma_floor, s))
    v = jnp.clip(body.values(legs), jnp.asarray(body.lo, legs.dtype), jnp.asarray(body.hi, legs.dtype))
    sb = body.sigmas(legs)
    sb = jnp.where(sb <= 0, cfg.sigma_floor, sb)
    return genotype.flat(w, layout), jnp.stack([v, sb], axis=-1).reshape(legs.shape)


def put_back(genomes: jax.Array, legs: jax.Array, cfg: GAConfig, layout: genotype.Layout,
             body: BodyLayout = PAPER_BODY) -> tuple[jax.Array, jax.Array, jax.Array]:
    """:func:`repair` of (R, ...) genotypes, and (R,) how many body genes of each run lay outside their ranges
    (those it clipped back: body.csv's count)."""
    v = body.values(legs)
    bad = (v < jnp.asarray(body.lo, v.dtype)) | (v > jnp.asarray(body.hi, v.dtype))
    return (*repair(genomes, legs, cfg, layout, body),
            jnp.sum(bad.reshape(bad.shape[0], -1), axis=1).astype(jnp.int32))


def _initial_sigma(key: jax.Array, shape: tuple[int, ...], n_runs: int, cfg: GAConfig) -> jax.Array:
    if cfg.init_sigma_mode == "fixed":
        return jnp.full(shape, cfg.init_sigma, jnp.float32)
    # A3: one centre c0 = |randint(-5..5)|/100 per run, sigma ~ N(c0, 0.01).
    kc, kn = jax.random.split(key)
    c0 = jnp.abs(jax.random.randint(kc, (n_runs,), -5, 6)).astype(jnp.float32) / 100.0
    c0 = c0.reshape((n_runs,) + (1,) * (len(shape) - 1))
    return c0 + 0.01 * jax.random.normal(kn, shape)


@partial(jax.jit, static_argnames=("cfg", "n_runs", "layout", "body"))
def init(key: jax.Array, cfg: GAConfig, n_runs: int, layout: genotype.Layout,
         controller_seed: jax.Array | None = None, body: BodyLayout = PAPER_BODY) -> GAState:
    """Random initial populations for ``n_runs`` runs (section 5.3).

    Weights ~ U{-max, ..., max} in steps of 0.01; leg multiplier ~ U{1.0, 1.1, ..., 2.0}.
    ``controller_seed`` (R, G), when given, replaces every individual's controller genome by
    its run's seed and starts every leg at the albatross length, multiplier 1 (the preloaded
    conditions, A19); the legs' mutation rates stay random. A ``[morph]`` body (``body``) starts at
    its genes' start values (``init = "start"``, also when preloaded) or uniform in their ranges, each
    gene's mutation rate drawn as the leg's is.
    """
    p = cfg.population
    kw, ks, kl, kb = jax.random.split(key, 4)
    k = int(round(cfg.init_weight_max * 100))
    n_c, n_i = layout.n_controllers, layout.n_inputs
    w = jax.random.randint(kw, (n_runs, p, n_c, n_i), -k, k + 1).astype(jnp.float32) / 100.0
    # One sigma centre per run, shared by both genotypes (section 5.2).
    sig = _initial_sigma(ks, (n_runs, p, n_c + 1), n_runs, cfg)
    w = w.at[..., layout.sigma].set(sig[..., :-1])
    genomes = genotype.flat(w, layout)
    if controller_seed is not None:
        genomes = jnp.broadcast_to(jnp.asarray(controller_seed, jnp.float32)[:, None, :], genomes.shape)
    if body.init == "paper":
        leg = 1.0 + jax.random.randint(kl, (n_runs, p), 0, 11).astype(jnp.float32) / 10.0
        if controller_seed is not None:
            leg = jnp.full_like(leg, LEG_MIN)
        legs = jnp.stack([leg, sig[..., -1]], axis=-1)
    else:
        k = body.n_genes
        lo, hi = jnp.asarray(body.lo, jnp.float32), jnp.asarray(body.hi, jnp.float32)
        v = jnp.broadcast_to(jnp.asarray(body.start, jnp.float32), (n_runs, p, k))
        if body.init == "uniform" and not body.frozen:
            v = lo + (hi - lo) * jax.random.uniform(kl, (n_runs, p, k))
        if body.init_sigma > 0:
            sb = jnp.full((n_runs, p, k), body.init_sigma, jnp.float32)
        else:
            sb = sig[..., -1:] if k == 1 else _initial_sigma(kb, (n_runs, p, k), n_runs, cfg)
        legs = jnp.stack([v, jnp.broadcast_to(sb, v.shape)], axis=-1).reshape(n_runs, p, 2 * k)
    genomes, legs = repair(genomes, legs, cfg, layout, body)
    return GAState(
        genomes=genomes, legs=legs,
        fitness=jnp.full((n_runs, p), -jnp.inf, jnp.float32),
        generation=jnp.array(-1, jnp.int32),
        winner_genome=genomes[:, 0], winner_legs=legs[:, 0],
        winner_fitness=jnp.full((n_runs,), -jnp.inf, jnp.float32),
        winner_generation=jnp.full((n_runs,), -1, jnp.int32),
    )


def _cross(key: jax.Array, a: jax.Array, b: jax.Array, mode: str) -> jax.Array:
    """Crossover of two genotypes: uniform coin per gene, or one cut point in [1, n)."""
    n = a.shape[-1]
    if mode == "uniform":
        take_a = jax.random.bernoulli(key, 0.5, (n,))
    else:
        cut = jax.random.randint(key, (), 1, n) if n > 1 else 1
        take_a = jnp.arange(n) < cut
    return jnp.where(take_a, a, b)


def _gene_sigma(genome: jax.Array, layout: genotype.Layout) -> jax.Array:
    """Each gene's mutation rate: the sigma_c of the controller the gene belongs to."""
    s = genotype.weights(genome, layout)[:, layout.sigma]
    return jnp.repeat(s, layout.n_inputs)


def _child(key, pool_g, pool_b, slot_g, slot_b, n_parents: int, cfg: GAConfig, layout: genotype.Layout,
           body: BodyLayout = PAPER_BODY):
    """One offspring: mutation only, crossover only, or both (section 5.4)."""
    kr, k1, k2, km, kx, kxb, kn, knb = jax.random.split(key, 8)
    r = jax.random.uniform(kr)
    mut_only = r < cfg.p_mutation_only
    cross_only = ~mut_only & (r < cfg.p_mutation_only + cfg.p_crossover_only)
    cross, mutate = ~mut_only, ~cross_only
    p1 = jax.random.randint(k1, (), 0, n_parents)
    p2 = jax.random.randint(k2, (), 0, n_parents - 1)
    p2 = p2 + (p2 >= p1)  # a distinct second parent
    pm = jax.random.randint(km, (), 0, n_parents)
    xg = _cross(kx, pool_g[p1], pool_g[p2], cfg.crossover)
    xb = _cross(kxb, pool_b[p1], pool_b[p2], cfg.crossover)
    base_g = jnp.where(cross, xg, pool_g[pm])
    base_b = jnp.where(cross, xb, pool_b[pm])
    # A11: the original takes sigma from the individual being replaced, not from the parent.
    src_g, src_b = (slot_g, slot_b) if cfg.sigma_source == "slot" else (base_g, base_b)
    noise_g = cfg.mutation_scale * jax.random.normal(kn, (layout.genome_size,)) * _gene_sigma(src_g, layout)
    # Each body gene and its rate move by the gene's own rate (the paper's leg: [multiplier, sigma_b]).
    noise_b = cfg.mutation_scale * jax.random.normal(knb, (body.size,)) * jnp.repeat(body.sigmas(src_b), 2)
    if body.frozen:  # the body-frozen control: crossover of equal genes, no mutation
        noise_b = jnp.zeros_like(noise_b)
    return base_g + jnp.where(mutate, noise_g, 0.0), base_b + jnp.where(mutate, noise_b, 0.0)


def _offspring(key: jax.Array, genomes: jax.Array, legs: jax.Array, cfg: GAConfig, layout: genotype.Layout,
               body: BodyLayout = PAPER_BODY):
    """Next population of one run: elites kept, the other slots replaced by children."""
    n_par, n_el = sizes(cfg)
    p = cfg.population
    keys = jax.random.split(key, p - n_el)
    slots = jnp.arange(n_el, p)
    make = partial(_child, n_parents=n_par, cfg=cfg, layout=layout, body=body)
    if cfg.parent_pool == "frozen":
        cg, cb = jax.vmap(make, in_axes=(0, None, None, 0, 0))(keys, genomes, legs, genomes[slots], legs[slots])
        return genomes.at[slots].set(cg), legs.at[slots].set(cb)

    # A10: in place, so a child may draw a parent from a slot already overwritten this generation.
    def one(carry, ks):
        g, b = carry
        k, i = ks
        cg, cb = make(k, g, b, g[i], b[i])
        return (g.at[i].set(cg), b.at[i].set(cb)), None

    (g, b), _ = jax.lax.scan(one, (genomes, legs), (keys, slots))
    return g, b


@partial(jax.jit, static_argnames=("cfg", "layout", "body"))
def ask(key: jax.Array, state: GAState, cfg: GAConfig, layout: genotype.Layout,
        body: BodyLayout = PAPER_BODY) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The next generation's genotypes for every run, (R, P, G) and (R, P, 2K), and (R,) how many of
    its body genes left their ranges and were put back (:func:`put_back`)."""
    if state.genomes.shape[-1] != layout.genome_size:
        raise ValueError(f"genomes of {state.genomes.shape[-1]} genes do not fit layout {layout} "
                         f"({layout.genome_size} genes)")
    keys = jax.random.split(key, state.genomes.shape[0])
    g, b = jax.vmap(partial(_offspring, cfg=cfg, layout=layout, body=body))(keys, state.genomes, state.legs)
    return put_back(g, b, cfg, layout, body)


@partial(jax.jit, static_argnames="cfg")
def tell(state: GAState, genomes: jax.Array, legs: jax.Array, fitness: jax.Array,
         cfg: GAConfig) -> tuple[GAState, jax.Array]:
    """Rank the evaluated population (non-finite = worst) and update each run's winner.

    The winner is the best of the top 20 % of every generation in the last 10 % of generations,
    i.e. the best individual seen there; a later equal fitness replaces it (the code's last-max).
    Returns the new state and the (R, P) order imposed (slot i of the new state holds individual
    ``order[:, i]`` of the evaluated one), so that per-individual results follow the ranking.
    """
    fitness = jnp.where(jnp.isfinite(fitness), fitness, -jnp.inf).astype(jnp.float32)
    order = jnp.argsort(-fitness, axis=1, stable=True)
    take = lambda x: jnp.take_along_axis(x, order.reshape(order.shape + (1,) * (x.ndim - 2)), axis=1)
    genomes, legs, fitness = take(genomes), take(legs), take(fitness)
    gen = state.generation + 1
    eligible = gen > cfg.generations - n_winner_generations(cfg)
    better = eligible & (fitness[:, 0] >= state.winner_fitness)
    pick = lambda new, old: jnp.where(better.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)
    return GAState(
        genomes=genomes, legs=legs, fitness=fitness, generation=gen,
        winner_genome=pick(genomes[:, 0], state.winner_genome),
        winner_legs=pick(legs[:, 0], state.winner_legs),
        winner_fitness=pick(fitness[:, 0], state.winner_fitness),
        winner_generation=pick(jnp.full_like(state.winner_generation, gen), state.winner_generation),
    ), order


def retarget(state: GAState, cfg: GAConfig) -> GAState:
    """The state of a run continued to a new end, ``cfg.generations`` (``resume --set ga.generations=N``).

    The winner is drawn from the last generations of the end (:func:`n_winner_generations`), so a new
    end moves that window. What the checkpoint knows of it is kept: the old winner if its generation
    lies in the new window, and the last evaluated generation's best (sorted first) if that one does;
    an earlier generation of the window is not stored. The result is the winner of an uninterrupted
    run to the new end whenever the new window starts after the last evaluated generation (extending
    M to N generations with N - M >= the window, e.g. 2 -> 4), or when the best fitness never falls
    within the window (elites kept with their outcome). The population is untouched: the GA's
    generations do not depend on the end. A no-op for an unchanged end.
    """
    first = cfg.generations - n_winner_generations(cfg) + 1  # first generation of the new window
    keep = state.winner_generation >= first
    fit = jnp.where(keep, state.winner_fitness, -jnp.inf)
    gen = jnp.where(keep, state.winner_generation, -1)
    last_in = state.generation >= first
    better = last_in & (state.fitness[:, 0] >= fit)
    pick = lambda new, old: jnp.where(better.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)
    return GAState(
        genomes=state.genomes, legs=state.legs, fitness=state.fitness, generation=state.generation,
        winner_genome=pick(state.genomes[:, 0], state.winner_genome),
        winner_legs=pick(state.legs[:, 0], state.winner_legs),
        winner_fitness=pick(state.fitness[:, 0], fit).astype(jnp.float32),
        winner_generation=pick(jnp.full_like(gen, state.generation), gen).astype(jnp.int32),
    )
