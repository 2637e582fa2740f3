"""The optimiser of an experiment: the paper's GA or an evosax strategy, behind one ``init / ask / tell``.

``ga.strategy`` names it (:data:`~mjx_biped.config.STRATEGIES`). ``paper_ga`` is :mod:`mjx_biped.evolution.ga`, called
unchanged. Every other name is an evosax strategy (an optional extra, ``pip install "evosax==0.3.2"``),
run as pure functions over the R runs stacked on a leading axis (vmap); its state is a pytree, saved whole in
every checkpoint. Both are scored by the same batched rollout and keep the same record
(:class:`~mjx_biped.evolution.ga.GAState`: the evaluated population sorted best-first, the winner rule of
:func:`ga.tell`), so curves, checkpoints, resume, ``analyze`` and ``sweep`` work alike for every strategy.

Which genes an evosax strategy optimises (:func:`genes`): the controller weights but each controller's
mutation rate sigma_c (the paper GA's self-adaptation; a strategy adapts its own step size), by default only
those the controllers read (``es.genes = "read"``, :meth:`~mjx_biped.genotype.Layout.mask`: 6 x 3 = 18 in the
paper's layout, 6 x 15 with ``controller.inputs = "full"``; ``"all"``: 6 x 18), and the body genes where they
evolve: the leg multiplier (``body.leg_gene``) or a ``[morph]`` table's genes (not with ``morph.frozen``), each
searched in its own units (a scale factor) but not its mutation rate, and put back into its range for evaluation
and telling as the paper GA puts its genes back (:func:`ga.repair`: evosax's strategies are unbounded; the
strategy is told the repaired genotype, and each generation's count of repairs goes to ``body.csv``).
The sigma gene is read as a second bias, so holding it fixed loses no controller. Every other gene keeps the
value of the run's first individual as the paper GA draws it (:func:`ga.init`; preloaded: the source winner,
legs at the albatross length), which is also where a distribution's mean starts; a population-based
strategy starts from the paper GA's initial population. Evosax minimises: it is told the negated distance,
a non-finite one as NaN (a failed evaluation).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from dataclasses import dataclass
from functools import partial
from importlib import metadata
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from .. import genotype
from ..config import STRATEGIES, ConfigError, ExperimentConfig, GAConfig
from ..genotype import LEG_MULTIPLIER
from . import ga

EVOSAX = "0.3.2"  # the evosax release this adapter is written and tested against (pyproject's strategies extra)
# One install line, the same for a source checkout and an installed package (pyproject's strategies extra pins it)
INSTALL = f'pip install "evosax=={EVOSAX}"'
PAPER = "paper_ga"


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class StrategyState(ga.GAState):
    """The paper GA's record (:class:`~mjx_biped.evolution.ga.GAState`) plus an evosax strategy's own state."""

    es: Any         # the evosax state of every run, each leaf (R, ...)
    key: jax.Array  # (R, 2) uint32: each run's key for the next tell (set by init and by ask)


@dataclass(frozen=True)
class Search:
    """What an evosax strategy searches; static, so one compiled ask and tell per search."""

    strategy: str
    population: int
    genes: tuple[int, ...]  # the optimised indices of the flat controller genome
    body: tuple[int, ...]   # the optimised indices of the body genotype (gene values), after the controller genes
    body_layout: genotype.BodyLayout  # their ranges (ga.repair)
    std_init: float
    learning_rate: float

    @property
    def dims(self) -> int:
        return len(self.genes) + len(self.body)


def genes(cfg: ExperimentConfig) -> tuple[int, ...]:
    """The flat controller-genome indices an evosax strategy optimises (the module docstring says which)."""
    layout = genotype.layout_of(cfg)
    chosen = layout.mask() > 0 if cfg.es.genes == "read" else np.ones((layout.n_controllers, layout.n_inputs), bool)
    chosen[:, layout.sigma] = False
    return tuple(int(i) for i in np.flatnonzero(chosen.reshape(-1)))


def body_genes(cfg: ExperimentConfig) -> tuple[int, ...]:
    """The body-genotype indices an evosax strategy optimises: every gene's value (not its mutation rate) of a
    ``[morph]`` table that is not frozen, or the leg multiplier where it evolves; none otherwise."""
    lay = genotype.body_layout_of(cfg)
    if cfg.morph.genes:
        return () if cfg.morph.frozen else tuple(2 * k for k in range(lay.n_genes))
    return (LEG_MULTIPLIER,) if cfg.body.leg_gene else ()


def search(cfg: ExperimentConfig) -> Search:
    """The :class:`Search` of an evosax condition."""
    return Search(cfg.ga.strategy, cfg.ga.population, genes(cfg), body_genes(cfg), genotype.body_layout_of(cfg),
                  cfg.es.std_init, cfg.es.learning_rate)


def require(cfgs: list[ExperimentConfig]) -> None:
    """Refuse (ConfigError with the install line) an evosax strategy where evosax is missing or another release."""
    names = sorted({c.ga.strategy for c in cfgs} - {PAPER})
    if not names:
        return
    try:
        have = metadata.version("evosax")
    except metadata.PackageNotFoundError:
        raise ConfigError(f"ga.strategy: {names[0]!r} needs evosax, an optional extra: {INSTALL}") from None
    if have.split(".")[:2] != EVOSAX.split(".")[:2]:
        raise ConfigError(f"ga.strategy: {names[0]!r} is adapted to evosax {EVOSAX}; this Python has evosax {have}: "
                          f"{INSTALL}")


def versions(cfgs: list[ExperimentConfig]) -> dict[str, str]:
    """evosax's version (and its flax and optax) where a condition uses an evosax strategy: for the run records."""
    if all(c.ga.strategy == PAPER for c in cfgs):
        return {}
    return {p: metadata.version(p) for p in ("evosax", "flax", "optax")}


