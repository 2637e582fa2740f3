"""Speed of the real evolution rollout: batched-step latency and individual-steps/s.

Measured inside the same jitted episode the GA uses (controller, role swap, fall test, motor
emulation), with early exit disabled so every world runs every step; and the same model stepped
by native MuJoCo (``mujoco.rollout``, all CPU cores) for the ratio. Records are JSON lines.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import shlex
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import config, runtime, genotype
from ..physics import backend, model, rollout
from ..storage import runs, store


def _stamp() -> dict:
    """Date, command and XLA_FLAGS of a record (the flags: XLA reads them once, when its backend starts, and an A/B
    of XLA's options differs in nothing else)."""
    return {"date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "command": "mjx-biped " + shlex.join(sys.argv[1:]), "xla_flags": os.environ.get("XLA_FLAGS", "")}


def _append(out: str | None, records: list[dict]) -> None:
    """Append records to a JSON-lines file (one measurement per line; :func:`store.append_lines`: never a half
    line, and a refused write keeps the file as it was)."""
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        store.append_lines(Path(out), [json.dumps(r) for r in records])


def rollout_program(cfg: config.ExperimentConfig, batch: int, n_steps: int, graph: str | None = None,
                    capacity: tuple[int, int] | None = None, unroll: int = 1):
    """``call() -> Outcome``: the GA's jitted episode at ``batch`` random walkers for ``n_steps``, early exit
    off (every world runs every step), on ``cfg``'s concrete implementation; ``graph`` and ``capacity`` are
    MJX-Warp's graph mode and per-world buffers (:func:`backend.check_graph`, :func:`backend.check_capacity`;
    None: what the runs use); ``unroll`` the steps per iteration of the episode's scan (1: the runs')."""
    cfg = backend.concrete(cfg)
    genes = None
    if cfg.morph.genes:  # every world its own body, mapped from random genes inside the program (body_genes)
        from ..physics import body_genes

        bm = body_genes.BodyMap(cfg)
        m, idx = bm.m0, bm.idx
        mx = backend.put_model_of(m, cfg, graph, rbound=bm.largest_rbound())
        axes = model.batch_axes(mx, bm.fields)
        fn = rollout.make_evaluate(cfg, idx, model_axes=axes, early_exit=False, n_steps=n_steps, mj_model=m,
                                   body_map=bm.apply, capacity=capacity, unroll=unroll)
        lay = bm.layout
        genes = jax.device_put(np.random.default_rng(1).uniform(lay.lo, lay.hi, (batch, lay.n_genes)).astype(np.float32),
                               jax.devices()[0])
    else:
        m, idx = model.build(cfg)
        mx = backend.put_model_of(m, cfg, graph)
        fn = rollout.make_evaluate(cfg, idx, early_exit=False, n_steps=n_steps, mj_model=m, capacity=capacity,
                                   unroll=unroll)
    d0 = backend.make_data(m)
    lay = genotype.layout_of(cfg)
    genomes = genotype.random_genomes(np.random.default_rng(0), (batch,), lay)
    w = jax.device_put(genotype.weights(jnp.asarray(genomes), lay), jax.devices()[0])
    return lambda: fn(mx, d0, w, genes)


def warp_settings(cfg: config.ExperimentConfig, graph: str | None, capacity: tuple[int, int] | None) -> dict:
    """A record's MJX-Warp graph mode and per-world buffer capacity (empty for MJX-JAX)."""
    cfg = backend.concrete(cfg)
    if cfg.sim.impl != "warp":
        return {}
    m = model.build(cfg)[0] if capacity is None else None
    return {"warp_graph": graph or "default", "warp_capacity": list(capacity or backend.warp_capacity(m))}


def bench_mjx(cfg: config.ExperimentConfig, batch: int, n_steps: int, repeats: int = 2, graph: str | None = None,
              capacity: tuple[int, int] | None = None, unroll: int = 1) -> dict:
    """One record: compile time and per-step latency of the full rollout at ``batch`` worlds (early exit off;
    ``graph``, ``capacity``, ``unroll``: :func:`rollout_program`)."""
    call = rollout_program(cfg, batch, n_steps, graph, capacity, unroll)
    t0 = time.perf_counter()
    runtime.wait_for(call)
    first = time.perf_counter() - t0
    times = []
    host0 = backend.warp_host_runs()
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = runtime.wait_for(call)
        times.append(time.perf_counter() - t0)
    host = backend.warp_host_runs()
    run = float(np.median(times))
    assert int(np.asarray(out.steps).max()) == n_steps
    return {"engine": "mjx", "batch": batch, "steps": n_steps, "latency_ms": 1e3 * run / n_steps,
            "individual_steps_per_s": batch * n_steps / run, "compile_s": max(first - run, 0.0),
            "run_s": run, "fell_fraction": float(np.asarray(out.fell).mean()), "unroll": unroll,
            **warp_settings(cfg, graph, capacity), **warp_host(cfg, host0, host, repeats)}


def warp_host(cfg: config.ExperimentConfig, before: backend.HostRuns, after: backend.HostRuns,
              repeats: int) -> dict:
    """A record's Warp call bodies run per timed run and their host milliseconds (:class:`backend.HostRuns`:
    on a GPU, graph captures; 0 once every call replays its graph); empty for MJX-JAX."""
    if backend.concrete(cfg).sim.impl != "warp":
        return {}
    return {"warp_host_runs": (after.runs - before.runs) / repeats,
            "warp_host_ms": 1e3 * (after.seconds - before.seconds) / repeats}


def bench_native(cfg: config.ExperimentConfig, batch: int, n_steps: int) -> dict:
    """Native MuJoCo C on all cores, same model, open-loop servo targets (no Python per step)."""
    import mujoco
    from mujoco import rollout as mrollout

    m, _ = model.build(cfg)
    nthread = os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    state0 = np.zeros((batch, mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
    mujoco.mj_getState(m, datas[0], state0[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state0[:] = state0[0]
    rng = np.random.default_rng(0)
    ctrl = rng.uniform(-2, 2, size=(batch, n_steps, m.nu))
    with mrollout.Rollout(nthread=nthread) as r:
        r.rollout([m] * batch, datas, state0, ctrl)  # warm-up
        t0 = time.perf_counter()
        r.rollout([m] * batch, datas, state0, ctrl)
        run = time.perf_counter() - t0
    rec = {"engine": "native", "batch": batch, "steps": n_steps, "latency_ms": 1e3 * run / n_steps,
           "individual_steps_per_s": batch * n_steps / run, "compile_s": 0.0, "run_s": run, "nthread": nthread}
    if cfg.sim.slip_force:
        # Open loop: the slip force, computed per step by rollout.slip_friction in replays, is not applied.
        rec["note"] = "frictionless contacts without the per-step slip force"
    return rec


def physics_settings(cfg: config.ExperimentConfig) -> dict:
    """The physics a bench record was measured with."""
    cfg = backend.concrete(cfg)
    return {"iterations": cfg.sim.iterations, "ls_iterations": cfg.sim.ls_iterations,
            "timestep": cfg.sim.timestep, "integrator": "implicitfast", "solver": "Newton",
            "impratio": cfg.sim.impratio, "chunk_steps": cfg.sim.chunk_steps,
            "impl": cfg.sim.impl, "step": cfg.sim.step if cfg.sim.impl == "jax" else f"warp-{backend.of(cfg).warp_step}",
            **({"solver_loop": cfg.sim.warp_solver_loop, "graph": cfg.sim.warp_graph} if cfg.sim.impl == "warp" else {}),
            "matmul": cfg.sim.matmul, "lateral": cfg.body.lateral, "terrain": cfg.sim.terrain,
            "friction_model": cfg.sim.friction_model, "joint_compliance": cfg.body.joint_compliance,
            **({"body_genes": list(cfg.morph.names)} if cfg.morph.genes else {}),
            **({"terrain_cell": cfg.sim.terrain_cell} if cfg.sim.rough else {})}


def run(bodies: list[str], batches: list[int], n_steps: int, out: str | None, native: bool = True,
        overrides: dict | None = None, log=print, graphs: list[str | None] = (None,),
        capacity: tuple[int, int] | None = None, unrolls: list[int] = (1,)) -> list[dict]:
    """``bench``: each body at each batch size, once per Warp graph mode of ``graphs`` (None: MJX's default)
    and scan unroll of ``unrolls``, and native MuJoCo beside it (``native``). ``capacity``: MJX-Warp's
    per-world buffers (None: the runs')."""
    meta = runtime.versions()
    records = []
    graphs, unrolls = tuple(graphs), tuple(unrolls)
    n = len(bodies) * len(batches) * len(graphs) * len(unrolls)
    log(f"bench: {n} MJX program(s) to build and time ({len(bodies)} body(ies) x {len(batches)} batch size(s) x "
        f"{len(graphs)} graph mode(s) x {len(unrolls)} unroll(s)), each built once (or loaded from the cache)"
        + (", and native MuJoCo at each batch size" if native else ""))
    for body in bodies:
        cfg = backend.concrete(config.resolve(overrides={"body.morphology": body, **(overrides or {})}))
        for g in graphs:
            backend.check_graph(g, cfg.sim.impl)
        backend.check_capacity(capacity)
        settings = physics_settings(cfg)
        for b in batches:
            log(runtime.compiling(f"the {body} rollout for {b} worlds", rollout.compile_cost(cfg)))
            # one record at a time, written as soon as measured: a graph mode that fails keeps the others'
            for measure in [partial(bench_mjx, cfg, b, n_steps, graph=g, capacity=capacity, unroll=u)
                            for g in graphs for u in unrolls] + \
                    ([partial(bench_native, cfg, b, n_steps)] if native else []):
                r = measure()
                dev = meta["device"] if r["engine"] == "mjx" else f"cpu x{os.cpu_count()}"
                r.update({**_stamp(), "device": dev,
                          "jax": meta["jax"], "mujoco": meta["mujoco"], "body": body, "physics": settings})
                records.append(r)
                engine = r["engine"] + ("-warp" if r["engine"] == "mjx" and cfg.sim.impl == "warp" else "")
                extra = "".join(f"  {k} {r[k]}" for k in ("warp_graph", "warp_capacity") if k in r
                                and (graphs != (None,) or capacity is not None))
                extra += f"  unroll {r['unroll']}" if unrolls != (1,) and "unroll" in r else ""
                if "warp_host_runs" in r:
                    extra += f"  Warp bodies run {r['warp_host_runs']:g}/run ({r['warp_host_ms']:.1f} ms host)"
                log(f"{body:4s} {engine:8s} batch {b:6d}  {r['latency_ms']:8.3f} ms/step  "
                    f"{r['individual_steps_per_s']:12.0f} indiv-steps/s  compile {r['compile_s']:6.1f} s{extra}")
                _append(out, [r])
    return records


parse_setting = config.parse_setting  # the settings' grammar lives with the config fields they set


def check_settings(settings: list[str]) -> None:
    """Every setting of one bench-physics call parses (:func:`parse_setting`), and they share one Warp
    determinism mode: warp-lang's is process-wide (it builds its kernels once per process), so a call
    takes either warp: or warp_det: settings, not both."""
    parsed = [parse_setting(s) for s in settings]
    modes = {p["sim.warp_deterministic"] for p in parsed if p["sim.impl"] == "warp"}
    if len(modes) > 1:
        raise config.ConfigError("--settings: warp: and warp_det: settings run in separate bench-physics calls "
                                 "(warp-lang's determinism mode is set once per process)")


FLOOR_MARGIN = 0.05  # how far under the reference's own noise floor a setting may rank


def physics_check(exp_dir: str | Path, settings: list[str], reference: str, top: int, out: str | None,
                  lifetime: float | None = None, log=print, floor: str | None = None) -> list[dict]:
    """Fitness of evolved genomes under fast solver settings vs a high-accuracy reference.

    The GA only needs the ranking, so a setting is judged by the Spearman rank correlation of its
    fitness with the reference's. Chaotic walkers (sq, bt over 60 s) rank differently even between
    two high-accuracy settings, so with ``floor`` (a second, more accurate setting) the reference's
    own noise floor, rho(reference, floor), is measured too, and a setting is admissible when its rho
    is at least that floor minus :data:`FLOOR_MARGIN`; without it, when rho >= 0.9. Reported with
    the median relative difference.
    """
    from scipy import stats

    from ..evolution import evaluator

    for s in [reference, *settings, *([floor] if floor else [])]:  # refuse a malformed setting before any compute
        parse_setting(s)
    base, genomes, body = runs.read_populations(exp_dir, top)
    if top * base.runs > len(genomes):  # said, not silently fewer
        log(f"--top {top}: the runs' final populations hold fewer genomes; all of them are used "
            f"({len(genomes)} from {base.runs} run(s))")
    meta = runtime.versions()

    def fitness(setting: str) -> np.ndarray:
        over = {**parse_setting(setting), **({"sim.lifetime": lifetime} if lifetime else {})}
        ev = evaluator.Evaluator([config.resolve(base.to_dict(), over).physics])
        log(runtime.compiling(f"the {setting} rollout for {len(genomes)} worlds"))
        t0 = time.perf_counter()
        o = jax.block_until_ready(ev([jnp.asarray(genomes)[None]], [jnp.asarray(body)[None]]))[0]
        nonfinite = int(np.asarray(o.nonfinite).sum())
        log(f"  {setting}: {time.perf_counter() - t0:.1f} s"
            + (f"; {nonfinite} of {len(genomes)} genomes non-finite (fitness -inf, ranked last)" if nonfinite else ""))
        return np.asarray(o.fitness)[0]

    ref = fitness(reference)
    noise = None
    if floor:
        noise = float(stats.spearmanr(fitness(floor), ref).statistic)
        log(f"{base.body.morphology:4s} noise floor: {reference} vs {floor}: spearman {noise:.3f}")
    need = 0.9 if noise is None else noise - FLOOR_MARGIN
    records = []
    for s in settings:
        f = fitness(s)
        rho = float(stats.spearmanr(f, ref).statistic)
        rel = float(np.median(np.abs(f - ref) / np.maximum(np.abs(ref), 1e-3)))
        identical = float(np.mean(f == ref))
        rec = {**_stamp(), "device": meta["device"], "jax": meta["jax"], "mujoco": meta["mujoco"],
               "body": base.body.morphology, "setting": s,
               "reference": reference, "n_genomes": int(len(f)), "lifetime": lifetime or base.sim.lifetime,
               "spearman": rho, "median_rel_diff": rel, "identical_fraction": identical,
               "floor_setting": floor, "floor_spearman": noise, "required_spearman": need, "admissible": rho >= need}
        records.append(rec)
        log(f"{base.body.morphology:4s} {s:>6s} vs {reference}: spearman {rho:.3f}  median rel diff {rel:.3f}  "
            f"identical {identical:.0%}  {'admissible' if rho >= need else 'NOT admissible'} (needs {need:.3f})")
        _append(out, [rec])
    return records
