"""Scoring genotypes: one batched, jitted rollout over every world of one or more conditions.

The evaluator owns the compiled program and the placement of the batch on the device(s); the GA
loop (:mod:`mjx_biped.evolution.experiment`), the benchmarks, ``evaluate`` and ``score`` call it with
genome arrays. It sees only each condition's :class:`~mjx_biped.config.PhysicsSpec` (body,
controller, sim): the batch width comes from the arrays.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from .. import genotype, runtime
from ..config import PER_WORLD_SIM, ConfigError, ExperimentConfig, PhysicsSpec
from ..physics import backend, body_genes, model, rollout


def physics_of(c: ExperimentConfig | PhysicsSpec) -> PhysicsSpec:
    """The physics spec of a condition (a spec is its own)."""
    return c.physics if isinstance(c, ExperimentConfig) else c


class Evaluator:
    """Scores the genotypes of one or more conditions of one body topology in one batched call.

    Conditions with a fixed body share one model. With a leg gene, or when conditions with
    different bodies (e.g. sq, sq-p, sq-r) are batched together, every world gets its own
    model fields (:class:`~mjx_biped.physics.model.LegFields`) through a vmap in_axes tree: one
    compiled program whatever the multipliers.
    """

    def __init__(self, specs: list[ExperimentConfig | PhysicsSpec], per_world_fields: bool | None = None):
        cfgs = [physics_of(c) for c in specs]
        check_group(cfgs)
        cfgs = [backend.concrete(c) for c in cfgs]  # sim.impl = "auto" -> the implementation used here
        self.cfgs = cfgs
        self.impl = cfgs[0].sim.impl
        self.rough = cfgs[0].sim.rough
        self._terrain_cache: dict = {}
        # Per-world fields when bodies differ (leg gene, several conditions) or terrains do (a
        # height field per run).
        auto = len(cfgs) > 1 or cfgs[0].body.leg_gene or self.rough
        self.batched = auto if per_world_fields is None else (per_world_fields or auto)
        # [morph] body genes: every world's body mapped from its genes inside the program (body_genes).
        self.body_map = body_genes.BodyMap(cfgs[0]) if cfgs[0].morph.genes else None
        if self.body_map is not None:
            self.batched = False  # the map batches the body fields; only terrains are placed per world
            m, idx = self.body_map.m0, self.body_map.idx
            self.legs = None
        elif self.batched:
            self.legs = [model.LegFields(c) for c in cfgs]
            m, idx = self.legs[0].m1, self.legs[0].idx
        else:
            self.legs = None
            m, idx = model.build(cfgs[0])
        self.m, self.idx = m, idx  # the compiled model (the table body, or the first multiplier's) and its ids
        self.mx = backend.put_model_of(m, cfgs[0], rbound=self._largest_rbound())
        self.data0 = backend.make_data(m)  # one world's start state (backend.Physics.data_batcher)
        # The union over the group: every world carries every field any member varies, or in which
        # members differ (geom_friction: sim.friction). qpos0 always travels per world, so start poses
        # can be perturbed (robustness.fall_rate).
        differ = {f for lf in self.legs[1:] for f in model.array_fields(m)
                  if not np.array_equal(getattr(lf.m1, f), getattr(m, f))} if self.batched else set()
        self.fields = tuple(sorted({"qpos0"} | {f for lf in self.legs for f in lf.fields} | differ
                                   | ({"hfield_data"} if self.rough else set()))) if self.batched else ()
        if self.body_map is not None:  # the mapped body fields, and on rough ground each world's terrain
            axes = model.batch_axes(self.mx, self.body_map.fields + (("hfield_data",) if self.rough else ()))
        else:
            axes = model.batch_axes(self.mx, self.fields) if self.batched else None
        self.fn = rollout.make_evaluate(cfgs[0], idx, model_axes=axes, mj_model=m,
                                        body_map=None if self.body_map is None else self.body_map.apply)
        self.shard = Sharding()
        backend.check_devices(self.impl, self.shard.n_devices)
        self.mx, self.data0 = self.shard.replicate((self.mx, self.data0))

    def _largest_rbound(self) -> np.ndarray | None:
        """Each geom's largest bounding radius over the worlds' bodies where they differ on rough ground
        (backend.put_model: MJX-JAX's height-field patches), else None: the body map's over its gene ranges,
        the leg models' over the multipliers in use (a leg gene's ends 1 and 2: the sizes are affine between)."""
        if not self.rough:
            return None
        if self.body_map is not None:
            return self.body_map.largest_rbound()
        if self.batched:
            ends = [np.array([genotype.LEG_MIN, genotype.LEG_MAX]) if c.body.leg_gene else np.array([c.body.leg_multiplier])
                    for c in self.cfgs]
            return np.max([lf(k, ("geom_rbound",))["geom_rbound"].max(0) for lf, k in zip(self.legs, ends)], axis=0)
        return None

    def model_for(self, bodies: list[np.ndarray], terrain_seeds: list[np.ndarray] | None = None) -> mjx.Model:
        """The (batched) model for per-condition body genotypes, each (R, P, 2).

        On rough ground world (r, p) walks on run r's terrain (seed ``sim.terrain_seed + r``), or
        on ``terrain_seeds[condition][r]`` when given.
        """
        if not (self.batched or self.rough):
            return self.mx
        terrain_key = []
        for i, (c, b) in enumerate(zip(self.cfgs, bodies)):
            n_runs, pop = np.shape(b)[:2]
            seeds = c.sim.terrain_seed + np.arange(n_runs) if terrain_seeds is None else terrain_seeds[i]
            terrain_key.append((i, tuple(int(x) for x in seeds), int(pop)))
        terrains = {"hfield_data": self._terrains(tuple(terrain_key))} if self.rough else {}
        if self.body_map is not None:  # the body fields are mapped inside the program
            return model.batch_model(self.mx, terrains)[0]
        parts = []
        body_fields = tuple(f for f in self.fields if f != "hfield_data")
        for c, lf, b in zip(self.cfgs, self.legs, bodies):
            n_runs, pop = np.shape(b)[:2]
            mult = np.asarray(b)[..., genotype.LEG_MULTIPLIER].reshape(-1) if c.body.leg_gene else \
                np.full(n_runs * pop, c.body.leg_multiplier)
            parts.append(lf(mult, body_fields))
        fields = {f: np.concatenate([p[f] for p in parts]) for f in body_fields}
        return model.batch_model(self.mx, {**fields, **terrains})[0]

    def _terrains(self, key: tuple) -> jax.Array:
        """(worlds, nhfielddata) height fields of every world, on the device(s): built and placed once
        per layout of conditions, seeds and population (the terrains do not change between generations)."""
        if key not in self._terrain_cache:
            data = np.concatenate([np.repeat(model.terrain_data(self.cfgs[i], np.array(seeds)), pop, axis=0)
                                   for i, seeds, pop in key])
            self._terrain_cache[key] = self.shard.put(data.astype(np.float32))
        return self._terrain_cache[key]

    def __call__(self, genomes: list[jax.Array], bodies: list[jax.Array],
                 qpos_offset: np.ndarray | None = None,
                 terrain_seeds: list[np.ndarray] | None = None) -> list[rollout.Outcome]:
        """Outcomes per condition; ``qpos_offset`` (worlds x nq, per-world fields only) shifts start
        poses; ``terrain_seeds`` (per condition, one per run) replaces the runs' own terrains."""
        shapes = [g.shape[:2] for g in genomes]
        flat = np.concatenate([np.asarray(g).reshape((-1, g.shape[-1])) for g in genomes])
        n = flat.shape[0]
        mx = self.model_for(bodies, terrain_seeds)
        genes = offset = None
        if self.body_map is not None:
            if qpos_offset is not None:
                offset = self.shard.put(np.asarray(qpos_offset, np.float32))
                qpos_offset = None  # applied inside the program, to the mapped bodies
            lay = self.body_map.layout
            genes = self.shard.put(np.concatenate([np.asarray(lay.values(np.asarray(b))).reshape(-1, lay.n_genes)
                                                   for b in bodies]).astype(np.float32))
        if qpos_offset is not None:
            if not self.batched:
                raise ValueError("qpos_offset needs per-world model fields (per_world_fields=True)")
            mx = mx.tree_replace({"qpos0": mx.qpos0 + jnp.asarray(qpos_offset, mx.qpos0.dtype)})
        # Commit the batch to the device(s) so every generation hits the same compiled program.
        weights = self.shard.put(genotype.weights(flat, genotype.layout_of(self.cfgs[0])))
        if self.batched:
            mx = mx.tree_replace({f: self.shard.put(np.asarray(getattr(mx, f))) for f in self.fields
                                  if f != "hfield_data"})  # the terrains are placed once (_terrains)
        args = (mx, self.data0, weights) + (() if self.body_map is None else (genes, offset))

        def run():
            self.shard.compile_together(self.fn, *args)
            return jax.tree.map(lambda x: np.asarray(x)[:n], self.shard.gather(self.fn(*args)))

        # host arrays: the GA state lives on one device; Ctrl-C stops a compile of minutes at once (interruptible)
        out = runtime.interruptible(run)
        sizes = np.cumsum([0] + [int(np.prod(s)) for s in shapes])
        return [jax.tree.map(lambda x, a=a, b=b, s=s: x[a:b].reshape(s), out)
                for a, b, s in zip(sizes[:-1], sizes[1:], shapes)]