def kept_elites(cfg: GAConfig) -> int:
    """How many individuals :func:`ask` keeps unchanged in the first slots (their outcomes can stand in for a
    second simulation): the paper GA's elites; none for an evosax strategy, which samples every one anew."""
    return ga.sizes(cfg)[1] if cfg.strategy == PAPER else 0


@functools.lru_cache(maxsize=None)
def _algorithm(s: Search):
    """The evosax strategy object of a search; cached, as evosax jits its methods with the object static."""
    import optax
    from evosax.algorithms import algorithms
    from evosax.core.optimizer import clipup

    cls = algorithms[s.strategy]
    kwargs: dict[str, Any] = {}
    if "std_schedule" in inspect.signature(cls).parameters:
        kwargs["std_schedule"] = optax.constant_schedule(s.std_init)
    opt = STRATEGIES[s.strategy].optimizer
    if opt == "adam":
        kwargs["optimizer"] = optax.adam(s.learning_rate)
    elif opt == "clipup":
        kwargs["optimizer"] = clipup(learning_rate=s.learning_rate, max_velocity=2 * s.learning_rate)
    with jax.ensure_compile_time_eval():  # concrete arrays, whether or not a trace calls this first
        return cls(population_size=s.population, solution=np.zeros(s.dims, np.float32), **kwargs)


def _params(s: Search):
    """The strategy's parameters: evosax's defaults, the initial step size ``es.std_init``."""
    p = _algorithm(s).default_params
    return p.replace(std_init=jnp.float32(s.std_init)) if hasattr(p, "std_init") else p


def _strong(tree: Any) -> Any:
    """Every leaf with its dtype made strong: a state keeps one type from init on, so ask and tell compile once
    and a state read back from a checkpoint hits the same programs."""
    return jax.tree.map(lambda a: jnp.asarray(a).astype(jnp.asarray(a).dtype), tree)


def _record(state: ga.GAState) -> ga.GAState:
    """The paper GA's record of a state (the state itself for the paper GA)."""
    if type(state) is ga.GAState:
        return state
    return ga.GAState(**{f.name: getattr(state, f.name) for f in dataclasses.fields(ga.GAState)})


def _extract(genomes: jax.Array, legs: jax.Array, s: Search) -> jax.Array:
    """(R, P, D) search coordinates of genotypes: the optimised controller genes, then the body genes."""
    x = genomes[..., np.array(s.genes)]
    return jnp.concatenate([x, legs[..., np.array(s.body)]], axis=-1) if s.body else x


