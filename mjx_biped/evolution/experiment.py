"""The generation loop: R independent GA runs of one or more conditions, evolved in lockstep.

Each condition keeps its own GA state, seed and directory (written by :mod:`mjx_biped.storage.store`);
the conditions of one body topology are scored together by one :class:`~mjx_biped.evolution.evaluator.Evaluator`.
Checkpointed every few generations, resumable, stoppable by a time limit; a watchdog ends a stalled
run.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import genotype, runtime
from ..config import ConfigError, ExperimentConfig
from ..physics import backend, rollout
from ..storage import runs, store
from ..storage.store import CheckpointError, DamagedCheckpoint
from . import checkpoint, evaluator, ga, strategies
from . import watchdog as wd


def preload_genomes(cfg: ExperimentConfig) -> np.ndarray | None:
    """(runs, G) controllers of the source experiment's winners for a preloaded condition."""
    if not cfg.preload:
        return None
    try:
        winners = runs.read_winners(cfg.preload, cfg.runs)
    except runs.RunsError as e:
        raise ConfigError(f"preload: {e}") from e
    genomes = np.array([w["genome"] for w in winners], np.float32)
    size = genotype.layout_of(cfg).genome_size
    if genomes.shape[1] != size:
        raise ConfigError(f"preload: the winners in {cfg.preload} have {genomes.shape[1]} genes, this condition's "
                          f"controllers {size} (body.lateral / controller layout differ)")
    return genomes


def elite_outcomes(out: rollout.Outcome, elites: np.ndarray) -> rollout.Outcome:
    """The outcomes of each run's elites, ``elites`` (R, E) being the first E of :func:`ga.tell`'s order."""
    return jax.tree.map(lambda x: np.take_along_axis(np.asarray(x), elites, axis=1), out)


