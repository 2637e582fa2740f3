"""Run one condition: R independent GA runs evolved together, checkpointed, resumable.

Layout of an experiment directory::

    DIR/summary.json            condition, preset, seed, per run: run, winner_fitness, generations
    DIR/config.json             the resolved config (every field)
    DIR/checkpoint.npz          GA state + curves, written atomically every few generations
    DIR/run_000/config.json     resolved config, versions and device of this run
    DIR/run_000/curve.csv       one row per evaluated generation from 0
    DIR/run_000/population.npz  final population (genomes, body genes, fitness)
    DIR/run_000/winner.json     the winner's genotypes and fitness
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import time
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from . import controller as ctl
from . import backend, ga, model, rollout, runtime
from . import watchdog as wd
from . import runs as runs_store
from .config import ConfigError, ExperimentConfig, flatten, from_dict

CHECKPOINT_FORMAT = "mjx_biped.checkpoint/1"
CURVE_COLUMNS = ("generation", "best", "mean", "median", "worst", "fell", "nonfinite", "mean_steps")


class CheckpointError(ValueError):
    """A checkpoint is corrupt, foreign, or belongs to another config."""


class Evaluator:
    """Scores the genotypes of one or more conditions of one body topology in one batched call.

    Conditions with a fixed body share one model. With a leg gene, or when conditions with
    different bodies (e.g. sq, sq-p, sq-r) are batched together, every world gets its own
    model fields (:class:`~mjx_biped.model.LegFields`) through a vmap in_axes tree: one
    compiled program whatever the multipliers.
    """

    def __init__(self, cfgs: list[ExperimentConfig], per_world_fields: bool | None = None):
        _check_group(cfgs)
        cfgs = [backend.concrete(c) for c in cfgs]  # sim.impl = "auto" -> the implementation used here
        self.cfgs = cfgs
        self.impl = cfgs[0].sim.impl
        self.rough = cfgs[0].sim.terrain == "rough"
        self._terrain_cache: dict = {}
        # Per-world fields when bodies differ (leg gene, several conditions) or terrains do (a
        # height field per run).
        auto = len(cfgs) > 1 or cfgs[0].body.leg_gene or self.rough
        self.batched = auto if per_world_fields is None else (per_world_fields or auto)
        if self.batched:
            self.legs = [model.LegFields(c) for c in cfgs]
            m, idx = self.legs[0].m1, self.legs[0].idx
        else:
            self.legs = None
            m, idx = model.build(cfgs[0])
        self.mx = backend.put_model(m, self.impl)
        self.data0 = mjx.make_data(m, impl="jax")  # one world's start state (rollout.data_batcher)
        # The union over the group: every world carries every field any member varies, or in which
        # members differ (geom_friction: sim.friction). qpos0 always travels per world, so start poses
        # can be perturbed (robustness.fall_rate).
        differ = {f for lf in self.legs[1:] for f in model._array_fields(m)
                  if not np.array_equal(getattr(lf.m1, f), getattr(m, f))} if self.batched else set()
        self.fields = tuple(sorted({"qpos0"} | {f for lf in self.legs for f in lf.fields} | differ
                                   | ({"hfield_data"} if self.rough else set()))) if self.batched else ()
        axes = model.batch_model(self.mx, {f: np.zeros((1,) + getattr(m, f).shape) for f in self.fields})[1] \
            if self.batched else None
        self.fn = rollout.make_evaluate(cfgs[0], idx, model_axes=axes, mj_model=m)
        self.shard = Sharding()
        if self.impl == "warp" and self.shard.n_devices > 1:
            raise ConfigError(f"sim.impl: 'warp' runs on one device (found {self.shard.n_devices}); "
                              "allowed on several: 'jax'")
        self.mx, self.data0 = self.shard.replicate((self.mx, self.data0))

    def model_for(self, bodies: list[np.ndarray], terrain_seeds: list[np.ndarray] | None = None) -> mjx.Model:
        """The (batched) model for per-condition body genotypes, each (R, P, 2).

        On rough ground world (r, p) walks on run r's terrain (seed ``sim.terrain_seed + r``), or
        on ``terrain_seeds[condition][r]`` when given.
        """
        if not self.batched:
            return self.mx
        parts, terrain_key = [], []
        body_fields = tuple(f for f in self.fields if f != "hfield_data")
        for i, (c, lf, b) in enumerate(zip(self.cfgs, self.legs, bodies)):
            n_runs, pop = np.shape(b)[:2]
            mult = np.asarray(b)[..., 0].reshape(-1) if c.body.leg_gene else \
                np.full(n_runs * pop, c.body.leg_multiplier)
            parts.append(lf(mult, body_fields))
            if self.rough:
                seeds = c.sim.terrain_seed + np.arange(n_runs) if terrain_seeds is None else terrain_seeds[i]
                terrain_key.append((i, tuple(int(x) for x in seeds), int(pop)))
        fields = {f: np.concatenate([p[f] for p in parts]) for f in body_fields}
        mb = model.batch_model(self.mx, {**fields, **({"hfield_data": self._terrains(tuple(terrain_key))}
                                                      if self.rough else {})})[0]
        return mb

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
        if qpos_offset is not None:
            if not self.batched:
                raise ValueError("qpos_offset needs per-world model fields (per_world_fields=True)")
            mx = mx.tree_replace({"qpos0": mx.qpos0 + jnp.asarray(qpos_offset, mx.qpos0.dtype)})
        # Commit the batch to the device(s) so every generation hits the same compiled program.
        weights = self.shard.put(rollout.genome_weights(flat, ctl.layout_of(self.cfgs[0])))
        if self.batched:
            mx = mx.tree_replace({f: self.shard.put(np.asarray(getattr(mx, f))) for f in self.fields
                                  if f != "hfield_data"})  # the terrains are placed once (_terrains)
        out = self.shard.gather(self.fn(mx, self.data0, weights))
        out = jax.tree.map(lambda x: np.asarray(x)[:n], out)  # host arrays: the GA state lives on one device
        sizes = np.cumsum([0] + [int(np.prod(s)) for s in shapes])
        return [jax.tree.map(lambda x, a=a, b=b, s=s: x[a:b].reshape(s), out)
                for a, b, s in zip(sizes[:-1], sizes[1:], shapes)]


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
        if self.n_devices > 1:
            mesh = Mesh(np.array(self.devices), ("worlds",))
            self.sharding = NamedSharding(mesh, PartitionSpec("worlds"))
            self.replicated = NamedSharding(mesh, PartitionSpec())

    def replicate(self, tree):
        """Shared inputs (model, initial data): a full copy on every device."""
        if self.n_devices == 1:
            return tree
        return jax.device_put(tree, self.replicated)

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


PER_WORLD_SIM = ("friction",)  # sim fields the rollout reads from the (per-world) model: geom_friction


def _check_group(cfgs: list[ExperimentConfig]) -> None:
    """Conditions batched together must share topology, controller and physics (but for :data:`PER_WORLD_SIM`)."""
    c0 = cfgs[0]
    compiled = lambda s: dataclasses.replace(s, **{f: getattr(c0.sim, f) for f in PER_WORLD_SIM})
    for c in cfgs[1:]:
        lateral = lambda b: (b.lateral, b.hip_roll_range, b.ankle_roll_range, b.ankle_roll_stiffness, b.ankle_roll_damping)
        for what, a, b in (("body.morphology", c.body.morphology, c0.body.morphology),
                           ("body.lateral", lateral(c.body), lateral(c0.body)),
                           ("controller", c.controller, c0.controller), ("sim", compiled(c.sim), c0.sim)):
            if a != b:
                raise ConfigError(f"{what}: conditions {c0.condition!r} and {c.condition!r} differ; "
                                  "only conditions of one body topology and physics batch together")


def make_evaluator(cfg: ExperimentConfig) -> Evaluator:
    return Evaluator([cfg])


def preload_genomes(cfg: ExperimentConfig) -> np.ndarray | None:
    """(runs, G) controllers of the source experiment's winners for a preloaded condition."""
    if not cfg.preload:
        return None
    try:
        winners = runs_store.read_winners(cfg.preload, cfg.runs)
    except runs_store.RunsError as e:
        raise ConfigError(f"preload: {e}") from e
    genomes = np.array([w["genome"] for w in winners], np.float32)
    size = ctl.layout_of(cfg).genome_size
    if genomes.shape[1] != size:
        raise ConfigError(f"preload: the winners in {cfg.preload} have {genomes.shape[1]} genes, this condition's "
                          f"controllers {size} (body.lateral / controller layout differ)")
    return genomes