def _insert(genome: jax.Array, body: jax.Array, x: jax.Array, s: Search, cfg: GAConfig,
            layout: genotype.Layout) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Genotypes (R, P, G) and (R, P, 2K): each run's fixed genes ``genome`` (R, G), ``body`` (R, 2K) with the
    search coordinates ``x`` (R, P, D) in their places, repaired as the paper GA repairs (body genes into their
    ranges); and (R,) how many body genes were put back."""
    r, p = x.shape[:2]
    g = jnp.broadcast_to(genome[:, None], (r, p, genome.shape[-1])).at[..., np.array(s.genes)].set(x[..., :len(s.genes)])
    b = jnp.broadcast_to(body[:, None], (r, p, body.shape[-1]))
    if s.body:
        b = b.at[..., np.array(s.body)].set(x[..., len(s.genes):].astype(b.dtype))
    return ga.put_back(g, b, cfg, layout, s.body_layout)


def init(key: jax.Array, cfg: ExperimentConfig, controller_seed: jax.Array | None = None) -> ga.GAState:
    """The first state of ``cfg.runs`` runs: :func:`ga.init`'s, and for an evosax strategy its state started at
    each run's first individual, with the first population sampled (distributions) or the paper GA's."""
    layout = genotype.layout_of(cfg)
    base = ga.init(key, cfg.ga, cfg.runs, layout, controller_seed, genotype.body_layout_of(cfg))
    if cfg.ga.strategy == PAPER:
        return base
    return _es_init(jax.random.fold_in(key, 1), base, search(cfg), cfg.ga, layout)


@partial(jax.jit, static_argnames=("s", "cfg", "layout"))
def _es_init(key: jax.Array, base: ga.GAState, s: Search, cfg: GAConfig, layout: genotype.Layout) -> StrategyState:
    algo, params = _algorithm(s), _params(s)
    x = _extract(base.genomes, base.legs, s)
    k_init, k_ask, k_tell = (jax.random.split(k, x.shape[0]) for k in jax.random.split(key, 3))
    if STRATEGIES[s.strategy].family == "distribution":
        es = jax.vmap(lambda k, m: algo.init(k, m, params))(k_init, x[:, 0])
        x, es = jax.vmap(lambda k, st: algo.ask(k, st, params))(k_ask, es)
    else:  # initialised again by the first tell, with the population's fitness
        es = jax.vmap(lambda k, pop: algo.init(k, pop, jnp.full(pop.shape[0], jnp.inf), params))(k_init, x)
    genomes, legs, _ = _insert(base.genomes[:, 0], base.legs[:, 0], x, s, cfg, layout)
    record = dataclasses.replace(base, genomes=genomes, legs=legs, winner_genome=genomes[:, 0], winner_legs=legs[:, 0])
    return StrategyState(**vars(record), es=_strong(es), key=k_tell)


def ask(key: jax.Array, state: ga.GAState, cfg: ExperimentConfig
        ) -> tuple[jax.Array, jax.Array, ga.GAState, jax.Array]:
    """The next generation's genotypes, (R, P, G) and (R, P, 2K), the state that asked for them (give it to
    :func:`tell`) and (R,) how many body genes were put back into their ranges (:func:`ga.put_back`)."""
    layout = genotype.layout_of(cfg)
    if cfg.ga.strategy == PAPER:
        g, b, repaired = ga.ask(key, state, cfg.ga, layout, genotype.body_layout_of(cfg))
        return g, b, state, repaired
    return _es_ask(key, state, search(cfg), cfg.ga, layout)


@partial(jax.jit, static_argnames=("s", "cfg", "layout"))
def _es_ask(key: jax.Array, state: StrategyState, s: Search, cfg: GAConfig, layout: genotype.Layout):
    algo, params = _algorithm(s), _params(s)
    keys = jax.vmap(jax.random.split)(jax.random.split(key, state.genomes.shape[0]))
    x, es = jax.vmap(lambda k, st: algo.ask(k, st, params))(keys[:, 0], state.es)
    genomes, legs, repaired = _insert(state.genomes[:, 0], state.legs[:, 0], x, s, cfg, layout)
    return genomes, legs, dataclasses.replace(state, es=_strong(es), key=keys[:, 1]), repaired


def tell(state: ga.GAState, genomes: jax.Array, legs: jax.Array, fitness: jax.Array,
         cfg: ExperimentConfig) -> tuple[ga.GAState, jax.Array]:
    """Rank and record the evaluated population (:func:`ga.tell`: its order is returned) and, for an evosax
    strategy, tell it the fitness (negated) of the genotypes it asked for."""
    if cfg.ga.strategy == PAPER:
        return ga.tell(state, genomes, legs, fitness, cfg.ga)
    return _es_tell(state, genomes, legs, fitness, search(cfg), cfg.ga)


@partial(jax.jit, static_argnames=("s", "cfg"))
def _es_tell(state: StrategyState, genomes: jax.Array, legs: jax.Array, fitness: jax.Array, s: Search,
             cfg: GAConfig) -> tuple[StrategyState, jax.Array]:
    algo, params = _algorithm(s), _params(s)
    x = _extract(genomes, legs, s)
    loss = jnp.where(jnp.isfinite(fitness), -fitness, jnp.nan).astype(jnp.float32)
    told = lambda: jax.vmap(lambda k, pop, f, st: algo.tell(k, pop, f, st, params)[0])(state.key, x, loss, state.es)
    if STRATEGIES[s.strategy].family == "population":
        first = lambda: jax.vmap(lambda k, pop, f: algo.init(k, pop, f, params))(state.key, x, loss)
        es = jax.lax.cond(state.generation < 0, lambda: _strong(first()), lambda: _strong(told()))
    else:
        es = told()
    record, order = ga.tell(_record(state), genomes, legs, fitness, cfg)
    return StrategyState(**vars(record), es=_strong(es), key=state.key), order


def retarget(state: ga.GAState, cfg: GAConfig) -> ga.GAState:
    """:func:`ga.retarget` of the record (a run continued to a new end); an evosax state is kept as it is."""
    record = ga.retarget(_record(state), cfg)
    return record if type(state) is ga.GAState else dataclasses.replace(state, **vars(record))


# Checkpoints (mjx_biped.evolution.checkpoint): an evosax state adds the members "state.key" and "state.es<path>", one per leaf.

def _members(st: StrategyState) -> list[tuple[str, Any]]:
    """The checkpoint members of an evosax state, named, with their leaves: "state.key", then "state.es<path>"."""
    leaves = jax.tree_util.tree_flatten_with_path(st.es)[0]
    return [("state.key", st.key)] + [("state.es" + jax.tree_util.keystr(p), x) for p, x in leaves]


def state_arrays(state: ga.GAState) -> dict[str, np.ndarray]:
    """The checkpoint members an evosax state adds to the record's (none for the paper GA)."""
    if not isinstance(state, StrategyState):
        return {}
    return {name: np.asarray(x) for name, x in _members(state)}