BARRIER_TIMEOUT_S = 3600  # how long a process waits for the others to compile (multi-process runs)


class Sharding:
    """Places the world axis of a batch across every visible device (``jax.sharding``).

    One device: a plain device_put. Several (one host or many, after ``jax.distributed``): a 1-D
    mesh over all devices, the world axis split with ``NamedSharding(mesh, P("worlds"))``,
    everything else replicated; XLA partitions the jitted rollout (SPMD). A batch whose size does
    not divide the device count is padded with copies of its last world, and the padding dropped.
    """

    def __init__(self):
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        self.devices = jax.devices()
        self.n_devices = len(self.devices)
        self._compiled: set = set()  # shapes compiled by compile_together
        if self.n_devices > 1:
            mesh = Mesh(np.array(self.devices), ("worlds",))
            self.sharding = NamedSharding(mesh, PartitionSpec("worlds"))
            self.replicated = NamedSharding(mesh, PartitionSpec())

    def compile_together(self, fn, *args) -> None:
        """Multi-process: compile ``fn`` for these shapes, then wait until every process has.

        On shared cores one process may compile its program for minutes behind the other; a barrier of
        the distributed runtime's key-value store (as JAX's own array serialization uses) waits up to
        :data:`BARRIER_TIMEOUT_S`. (jit's cache then holds the compiled program: the call after it compiles
        nothing. A peer late at a collective later is waited for: runtime.open_collectives.)
        """
        if jax.process_count() == 1:
            return
        shapes = tuple(np.shape(x) for x in jax.tree.leaves(args))
        if shapes in self._compiled:
            return
        fn.lower(*args).compile()
        from jax._src import distributed  # the runtime's client: no public barrier without a collective

        distributed.global_state.client.wait_at_barrier(f"mjx_biped_compiled_{len(self._compiled)}",
                                                        timeout_in_ms=BARRIER_TIMEOUT_S * 1000)
        self._compiled.add(shapes)

    def replicate(self, tree):
        """Shared inputs (model, initial data): a full copy on every device."""
        if self.n_devices == 1:
            return tree
        # From host values: each process supplies its own devices' copies (no cross-host transfer).
        return jax.tree.map(lambda x: jax.make_array_from_callback(np.shape(x), self.replicated,
                                                                   lambda i, h=np.asarray(x): h[i]), tree)

    def put(self, x: np.ndarray) -> jax.Array:
        """The batch ``x`` (worlds first) on the device(s), padded to a multiple of the device count."""
        if self.n_devices == 1:
            return jax.device_put(x, self.devices[0])
        extra = (-x.shape[0]) % self.n_devices
        if extra:
            x = np.concatenate([x, np.repeat(x[-1:], extra, axis=0)])
        # Every process holds the whole batch (same seeds); each supplies its own devices' shards.
        return jax.make_array_from_callback(x.shape, self.sharding, lambda i: x[i])

    def gather(self, out):
        if self.n_devices == 1 or jax.process_count() == 1:
            return out
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(out, tiled=True)