def _atomic_write(path: Path, data: bytes) -> None:
    if jax.process_index() != 0:  # multi-host: every process computes the same; one writes
        return
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_json(path: Path, obj: Any) -> None:
    _atomic_write(path, (json.dumps(obj, indent=2, allow_nan=True) + "\n").encode())


def curve_rows(gen: int, out: rollout.Outcome) -> np.ndarray:
    """(R, len(CURVE_COLUMNS)) statistics of one evaluated generation, per run."""
    f = np.asarray(out.fitness, np.float64)
    fin = np.where(np.isfinite(f), f, np.nan)
    with np.errstate(all="ignore"):
        rows = np.stack([
            np.full(f.shape[0], gen, np.float64),
            np.nanmax(fin, axis=1), np.nanmean(fin, axis=1), np.nanmedian(fin, axis=1), np.nanmin(fin, axis=1),
            np.asarray(out.fell).sum(1), np.asarray(out.nonfinite).sum(1), np.asarray(out.steps).mean(1),
        ], axis=1)
    return rows


def _state_arrays(state: ga.GAState) -> dict[str, np.ndarray]:
    return {f"state.{k}": np.asarray(v) for k, v in vars(state).items()}


def save_checkpoint(path: Path, cfg: ExperimentConfig, state: ga.GAState, curves: np.ndarray,
                    elapsed: float, elites: rollout.Outcome | None = None) -> None:
    """``elites``: the outcomes of the current elites (kept so they need not be simulated again)."""
    buf = io.BytesIO()
    extra = {} if elites is None else {f"elites.{k}": np.asarray(v) for k, v in vars(elites).items()}
    np.savez(buf, format=np.array(CHECKPOINT_FORMAT), config=np.array(json.dumps(cfg.to_dict())),
             curves=curves, elapsed=np.array(elapsed), **_state_arrays(state), **extra)
    _atomic_write(path, buf.getvalue())