def _shape_of(cfg: ExperimentConfig) -> StrategyState:
    """The shapes and dtypes of an evosax state of ``cfg`` (traced, not computed)."""
    return jax.eval_shape(lambda k: init(k, cfg), jax.random.PRNGKey(0))


def state_shapes(cfg: ExperimentConfig) -> dict[str, tuple[int, ...]]:
    """The shapes of the members :func:`state_arrays` adds for ``cfg`` (none for the paper GA)."""
    if cfg.ga.strategy == PAPER:
        return {}
    require([cfg])
    return {name: x.shape for name, x in _members(_shape_of(cfg))}


def restore(cfg: ExperimentConfig, record: ga.GAState, arrays: Mapping[str, np.ndarray]) -> ga.GAState:
    """The state a checkpoint of ``cfg`` holds: the record, with the evosax state rebuilt from ``arrays`` (whose
    shapes the caller checked against :func:`state_shapes`); a member of another dtype raises ValueError."""
    if cfg.ga.strategy == PAPER:
        return record
    st = _shape_of(cfg)
    out = []
    for name, leaf in _members(st):
        a = np.asarray(arrays[name])
        if a.dtype != leaf.dtype:
            raise ValueError(f"{name} is {a.dtype}, expected {leaf.dtype}")
        out.append(jnp.asarray(a))
    return StrategyState(**vars(record), es=jax.tree_util.tree_unflatten(jax.tree.structure(st.es), out[1:]), key=out[0])
