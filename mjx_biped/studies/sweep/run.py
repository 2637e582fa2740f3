"""Running a sweep: every batch evolved (resumably) into its point directories, then analysed."""

from __future__ import annotations

import dataclasses
import json
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from ... import runtime
from ...config import ConfigError
from ...evolution.watchdog import Stall
from ...outputs.analysis import parts_warning
from .. import protocol
from .grid import SWEEP, Plan, describe
from .report import analyze, point_dirs, read_sweep, write_text


def run(p: Plan, out_dir: str | Path, resume: bool = False, log: Callable[[str], None] = print,
        time_limit: float | None = None, stall: Stall = Stall(),
        stop_after_batches: int | None = None) -> dict | None:
    """Evolve (or continue) every point of ``p`` into ``out_dir``, then :func:`analyze` it.

    Returns the analysis, or None when stopped first (``time_limit`` seconds; ``stop_after_batches``
    batches done in this call, to test resumption); ``--resume`` continues from the checkpoints, in
    the point directories sweep.json names (an older sweep's too). ``stall``: see
    :func:`~mjx_biped.evolution.experiment.evolve_group`.
    """
    out = Path(out_dir)
    meta_path = out / SWEEP
    if out.exists() and any(out.iterdir()) and not resume:
        raise FileExistsError(f"--out {out}: not empty; use --resume to continue it")
    old = None
    if resume:
        if not meta_path.is_file():
            raise ConfigError(f"--resume: {out} holds no {SWEEP} (not a sweep directory)")
        old = read_sweep(out)
        if damaged := parts_warning(out):  # said now, not only inside REPORT.md at the end
            log(f"warning: {damaged}")
        if _plan_part(old) != _plan_part(json.loads(json.dumps(p.to_dict()))):
            raise ConfigError(f"--resume: {meta_path} holds another sweep (grid, config or --set differ)")
        p = dataclasses.replace(p, points=tuple(dataclasses.replace(pt, dir=d)
                                                for pt, d in zip(p.points, point_dirs(old))))
    plan_dict = json.loads(json.dumps(p.to_dict()))  # as sweep.json holds it
    from ...evolution import evaluator

    for k, batch in enumerate(p.batches, 1):  # every batch fits the device, before anything is written or compiled
        cfgs = [p.points[i].cfg for i in batch]
        evaluator.preflight(cfgs, sum(c.runs * c.ga.population for c in cfgs),
                            who=f"batch {k} ({len(batch)} points x runs x ga.population)",
                            lower="the points of the grid (split it into several sweeps), runs or ga.population")
    out.mkdir(parents=True, exist_ok=True)
    if old is None or old.get("baseline") != p.baseline or "dir" not in old["points"][0]:
        write_text(meta_path, json.dumps(plan_dict, indent=2) + "\n")
    for line in describe(p):
        log(line)
    if cost := _cost(p):
        log(cost)
    started, t0 = datetime.now(timezone.utc), time.perf_counter()
    try:
        finished = _run_batches(p, out, log, time_limit, stall, stop_after_batches, t0)
    finally:
        protocol._log_part(out, "sweep", dict(p.overrides), started, time.perf_counter() - t0,
                           tuple(pt.dir for pt in p.points))
    if not finished:
        return None
    result = analyze(out)
    log(f"sweep written to {out / 'sweep.csv'}, {out / 'REPORT.md'}")
    return result


def _cost(p: Plan) -> str | None:
    """The sweep's cost here, said before it starts: at most how long its episodes take (backend.STEP_COST, every
    walker living its whole lifetime) and the programs to build (None where no step cost was measured)."""
    from ...physics import backend, rollout

    total = 0.0
    for batch in p.batches:
        cfgs = [backend.concrete(p.points[i].cfg) for i in batch]
        worlds = sum(c.runs * c.ga.population for c in cfgs)
        bound = backend.expected_seconds(cfgs[0].sim.impl, worlds, max((c.ga.generations + 1) * c.n_steps for c in cfgs))
        if bound is None:
            return None
        total += bound
    return (f"at most {runtime.about(total)} of episodes to the end here (every walker living its whole "
            f"lifetime; falls end episodes sooner), besides building {len(p.batches)} program(s), one per batch "
            f"({rollout.compile_cost(p.points[0].cfg)} each, seconds from the cache)")


def _plan_part(meta: dict) -> dict:
    """What two sweeps must share for one to resume the other: the plan, less the baseline and the
    point directories (named by index now, by point name in older sweeps)."""
    keys = ("format", "config", "overrides", "grid", "config_values", "points", "batches")
    part = {k: meta.get(k) for k in keys}
    part["points"] = [{k: v for k, v in pt.items() if k != "dir"} for pt in part["points"] or []]
    return part


def _run_batches(p: Plan, out: Path, log: Callable[[str], None], time_limit: float | None,
                 stall: Stall, stop_after_batches: int | None, t0: float) -> bool:
    """Evolve the batches still to do, one :func:`~mjx_biped.evolution.experiment.evolve_group` each, with the
    sweep's ETA (from the worlds x generations done so far); True when every point is complete."""
    from ...evolution import experiment

    work = lambda idx: sum(p.points[i].cfg.runs * p.points[i].cfg.ga.population * (p.points[i].cfg.ga.generations + 1)
                           for i in idx)
    todo = [[i for i in b if not protocol._complete(out / p.points[i].dir)] for b in p.batches]
    left_work, done_work, done_time, evolved = sum(map(work, todo)), 0, 0.0, 0
    for k, batch in enumerate(todo):
        if not batch:
            log(f"== batch {k + 1}/{len(todo)}: already complete ==")
            continue
        elapsed = time.perf_counter() - t0
        eta = f", sweep ETA {experiment._fmt_eta(done_time / done_work * left_work)}" if done_work else ""
        log(f"== batch {k + 1}/{len(todo)}: {len(batch)} point(s), elapsed {experiment._fmt_eta(elapsed)}{eta} ==")
        if stop_after_batches is not None and evolved >= stop_after_batches:
            log("stopping early (stop_after_batches)")
            return False
        left = None if time_limit is None else time_limit - elapsed
        if left is not None and left <= 0:
            log("time limit reached")
            return False
        tb = time.perf_counter()
        experiment.evolve_group([p.points[i].cfg for i in batch], [out / p.points[i].dir for i in batch],
                                resume="auto", log=log, time_limit=left, stall=stall)
        runtime.release_programs()  # each batch builds its own programs: a long sweep kept them all (memory maps)
        if not all(protocol._complete(out / p.points[i].dir) for i in batch):
            return False
        done_time += time.perf_counter() - tb
        done_work += work(batch)
        left_work -= work(batch)
        evolved += 1
    return True