def load_elites(path: Path) -> rollout.Outcome | None:
    """The elites' outcomes stored with a checkpoint, if any."""
    with np.load(path, allow_pickle=False) as z:
        if "elites.fitness" not in z.files:
            return None
        # Checkpoints written before the foot-step count existed lack it (zeros: unknown).
        zero = np.zeros_like(np.array(z["elites.steps"]))
        return rollout.Outcome(**{k: np.array(z[f"elites.{k}"]) if f"elites.{k}" in z.files else zero
                                  for k in rollout.Outcome.__dataclass_fields__})


def elite_outcomes(out: rollout.Outcome, n_elites: int) -> rollout.Outcome:
    """The outcomes of the ``n_elites`` best of each run, in :func:`ga.tell`'s order (stable, best first)."""
    f = np.asarray(out.fitness, np.float32)
    order = np.argsort(-np.where(np.isfinite(f), f, -np.inf), axis=1, kind="stable")[:, :n_elites]
    return jax.tree.map(lambda x: np.take_along_axis(np.asarray(x), order, axis=1), out)


def load_checkpoint(path: Path, cfg: ExperimentConfig | None = None) -> tuple[ExperimentConfig, ga.GAState, np.ndarray, float]:
    """Read and check a checkpoint; with ``cfg``, it must belong to that config."""
    try:
        with np.load(path, allow_pickle=False) as z:
            fmt = str(z["format"])
            if fmt != CHECKPOINT_FORMAT:
                raise CheckpointError(f"{path}: format {fmt!r}, expected {CHECKPOINT_FORMAT!r}")
            saved = from_dict(json.loads(str(z["config"])))
            fields = ga.GAState.__dataclass_fields__
            state = ga.GAState(**{k: jnp.asarray(z[f"state.{k}"]) for k in fields})
            curves, elapsed = np.array(z["curves"]), float(z["elapsed"])
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, EOFError, ConfigError) as e:
        raise CheckpointError(f"{path}: not a readable mjx_biped checkpoint ({e})") from e
    if cfg is not None and saved.to_dict() != cfg.to_dict():
        diff = [k for k, v in flatten(cfg.to_dict()).items() if flatten(saved.to_dict()).get(k) != v]
        raise CheckpointError(f"{path}: belongs to another config (differs in {', '.join(diff)})")
    r, p = saved.runs, saved.ga.population
    if state.genomes.shape != (r, p, ctl.layout_of(saved).genome_size) or curves.ndim != 3 or curves.shape[1] != r:
        raise CheckpointError(f"{path}: array shapes do not match runs={r}, population={p}")
    return saved, state, curves, elapsed