def _morph_key(c: PhysicsSpec):
    """What one body map needs equal: the body and the genes' names and law (their ranges are the GA's)."""
    return (c.body, c.morph.names, c.morph.inertia) if c.morph.genes else None


def check_group(cfgs: list[PhysicsSpec]) -> None:
    """Conditions batched together must share topology, controller and physics (but for :data:`PER_WORLD_SIM`)."""
    c0 = cfgs[0]
    compiled = lambda s: dataclasses.replace(s, **{f: getattr(c0.sim, f) for f in PER_WORLD_SIM})
    for c in cfgs[1:]:
        lateral = lambda b: (b.lateral, b.hip_roll_range, b.ankle_roll_range, b.ankle_roll_stiffness, b.ankle_roll_damping)
        for what, a, b in (("body.morphology", c.body.morphology, c0.body.morphology),
                           ("body.lateral", lateral(c.body), lateral(c0.body)),
                           ("controller", c.controller, c0.controller), ("sim", compiled(c.sim), c0.sim),
                           ("morph", _morph_key(c), _morph_key(c0))):
            if a != b:
                raise ConfigError(f"{what}: conditions {c0.name!r} and {c.name!r} differ; "
                                  "only conditions of one body topology and physics batch together")


def make_evaluator(cfg: ExperimentConfig | PhysicsSpec) -> Evaluator:
    """The evaluator of one condition."""
    return Evaluator([cfg])