def _fmt_eta(s: float) -> str:
    s = int(max(0, s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def evolve(cfg: ExperimentConfig, out_dir: str | os.PathLike, resume: bool = False,
           log: Callable[[str], None] | None = None, stop_after: int | None = None,
           per_world_fields: bool | None = None, time_limit: float | None = None,
           stall: wd.Stall = wd.Stall()) -> ga.GAState:
    """Evolve ``cfg.runs`` runs of one condition into ``out_dir`` (see :func:`evolve_group`)."""
    return evolve_group([cfg], [out_dir], resume=resume, log=log, stop_after=stop_after,
                        per_world_fields=per_world_fields, time_limit=time_limit, stall=stall)[0]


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
    source: Path | None = None  # the checkpoint it was opened from (None: fresh)

    @property
    def gen(self) -> int:
        return int(self.state.generation) + 1


def _open_member(cfg: ExperimentConfig, out_dir, resume: bool | str,
                 log: Callable[[str], None] = print) -> _Member:
    """Open one condition: from its checkpoint (``resume``; "auto": if there is one) or fresh.

    Resuming falls back to the checkpoint before the last if the last is damaged (saying so in
    ``log``), and moves the run's end to ``cfg.ga.generations`` if that differs (:func:`ga.retarget`).
    """
    out = Path(out_dir)
    k_init, k_ask = jax.random.split(jax.random.PRNGKey(cfg.seed))
    source = None
    if resume and runs.has_checkpoint(out):
        try:
            source, (saved, state, curves, elapsed), elites = checkpoint.resume_point(out, cfg, log)
        except DamagedCheckpoint as e:
            _refuse_unrebuildable(out, e)
            raise
        if int(state.generation) > cfg.ga.generations:
            raise ConfigError(f"ga.generations: {cfg.ga.generations} is below generation {int(state.generation)}, "
                              f"which {out} has reached (resume to {int(state.generation)} or more)")
        if saved.ga.generations != cfg.ga.generations:
            log(f"[{cfg.condition}] end moved from generation {saved.ga.generations} to {cfg.ga.generations} "
                f"(the winner is drawn from the last {ga.n_winner_generations(cfg.ga)} generation(s) of the new end)")
            state = strategies.retarget(state, cfg.ga)
        curves = list(curves)
    elif resume is True:
        raise CheckpointError(f"--resume: no checkpoint at {out / runs.CHECKPOINT}")
    else:
        if runs.holds_experiment(out):
            raise FileExistsError(f"--out {out}: already holds an experiment; use --resume or another directory")
        seed = preload_genomes(cfg)
        state = strategies.init(k_init, cfg, None if seed is None else jnp.asarray(seed))
        curves, elapsed, elites = [], 0.0, None
    return _Member(cfg, out, jax.device_put(state, backend.local_device()), curves, elapsed, (k_init, k_ask), elites,
                   source)


def _write_configs(members: list[_Member]) -> None:
    """Each member's config.json (its directory made if new)."""
    for mb in members:
        store.make_dir(mb.out)
        store.write_json(mb.out / runs.CONFIG, mb.cfg.to_dict())


def _refuse_unrebuildable(out: Path, e: DamagedCheckpoint) -> None:
    """A finished experiment whose results are missing or damaged and whose checkpoints are unusable: raise
    :class:`~mjx_biped.storage.runs.RunsError` naming the results (what is lost) as well as the checkpoints."""
    try:
        done = runs.read_summary(out).get("complete") is True
        problems = runs.result_problems(out) if done else {}
    except runs.RunsError:
        return
    if problems:
        raise runs.unrebuildable(out, problems, str(e).removeprefix("--resume: ")) from e


def evolve_group(cfgs: list[ExperimentConfig], out_dirs: list, resume: bool | str = False,
                 log: Callable[[str], None] | None = None, stop_after: int | None = None,
                 per_world_fields: bool | None = None, time_limit: float | None = None,
                 stall: wd.Stall = wd.Stall()) -> list[ga.GAState]:
    """Evolve several conditions of one body topology in lockstep, batched into one rollout.

    Each condition keeps its own GA state, seed and directory, so the results are those of
    running it alone (bit for bit on CPU when that also gives every world its own model fields,
    ``per_world_fields=True``; a fixed body alone otherwise shares one model, which is faster and
    agrees to float rounding). ``resume`` continues each from its checkpoint (a condition that is ahead
    waits for the others). ``stop_after`` stops (with a checkpoint) after that generation index,
    as a kill would; used to test resumption. ``time_limit`` (seconds from the call) stops the same
    way, with a checkpoint, before a generation that would likely end past it: for machines lent
    by the command (each GPU call here is at most 10 minutes). ``stall``
    (:class:`~mjx_biped.evolution.watchdog.Stall`) arms a watchdog: a generation that makes no progress for
    ``stall.seconds`` (and 10x the previous generation's time, with the process idle on a CPU) ends the
    process with a message and exit code :data:`~mjx_biped.evolution.watchdog.EXIT_STALLED`; the message
    ends with ``stall.hint()``, the command that continues (the CLI's), where one is given.
    """
    log = log or (lambda s: print(s, flush=True) if jax.process_index() == 0 else None)
    if len({c.ga.generations for c in cfgs}) != 1:
        raise ConfigError("ga.generations: conditions batched together must evolve for the same number of generations")
    # Before anything is written (its lock included) or compiles: a batch that cannot fit, or that needs a
    # missing optional extra, is refused.
    evaluator.preflight(cfgs, sum(c.runs * c.ga.population for c in cfgs))
    for c, o in zip(cfgs, out_dirs):  # a directory where a result is written fails every write of it, late
        if blocked := runs.in_the_way(o, c.runs):
            what = "a file where a run directory is made" if blocked[0].is_file() else "a directory where"
            raise runs.RunsError(f"{blocked[0]}: is {what}"
                                 + ("" if blocked[0].is_file() else f" {c.condition}'s {blocked[0].name} is written")
                                 + (f" (and {len(blocked) - 1} more)" if len(blocked) > 1 else "")
                                 + "; move it away, then run the command again")
    with contextlib.ExitStack() as locks:
        for o in out_dirs:  # before anything is read: a second process writing there is refused
            locks.enter_context(store.lock(Path(o)))
        return _evolve_locked(cfgs, out_dirs, resume, log, stop_after, per_world_fields, time_limit, stall)


def _evolve_locked(cfgs: list[ExperimentConfig], out_dirs: list, resume: bool | str, log: Callable[[str], None],
                   stop_after: int | None, per_world_fields: bool | None, time_limit: float | None,
                   stall: wd.Stall) -> list[ga.GAState]:
    """:func:`evolve_group`, its directories locked."""
    members = [_open_member(c, o, resume, log) for c, o in zip(cfgs, out_dirs)]
    meta = {"versions": {**runtime.versions(), **strategies.versions(cfgs)}}
    n_gen = cfgs[0].ga.generations
    if all(mb.gen > n_gen for mb in members):  # every one finished: nothing to evolve, nothing to compile
        _write_configs(members)
        return _rewrite_results(members, meta, log)
    t0 = time.perf_counter()
    ev = evaluator.Evaluator(cfgs, per_world_fields)
    _write_configs(members)  # after every refusal the evaluator can make: a refused run writes nothing
    worlds = sum(c.runs * c.ga.population for c in cfgs)
    for mb in members:
        c = mb.cfg
        log(f"[{c.condition}] {c.runs} run(s) x {c.ga.population} walkers, {n_gen} generations, "
            f"{c.sim.lifetime:g} s lifetime, preset {c.ga.preset}"
            + (f", strategy {c.ga.strategy}" if c.ga.strategy != strategies.PAPER else "")
            + (f", preloaded from {c.preload}" if c.preload else ""))
    meta["impl"] = ev.impl
    steps = (n_gen + 1 - min(mb.gen for mb in members)) * max(c.n_steps for c in cfgs)  # generations still to run
    bound = backend.expected_seconds(ev.impl, worlds // ev.shard.n_devices, steps)
    log(f"{worlds} worlds per batched step on {meta['versions']['device']} ({backend.NAMES[ev.impl]})"
        + (f", sharded over {ev.shard.n_devices} devices" if ev.shard.n_devices > 1 else "")
        + ("" if bound is None else f"; at most {runtime.about(bound)} of episodes to the end here, once "
                                    "the program is built (every walker living its whole lifetime; falls end "
                                    "episodes sooner)"))
    if note := backend.determinism_note(ev.impl, cfgs[0].sim.warp_deterministic):
        log(note)
    t_setup = time.perf_counter() - t0
    gen_times: list[float] = []
    # Resumed at the last generation (a stop or kill after its checkpoint, before its results were
    # written): the results are written from the checkpoint below, so nothing finished stays unfinished.
    at_target = [mb for mb in members if mb.gen > n_gen]
    names = ", ".join(c.condition for c in cfgs)
    where = {"gen": min(mb.gen for mb in members), "ckpt": [mb.gen - 1 for mb in members]}
    describe = lambda: (f"generation {where['gen']} of {names} (last checkpoints: "
                        + ", ".join(f"{mb.out / runs.CHECKPOINT} at generation {g}" if g >= 0 else f"none in {mb.out}"
                                    for mb, g in zip(members, where["ckpt"])) + ")")
    with contextlib.ExitStack() as guard:
        dog = stall.watchdog(describe, require_idle=jax.default_backend() == "cpu")
        if dog is not None:
            guard.enter_context(dog)
        try:
            stopped = _generations(members, ev, n_gen, log, stop_after, time_limit, t0, gen_times, meta, where, dog)
            if not stopped:
                for mb in at_target:
                    checkpoint.write_results(mb.out, mb.cfg, mb.state, np.stack(mb.curves), meta, final=True)
        except runs.StorageError as e:  # a full disk, a file-size limit: what was kept, for the resume
            kept = max(where["ckpt"]) >= 0
            raise runs.StorageError(f"{e}; stopped in {describe()}" + ("; those checkpoints are intact" if kept else ""),
                                    resumable=kept) from e
    if stopped:
        return [mb.state for mb in members]
    for mb in members:
        log(f"[{mb.cfg.condition}] done: winners "
            f"{', '.join(f'{float(f):.3f}' for f in np.asarray(mb.state.winner_fitness))} -> {mb.out}")
    log(f"setup {t_setup:.1f} s, evolution {sum(gen_times):.1f} s")
    return [mb.state for mb in members]


def _rewrite_results(members: list[_Member], meta: dict, log: Callable[[str], None]) -> list[ga.GAState]:
    """The final results of finished conditions, written again from the checkpoints they were opened from (the
    final GA state and curves), with the versions and device recorded by the process that computed them where a
    record is left (:func:`~mjx_biped.storage.runs.recorded_meta`): the same files, byte for byte. A resume of a
    finished experiment whose results are missing or damaged rebuilds them so; one stopped or killed after its
    last checkpoint, before its results, finishes so."""
    meta["impl"] = backend.concrete(evaluator.physics_of(members[0].cfg)).sim.impl  # as evaluator.Evaluator does
    for mb in members:
        problems = {}
        if jax.process_index() == 0:
            with contextlib.suppress(runs.RunsError):
                problems = runs.result_problems(mb.out)
        own = runs.recorded_meta(mb.out, mb.cfg) or meta
        try:
            checkpoint.write_results(mb.out, mb.cfg, mb.state, np.stack(mb.curves), own, final=True)
        except runs.StorageError as e:
            raise runs.StorageError(f"{e}; {mb.source} is intact", resumable=True) from e
        fixed = f"; rebuilt {runs.describe_problems(mb.out, problems)}" if problems else ""
        log(f"[{mb.cfg.condition}] finished at generation {mb.gen - 1}: results written from {mb.source}{fixed}")
    return [mb.state for mb in members]


def _generations(members: list[_Member], ev: evaluator.Evaluator, n_gen: int, log: Callable[[str], None],
                 stop_after: int | None, time_limit: float | None, t0: float, gen_times: list[float],
                 meta: dict, where: dict, dog: wd.Watchdog | None) -> bool:
    """The generation loop of :func:`evolve_group`; True if it stopped before the last generation."""
    shapes: set[int] = set()   # batch sizes compiled so far (kept elites change the first one)
    compiled: list[bool] = []  # per generation: whether it built or loaded a program (not in the ETA)
    while min(mb.gen for mb in members) <= n_gen:
        gen = min(mb.gen for mb in members)
        tg = time.perf_counter()
        # Every program the generation builds or loads (the GA's ask too) keeps it out of the ETA.
        with runtime.compile_events() as xla:
            genomes, bodies, skip, asked, repaired = [], [], [], [], []
            for mb in members:
                s = mb.state
                if gen == 0 or mb.gen != gen:  # a member ahead (after a partial stop) re-scores its population
                    g, b, n_rep = s.genomes, s.legs, None
                else:
                    g, b, s, n_rep = strategies.ask(jax.random.fold_in(mb.keys[1], gen), s, mb.cfg)
                repaired.append(n_rep)
                genomes.append(g)
                bodies.append(b)
                asked.append(s)  # the state that asked for them (an evosax strategy's changes as it asks)
                # ga.ask keeps the elites in the first slots, unchanged: with reevaluate_elites off their
                # stored outcomes stand in for a second, identical simulation (the rollout is deterministic).
                n_el = strategies.kept_elites(mb.cfg.ga) if (mb.gen == gen and gen > 0 and mb.elites is not None
                                                             and not mb.cfg.ga.reevaluate_elites) else 0
                skip.append(n_el)
            n_worlds = sum(int(np.prod(np.shape(g)[:2])) - np.shape(g)[0] * k for g, k in zip(genomes, skip))
            if n_worlds not in shapes:
                log(runtime.compiling(f"the rollout for {n_worlds} worlds", rollout.compile_cost(members[0].cfg)))
                shapes.add(n_worlds)
            outcomes = jax.block_until_ready(ev([g[:, k:] for g, k in zip(genomes, skip)],
                                                [b[:, k:] for b, k in zip(bodies, skip)]))
        if xla.requests:
            log(f"  {xla.summary()}")
        outcomes = [o if k == 0 else jax.tree.map(lambda e, x: np.concatenate([e, x], axis=1), mb.elites, o)
                    for mb, o, k in zip(members, outcomes, skip)]
        dt = time.perf_counter() - tg
        gen_times.append(dt)
        compiled.append(xla.requests > 0)
        # A generation that compiled (the first, a new batch shape) is left out of the ETA.
        recent = [t for t, c in zip(gen_times, compiled) if not c][-5:]
        eta = np.mean(recent) * (n_gen - gen) if recent else None
        done = gen == n_gen
        stopping = stop_after is not None and gen >= stop_after
        if time_limit is not None and time.perf_counter() - t0 + 1.5 * (np.mean(recent) if recent else dt) > time_limit:
            stopping = True
        for mb, g, b, o, s, n_rep in zip(members, genomes, bodies, outcomes, asked, repaired):
            if mb.gen != gen:
                continue
            mb.state, order = strategies.tell(s, g, b, o.fitness, mb.cfg)
            mb.elites = elite_outcomes(o, np.asarray(order)[:, :strategies.kept_elites(mb.cfg.ga)])
            rows = store.curve_rows(gen, o)
            if mb.cfg.morph.genes:  # the body genes' spread and repairs, after the curve's columns (body.csv)
                rows = np.concatenate([rows, store.body_rows(genotype.body_layout_of(mb.cfg).values(np.asarray(b)),
                                                             n_rep)], axis=1)
            mb.curves.append(rows)
            mb.elapsed += dt
            c = mb.cfg
            nf = int(rows[:, 6].sum())
            leg = f"  legs {float(np.mean(np.asarray(b)[..., genotype.LEG_MULTIPLIER])):.2f}" if c.body.leg_gene else ""
            if c.morph.genes:
                lay = genotype.body_layout_of(c)
                spread = float(np.mean(np.std(lay.values(np.asarray(b)), axis=1)))
                leg = (f"  body spread {spread:.3f}" + ("" if n_rep is None else f", {int(np.sum(n_rep))} genes repaired"))
            log(f"{('[' + c.condition + '] ') if len(members) > 1 else ''}gen {gen:4d}/{n_gen}  "
                f"best {np.nanmax(rows[:, 1]):8.3f}  mean {np.nanmean(rows[:, 2]):8.3f}"
                f"  fell {int(rows[:, 5].sum()):4d}/{c.runs * c.ga.population}{leg}"
                + (f"  non-finite {nf}" if nf else "")
                + f"  {dt:7.2f} s/gen  ETA {_fmt_eta(eta) if eta is not None else 'after the next generation'}")
            if done or stopping or gen % c.checkpoint_every == 0:
                checkpoint.save_checkpoint(mb.out, c, mb.state, np.stack(mb.curves), mb.elapsed, mb.elites)
                where["ckpt"][members.index(mb)] = gen
                checkpoint.write_results(mb.out, c, mb.state, np.stack(mb.curves), meta, final=done)
        if dog is not None:
            dog.progress()
        where["gen"] = min(mb.gen for mb in members)
        if stopping and not done:
            why = "time limit reached" if stop_after is None or gen < stop_after else "stopped"
            log(f"{why} after generation {gen}")
            return True
    return False