def _write_curves(out_dir: Path, curves: np.ndarray) -> None:
    for r in range(curves.shape[1]):
        run_dir = out_dir / f"run_{r:03d}"
        run_dir.mkdir(parents=True, exist_ok=True)
        s = io.StringIO()
        w = csv.writer(s, lineterminator="\n")
        w.writerow(CURVE_COLUMNS)
        for row in curves[:, r]:
            w.writerow([int(row[0])] + [f"{x:.6g}" for x in row[1:5]] + [int(row[5]), int(row[6]), f"{row[7]:.1f}"])
        _atomic_write(run_dir / "curve.csv", s.getvalue().encode())


def _write_results(out_dir: Path, cfg: ExperimentConfig, state: ga.GAState, curves: np.ndarray,
                   meta: dict[str, Any], final: bool) -> None:
    _write_curves(out_dir, curves)
    runs = []
    for r in range(cfg.runs):
        run_dir = out_dir / f"run_{r:03d}"
        winner = {
            "run": r,
            "fitness": float(state.winner_fitness[r]),
            "generation": int(state.winner_generation[r]),
            "genome": np.asarray(state.winner_genome[r]).tolist(),
            "body": np.asarray(state.winner_body[r]).tolist(),
        }
        if final:
            _write_json(run_dir / "winner.json", winner)
            buf = io.BytesIO()
            np.savez(buf, genomes=np.asarray(state.genomes[r]), body=np.asarray(state.body[r]),
                     fitness=np.asarray(state.fitness[r]))
            _atomic_write(run_dir / "population.npz", buf.getvalue())
        _write_json(run_dir / "config.json", {"config": cfg.to_dict(), "run": r, **meta})
        runs.append({"run": r, "winner_fitness": winner["fitness"] if final else None,
                     "winner_generation": winner["generation"] if final else None,
                     **({"winner_leg_multiplier": winner["body"][0] if final else None} if cfg.body.leg_gene else {}),
                     "best_fitness": float(np.nanmax(curves[:, r, 1])),
                     "generations": int(curves[-1, r, 0])})
    _write_json(out_dir / "summary.json", {
        "condition": cfg.condition, "preset": cfg.ga.preset, "seed": cfg.seed, "morphology": cfg.body.morphology,
        "lateral": cfg.body.lateral, "terrain": cfg.sim.terrain, "inputs": cfg.controller.inputs,
        "population": cfg.ga.population, "lifetime": cfg.sim.lifetime, "complete": final,
        "generations_target": cfg.ga.generations, "runs": runs, **meta,
    })