GiB = 2 ** 30
# The rollout's working set per world, as a multiple of one world's mjx.Data: the scan carries the
# state, and a step's intermediates (collision, constraint Jacobians, the solver's iterates) are
# several copies of it. A margin, not a calibration: on the CPU the compiled program's temporary
# buffers (memory_analysis, 64 worlds) were ~1.5x the Data per world; not yet measured on a GPU.
WORKING_SET = 8.0
HOST_COPIES = 4  # the GA holds a few copies of the (worlds, genome) arrays on the host: parents, children, elites
NO_MEMORY_CHECK = "MJX_BIPED_NO_MEMORY_CHECK"  # set to 1 to skip the check (an estimate can be wrong)


def memory_check_off() -> bool:
    """Whether ``MJX_BIPED_NO_MEMORY_CHECK=1`` skips the memory checks; any value but 1, 0 or unset is refused
    (``true`` skipped nothing without a word)."""
    value = os.environ.get(NO_MEMORY_CHECK, "").strip()
    if value not in ("", "0", "1"):
        raise ConfigError(f"{NO_MEMORY_CHECK}={value}: 1 skips the memory checks, 0 or unset keeps them")
    return value == "1"


def host_available() -> int:
    """Bytes of RAM available to this process (MemAvailable, else free pages)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def device_memory() -> tuple[int | None, str]:
    """(bytes one device may allocate, its name): the accelerator's limit, or the host's available RAM on CPU."""
    d = jax.devices()[0]
    if d.platform != "cpu":
        try:
            return int(d.memory_stats()["bytes_limit"]), f"{d.platform.upper()} {d.device_kind}"
        except (AttributeError, KeyError, TypeError, RuntimeError):
            return None, d.device_kind  # the limit is not known: nothing is refused
    return host_available(), "host (CPU)"


def world_bytes(cfg: ExperimentConfig | PhysicsSpec) -> tuple[int, int]:
    """(device bytes, host bytes) one world of ``cfg`` needs while a batch is evaluated (an estimate)."""
    c = physics_of(cfg)
    m, _ = model.build(c)
    data0 = backend.make_data(m)
    state = sum(int(np.asarray(x).nbytes) for x in jax.tree.leaves(data0) if hasattr(x, "nbytes"))
    fields = m.qpos0.nbytes + (m.hfield_data.nbytes if c.sim.rough else 0)
    if c.body.leg_gene:  # every world carries its own body fields
        fields += sum(getattr(m, f).nbytes for f in model.array_fields(m) if f.split("_")[0] in ("body", "geom", "jnt"))
    genome = genotype.layout_of(c).genome_size * 4
    return int(WORKING_SET * state) + fields + 4 * genome, HOST_COPIES * (genome + 64)


def preflight(cfgs: list[ExperimentConfig | PhysicsSpec], worlds: int, n_devices: int | None = None,
              who: str = "ga.population x runs", lower: str = "ga.population or runs") -> dict:
    """Refuse (ConfigError) a batch of ``worlds`` worlds that cannot fit in device memory, or that needs an
    optional extra where it is missing (warp-lang, evosax), before anything is written or compiles. Returns
    the estimate: worlds, need and limit in bytes (limit None where unknown). ``who`` names what sets the
    batch's size in the message (the fields, or a command's flags), ``lower`` what to lower."""
    from . import strategies

    backend.require(cfgs)
    strategies.require([c for c in cfgs if isinstance(c, ExperimentConfig)])
    for c in cfgs:
        if c.morph.genes:
            body_genes.check(c)
    n_devices = n_devices or len(jax.devices())
    dev, host = world_bytes(cfgs[0])
    per_device = -(-worlds // n_devices)
    need, (limit, what) = per_device * dev, device_memory()
    host_need = worlds * host + (need if what == "host (CPU)" else 0)
    est = {"worlds": worlds, "need": need, "limit": limit, "device": what, "host_need": host_need}
    if memory_check_off():
        return est
    if limit is not None and need > limit:
        fit = max(limit // dev * n_devices, 0)
        raise ConfigError(f"{who}: {worlds} worlds need about {need / GiB:.1f} GiB"
                          + (f" per device ({n_devices} devices)" if n_devices > 1 else "")
                          + f", the {what} has {limit / GiB:.1f} GiB; about {fit} worlds fit: lower {lower} "
                          f"(or set {NO_MEMORY_CHECK}=1 to try anyway)")
    avail = host_available()
    if what != "host (CPU)" and host_need > avail:
        raise ConfigError(f"{who}: {worlds} worlds need about {host_need / GiB:.1f} GiB of host memory for the GA, "
                          f"the host has {avail / GiB:.1f} GiB available: lower {lower} "
                          f"(or set {NO_MEMORY_CHECK}=1 to try anyway)")
    return est