def _fmt_eta(s: float) -> str:
    s = int(max(0, s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def evolve(cfg: ExperimentConfig, out_dir: str | os.PathLike, resume: bool = False,
           log: Callable[[str], None] | None = None, stop_after: int | None = None,
           per_world_fields: bool | None = None, time_limit: float | None = None,
           stall_timeout: float | None = wd.DEFAULT_STALL_SECONDS) -> ga.GAState:
    """Evolve ``cfg.runs`` runs of one condition into ``out_dir`` (see :func:`evolve_group`)."""
    return evolve_group([cfg], [out_dir], resume=resume, log=log, stop_after=stop_after,
                        per_world_fields=per_world_fields, time_limit=time_limit, stall_timeout=stall_timeout)[0]


@dataclass
class _Member:
    """One condition of a group: its config, directory, GA state and progress."""

    cfg: ExperimentConfig
    out: Path
    state: ga.GAState
    curves: list
    elapsed: float
    keys: tuple
    elites: rollout.Outcome | None = None  # outcomes of the current elites (ga.reevaluate_elites = false)

    @property
    def gen(self) -> int:
        return int(self.state.generation) + 1


def _open_member(cfg: ExperimentConfig, out_dir, resume: bool | str) -> _Member:
    """Open one condition: from its checkpoint (``resume``; "auto": if there is one) or fresh."""
    out = Path(out_dir)
    ckpt = out / "checkpoint.npz"
    k_init, k_ask = jax.random.split(jax.random.PRNGKey(cfg.seed))
    if resume and ckpt.is_file():
        _, state, curves, elapsed = load_checkpoint(ckpt, cfg)
        curves = list(curves)
        elites = load_elites(ckpt)
    elif resume is True:
        raise CheckpointError(f"--resume: no checkpoint at {ckpt}")
    else:
        if (out / "summary.json").exists() or ckpt.exists():
            raise FileExistsError(f"--out {out}: already holds an experiment; use --resume or another directory")
        seed = preload_genomes(cfg)
        state = ga.init(k_init, cfg.ga, cfg.runs, None if seed is None else jnp.asarray(seed), ctl.layout_of(cfg))
        if seed is not None:  # A19: preloaded runs start at the albatross leg length
            state = dataclasses.replace(state, body=state.body.at[..., 0].set(1.0))
        curves, elapsed, elites = [], 0.0, None
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "config.json", cfg.to_dict())
    return _Member(cfg, out, jax.device_put(state, jax.devices()[0]), curves, elapsed, (k_init, k_ask), elites)


def evolve_group(cfgs: list[ExperimentConfig], out_dirs: list, resume: bool | str = False,
                 log: Callable[[str], None] | None = None, stop_after: int | None = None,
                 per_world_fields: bool | None = None, time_limit: float | None = None,
                 stall_timeout: float | None = wd.DEFAULT_STALL_SECONDS) -> list[ga.GAState]:
    """Evolve several conditions of one body topology in lockstep, batched into one rollout.

    Each condition keeps its own GA state, seed and directory, so the results are those of
    running it alone (bit for bit on CPU when that also gives every world its own model fields,
    ``per_world_fields=True``; a fixed body alone otherwise shares one model, which is faster and
    agrees to float rounding). ``resume`` continues each from its checkpoint (a condition that is ahead
    waits for the others). ``stop_after`` stops (with a checkpoint) after that generation index,
    as a kill would; used to test resumption. ``time_limit`` (seconds from the call) stops the same
    way, with a checkpoint, before a generation that would likely end past it: for machines lent
    by the command (each GPU call here is at most 10 minutes). ``stall_timeout`` (seconds; None or
    0: off) arms a :class:`~mjx_biped.watchdog.Watchdog`: a generation that makes no progress for
    that long (and 10x the previous generation's time, with the process idle on a CPU) ends the
    process with a message and exit code :data:`~mjx_biped.watchdog.EXIT_STALLED`.
    """
    log = log or (lambda s: print(s, flush=True) if jax.process_index() == 0 else None)
    if len({c.ga.generations for c in cfgs}) != 1:
        raise ConfigError("ga.generations: conditions batched together must evolve for the same number of generations")
    members = [_open_member(c, o, resume) for c, o in zip(cfgs, out_dirs)]
    meta = {"versions": runtime.versions()}
    t0 = time.perf_counter()
    ev = Evaluator(cfgs, per_world_fields)
    n_gen = cfgs[0].ga.generations
    worlds = sum(c.runs * c.ga.population for c in cfgs)
    for mb in members:
        c = mb.cfg
        log(f"[{c.condition}] {c.runs} run(s) x {c.ga.population} walkers, {n_gen} generations, "
            f"{c.sim.lifetime:g} s lifetime, preset {c.ga.preset}" + (f", preloaded from {c.preload}" if c.preload else ""))
    meta["impl"] = ev.impl
    log(f"{worlds} worlds per batched step on {meta['versions']['device']} ({backend.NAMES[ev.impl]})"
        + (f", sharded over {ev.shard.n_devices} devices" if ev.shard.n_devices > 1 else ""))
    t_setup = time.perf_counter() - t0
    gen_times: list[float] = []
    # Resumed at the last generation (a stop or kill after its checkpoint, before its results were
    # written): the results are written from the checkpoint below, so nothing finished stays unfinished.
    at_target = [mb for mb in members if mb.gen > n_gen]
    names = ", ".join(c.condition for c in cfgs)
    where = {"gen": min(mb.gen for mb in members), "ckpt": [mb.gen - 1 for mb in members]}
    describe = lambda: (f"generation {where['gen']} of {names} (last checkpoints: "
                        + ", ".join(f"{mb.out / 'checkpoint.npz'} at generation {g}" if g >= 0 else f"none in {mb.out}"
                                    for mb, g in zip(members, where["ckpt"])) + ")")
    with contextlib.ExitStack() as guard:
        dog = guard.enter_context(wd.Watchdog(stall_timeout, describe, require_idle=jax.default_backend() == "cpu")) \
            if stall_timeout else None
        stopped = _generations(members, ev, n_gen, log, stop_after, time_limit, t0, gen_times, meta, where, dog)
    if stopped:
        return [mb.state for mb in members]
    for mb in at_target:
        _write_results(mb.out, mb.cfg, mb.state, np.stack(mb.curves), meta, final=True)
    for mb in members:
        log(f"[{mb.cfg.condition}] done: winners "
            f"{', '.join(f'{float(f):.3f}' for f in np.asarray(mb.state.winner_fitness))} -> {mb.out}")
    log(f"setup {t_setup:.1f} s, evolution {sum(gen_times):.1f} s")
    return [mb.state for mb in members]


def _generations(members: list[_Member], ev: Evaluator, n_gen: int, log: Callable[[str], None],
                 stop_after: int | None, time_limit: float | None, t0: float, gen_times: list[float],
                 meta: dict, where: dict, dog: wd.Watchdog | None) -> bool:
    """The generation loop of :func:`evolve_group`; True if it stopped before the last generation."""
    while min(mb.gen for mb in members) <= n_gen:
        gen = min(mb.gen for mb in members)
        tg = time.perf_counter()
        genomes, bodies, skip = [], [], []
        for mb in members:
            if gen == 0 or mb.gen != gen:  # a member ahead (after a partial stop) re-scores its population
                g, b = mb.state.genomes, mb.state.body
            else:
                g, b = ga.ask(jax.random.fold_in(mb.keys[1], gen), mb.state, mb.cfg.ga, ctl.layout_of(mb.cfg))
            genomes.append(g)
            bodies.append(b)
            # ga.ask keeps the elites in the first slots, unchanged: with reevaluate_elites off their
            # stored outcomes stand in for a second, identical simulation (the rollout is deterministic).
            n_el = ga.sizes(mb.cfg.ga)[1] if (mb.gen == gen and gen > 0 and mb.elites is not None
                                                and not mb.cfg.ga.reevaluate_elites) else 0
            skip.append(n_el)
        outcomes = jax.block_until_ready(ev([g[:, k:] for g, k in zip(genomes, skip)],
                                            [b[:, k:] for b, k in zip(bodies, skip)]))
        outcomes = [o if k == 0 else jax.tree.map(lambda e, x: np.concatenate([e, x], axis=1), mb.elites, o)
                    for mb, o, k in zip(members, outcomes, skip)]
        dt = time.perf_counter() - tg
        gen_times.append(dt)
        recent = gen_times[1:][-5:] or gen_times
        eta = np.mean(recent) * (n_gen - gen)
        done = gen == n_gen
        stopping = stop_after is not None and gen >= stop_after
        if time_limit is not None and time.perf_counter() - t0 + 1.5 * np.mean(recent) > time_limit:
            stopping = True
        for mb, g, b, o in zip(members, genomes, bodies, outcomes):
            if mb.gen != gen:
                continue
            mb.state = ga.tell(mb.state, g, b, o.fitness, mb.cfg.ga)
            mb.elites = elite_outcomes(o, ga.sizes(mb.cfg.ga)[1])
            rows = curve_rows(gen, o)
            mb.curves.append(rows)
            mb.elapsed += dt
            c = mb.cfg
            nf = int(rows[:, 6].sum())
            leg = f"  legs {float(np.mean(np.asarray(b)[..., 0])):.2f}" if c.body.leg_gene else ""
            log(f"{('[' + c.condition + '] ') if len(members) > 1 else ''}gen {gen:4d}/{n_gen}  "
                f"best {np.nanmax(rows[:, 1]):8.3f}  mean {np.nanmean(rows[:, 2]):8.3f}"
                f"  fell {int(rows[:, 5].sum()):4d}/{c.runs * c.ga.population}{leg}"
                + (f"  non-finite {nf}" if nf else "")
                + f"  {dt:7.2f} s/gen  ETA {_fmt_eta(eta)}")
            if done or stopping or gen % c.checkpoint_every == 0:
                save_checkpoint(mb.out / "checkpoint.npz", c, mb.state, np.stack(mb.curves), mb.elapsed, mb.elites)
                where["ckpt"][members.index(mb)] = gen
                _write_results(mb.out, c, mb.state, np.stack(mb.curves), meta, final=done)
        if dog is not None:
            dog.progress()
        where["gen"] = min(mb.gen for mb in members)
        if stopping and not done:
            why = "time limit reached" if stop_after is None or gen < stop_after else "stopped"
            log(f"{why} after generation {gen}; continue with --resume")
            return True
    return False
