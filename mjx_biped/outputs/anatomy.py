"""Where a batched MJX-Warp step's time goes (issue 46): ``mjx-biped bench-anatomy``.

On one H100 the project's step costs ~0.51 ms fixed plus ~0.08 us per world. The parts here take that
step apart, each writing JSON-lines records as ``bench`` does (device, versions, date, command):

- ``bare``: MJX's own ``mjx.step`` of the project's built model under ``vmap`` in a ``lax.scan`` (same
  implementation, world count, steps, Warp graph mode and buffers; no controller, no per-step work of
  the project), against which ``bench`` (the GA's episode, early exit off) is read;
- ``position``: the bare step after the backend's position stage, as the episode computes it for the
  controller (``backend.Physics.position``: on Warp two more Warp calls, kinematics and com_pos, per step);
- ``warp``: pure MuJoCo Warp (``mujoco_warp.step`` on the same MjModel and buffers, no JAX): Python calls
  one after another, a captured CUDA graph replayed ``steps`` times, and the same with a sync after each
  step (mujoco's own ``mjx/warp/testspeed.py`` does that last one); and the Warp launches per step;
- ``testspeed``: mujoco's own Warp benchmarks (``mujoco.mjx.warp.testspeed``, on CUDA only) run on the project's
  MjModel in this process (its MJCF alone would lose what ``model.finish`` sets after compiling): pure Warp
  (``benchmark_raw_warp``: a captured step, a sync after each) and MJX-Warp's step in a jitted scan
  (``benchmark``, with its XLA option ``xla_gpu_graph_min_graph_size=1``);
- ``profile``: ``jax.profiler.trace`` of the episode and of the bare step (a trace directory each), parsed
  by :func:`parse_trace` into kernels per step (Warp's and XLA's: fusions, copies, selects, ...), kernel
  time against the span per step (idle gaps: the host or launch latency is the limit);
- ``census``: the solver's iterations per step (``solver_niter``; the batch runs as long as its slowest
  world), the largest per step over the batch and their distribution, and the contacts and constraint
  rows Warp really uses against what the project allocates (``backend.warp_capacity``).
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import re
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from .. import config, genotype, runtime
from ..physics import backend, controller as ctl, model, rollout
from . import benchmark

PARTS = ("bare", "position", "warp", "testspeed", "profile", "census")


def _plain(cfg: config.ExperimentConfig):
    """The built model of a config without body genes (the anatomy parts step one body for all worlds)."""
    if cfg.morph.genes:
        raise config.ConfigError("bench-anatomy: morph.genes is not supported (one body for all worlds); "
                                 "bench times the body-gene episode")
    return model.build(cfg)


def _capacity(m, capacity):
    return backend.check_capacity(capacity) or backend.warp_capacity(m)


def _setup(cfg: config.ExperimentConfig, graph, capacity):
    """(concrete cfg, built model, indices, backend, mjx model, one world's data, data batcher) of a part."""
    cfg = backend.concrete(cfg)
    m, idx = _plain(cfg)
    phys = backend.of(cfg)
    mx = backend.put_model_of(m, cfg, graph)
    return cfg, m, idx, phys, mx, backend.make_data(m), phys.data_batcher(m, capacity)


def bare_program(cfg: config.ExperimentConfig, batch: int, n_steps: int, graph: str | None = None,
                 capacity: tuple[int, int] | None = None, position: bool = False):
    """``call() -> (qpos, qvel, overflowed)``: ``mjx.step`` of ``cfg``'s built model for ``batch`` worlds
    from the model's start pose, ``n_steps`` times in one ``lax.scan`` (controls zero), with the data made
    as the episode makes it (:meth:`backend.Physics.data_batcher`); ``graph``, ``capacity`` as
    :func:`benchmark.rollout_program`. ``position``: each step first runs the episode's position stage
    (:meth:`backend.Physics.position_stage`), whose results ``mjx.step`` computes again."""
    cfg, m, _, phys, mx, d0, batch_data = _setup(cfg, graph, capacity)
    vpos = jax.vmap(phys.position_stage, in_axes=(None, 0))
    vstep = jax.vmap(mjx.step, in_axes=(None, 0))

    @jax.jit
    def program(mx, d0):
        def body(c, _):
            d, over = c
            d = vstep(mx, vpos(mx, d) if position else d)
            return (d, over | phys.overflowed(d)), None

        d, over = jax.lax.scan(body, (batch_data(d0, batch), jnp.array(False)), None, length=n_steps)[0]
        return d.qpos, d.qvel, over

    return lambda: program(mx, d0)


def _timed(call, repeats: int = 2) -> tuple[float, float, object]:
    """(compile + first run s, median run s, last output) of a jitted ``call``."""
    t0 = time.perf_counter()
    runtime.wait_for(call)
    first = time.perf_counter() - t0
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = runtime.wait_for(call)
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times)), out


def bench_bare(cfg, batch: int, n_steps: int, graph=None, capacity=None, position: bool = False) -> dict:
    first, run, (qpos, _, over) = _timed(bare_program(cfg, batch, n_steps, graph, capacity, position))
    if bool(over):
        raise rollout.BufferOverflowError(f"bare step: MJX-Warp's buffers overflowed at {batch} worlds")
    return {"engine": "mjx-bare-position" if position else "mjx-bare", "batch": batch, "steps": n_steps,
            "latency_ms": 1e3 * run / n_steps,
            "individual_steps_per_s": batch * n_steps / run, "compile_s": max(first - run, 0.0), "run_s": run,
            "finite": bool(np.isfinite(np.asarray(qpos)).all()), **benchmark.warp_settings(cfg, graph, capacity)}


def _count_launches(fn) -> dict:
    """Warp kernel launches (``wp.launch``, ``wp.launch_tiled``) and copies (``wp.copy``) made by ``fn()``."""
    import warp as wp

    counts = {"launch": 0, "launch_tiled": 0, "copy": 0}
    real = {k: getattr(wp, k) for k in counts}

    def counting(name):
        def f(*a, **k):
            counts[name] += 1
            return real[name](*a, **k)
        return f

    try:
        for k in counts:
            setattr(wp, k, counting(k))
        fn()
    finally:
        for k, v in real.items():
            setattr(wp, k, v)
    return counts


def bench_warp(cfg, batch: int, n_steps: int, capacity=None) -> dict:
    """Pure MuJoCo Warp on the project's model and buffers: per-step latency of Python calls of
    ``mujoco_warp.step`` (one sync at the end), and on CUDA of one captured step's graph replayed
    ``n_steps`` times (one sync; and a sync after every step, as mujoco's testspeed.py does)."""
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw

    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, impl="warp"))
    m, _ = _plain(cfg)
    ncon, nefc = _capacity(m, capacity)
    backend.set_warp_determinism(cfg.sim.warp_deterministic)
    device = wp.get_device()
    rec = {"engine": "warp-raw", "batch": batch, "steps": n_steps, "warp_device": str(device),
           "warp_capacity": [ncon, nefc]}
    with wp.ScopedDevice(device):
        mw = mjw.put_model(m)
        dw = mjw.make_data(m, nworld=batch, naconmax=batch * ncon, njmax=nefc)
        t0 = time.perf_counter()
        mjw.step(mw, dw)  # loads (compiles) the kernels
        wp.synchronize()
        rec["load_s"] = time.perf_counter() - t0
        rec["launches_per_step"] = _count_launches(lambda: mjw.step(mw, dw))
        wp.synchronize()

        def timed(one, sync_each=False):
            t0 = time.perf_counter()
            for _ in range(n_steps):
                one()
                if sync_each:
                    wp.synchronize()
            wp.synchronize()
            return 1e3 * (time.perf_counter() - t0) / n_steps

        rec["latency_ms_calls"] = timed(lambda: mjw.step(mw, dw))
        if device.is_cuda:
            with wp.ScopedCapture() as cap:
                mjw.step(mw, dw)
            launch = partial(wp.capture_launch, cap.graph)
            launch()
            wp.synchronize()
            rec["latency_ms_graph"] = timed(launch)
            rec["latency_ms_graph_sync_each"] = timed(launch, sync_each=True)
        rec["latency_ms"] = rec.get("latency_ms_graph", rec["latency_ms_calls"])
        rec["individual_steps_per_s"] = 1e3 * batch / rec["latency_ms"]
        rec["overflow"] = bool(int(dw.nacon.numpy()[0]) > batch * ncon or (dw.nefc.numpy() > nefc).any())
        rec["qpos_finite"] = bool(np.isfinite(dw.qpos.numpy()).all())
    return rec


def bench_testspeed(cfg, batch: int, n_steps: int, capacity=None) -> dict:
    """mujoco's ``mjx/warp/testspeed.py`` benchmarks on the project's MjModel (CUDA only): ``benchmark_raw_warp``
    (function ``step``) and ``benchmark`` (``jax_warp``: MJX-Warp's step vmapped in a scan unrolled 4x, graph mode
    WARP), their flags set here; a benchmark that fails is recorded with its error."""
    import warp as wp
    from absl import flags
    from mujoco.mjx.warp import forward as wp_forward
    from mujoco.mjx.warp import testspeed

    m, _ = _plain(dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, impl="warp")))
    ncon, nefc = _capacity(m, capacity)
    rec = {"engine": "testspeed", "batch": batch, "steps": n_steps, "warp_capacity": [ncon, nefc], "unroll": 4}
    if not wp.get_device().is_cuda:
        return rec | {"note": "testspeed captures CUDA graphs: GPU only"}
    if not flags.FLAGS.is_parsed():
        flags.FLAGS.mark_as_parsed()
    flags.FLAGS.naconmax, flags.FLAGS.njmax = batch * ncon, nefc
    for key, bench in (("raw_warp", lambda: testspeed.benchmark_raw_warp(m, n_steps, batch, 4, function="step")),
                       ("jax_warp", lambda: testspeed.benchmark(
                           m, mjx.put_model(m, impl="warp", graph_mode=wp.JaxCallableGraphMode.WARP),
                           jax.vmap(wp_forward.step, in_axes=(None, 0)), n_steps, batch, 4))):
        try:
            jit, run, _ = bench()
            rec |= {f"latency_ms_{key}": 1e3 * run / n_steps, f"compile_s_{key}": jit}
        except Exception as e:  # recorded; the other benchmark still runs
            rec[f"error_{key}"] = f"{type(e).__name__}: {e}"[:300]
    rec["latency_ms"] = rec.get("latency_ms_raw_warp")
    return rec


# ---------------------------------------------------------------------------------------------- census

def census_program(cfg: config.ExperimentConfig, batch: int, n_steps: int, graph=None, capacity=None, seed: int = 0):
    """``call() -> dict of arrays``: the GA's per-world step (``rollout.world_step``: controller, slip force,
    MJX step) of ``batch`` random walkers for ``n_steps`` (no early exit; a fallen walker goes on), with per
    step the solver's iterations (largest and mean over the batch, and a histogram over every world-step),
    the contacts in Warp's shared buffer and each world's constraint rows."""
    cfg, m, idx, phys, mx, d0, batch_data = _setup(cfg, graph, capacity)
    lay = genotype.layout_of(cfg)
    w = genotype.weights(jnp.asarray(genotype.random_genomes(np.random.default_rng(seed), (batch,), lay)), lay)
    vstep = jax.vmap(partial(rollout.world_step, idx=idx, cfg=cfg), in_axes=(None, 0, 0, 0))
    top = cfg.sim.iterations
    warp = cfg.sim.impl == "warp"

    @jax.jit
    def program(mx, d0, w):
        d = rollout.first_data(phys, batch_data, mx, d0, batch)
        cs = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), ctl.initial_state(nv=d0.qvel.shape[0]))

        def body(c, _):
            d, cs, hist, fell, over = c
            d, cs, fallen = vstep(mx, d, cs, w)
            niter = d._impl.solver_niter.astype(jnp.int32)
            hist = hist + jnp.bincount(jnp.clip(niter, 0, top + 1), length=top + 2)
            per = {"niter_max": jnp.max(niter), "niter_mean": jnp.mean(niter.astype(jnp.float32))}
            if warp:
                per |= {"nacon": jnp.max(d._impl.nacon), "nefc_max": jnp.max(d._impl.nefc),
                        "nefc_mean": jnp.mean(d._impl.nefc.astype(jnp.float32))}
            else:  # MJX-JAX's buffers are static: its penetrating contacts instead
                per |= {"nacon": jnp.sum(d._impl.contact.dist < 0)}
            return (d, cs, hist, fell | fallen, over | phys.overflowed(d)), per

        init = (d, cs, jnp.zeros(top + 2, jnp.int32), jnp.zeros(batch, bool), jnp.array(False))
        (_, _, hist, fell, over), per = jax.lax.scan(body, init, None, length=n_steps)
        return {**per, "hist": hist, "fell": jnp.mean(fell.astype(jnp.float32)), "overflow": over}

    return lambda: program(mx, d0, w)


def census(cfg, batch: int, n_steps: int, graph=None, capacity=None, seed: int = 0) -> dict:
    """One record of :func:`census_program`'s counts: the distribution of the batch's largest solver iteration
    count per step, and the buffers used against the allocated capacity."""
    cfg = backend.concrete(cfg)
    t0 = time.perf_counter()
    o = {k: np.asarray(v) for k, v in runtime.wait_for(census_program(cfg, batch, n_steps, graph, capacity, seed)).items()}
    top = cfg.sim.iterations
    nmax = o["niter_max"]
    rec = {"engine": "census", "batch": batch, "steps": n_steps, "seed": seed, "wall_s": time.perf_counter() - t0,
           "iterations": top, "ls_iterations": cfg.sim.ls_iterations, "impl": cfg.sim.impl,
           "fell_fraction": float(o["fell"]), "overflow": bool(o["overflow"]),
           "nacon_max": int(o["nacon"].max()), "nacon_mean": float(o["nacon"].mean()),
           "nacon_max_per_world": float(o["nacon"].max()) / batch}
    if cfg.sim.impl != "warp":  # MJX-JAX's solver does not write solver_niter; its contacts: the penetrating ones
        return rec | {"note": "MJX-JAX writes no solver_niter; nacon: its penetrating contacts"}
    m, _ = _plain(cfg)
    ncon, nefc = _capacity(m, capacity)
    rec |= {"niter_max": int(nmax.max()), "niter_step_max_hist": np.bincount(nmax, minlength=top + 2).tolist(),
            "niter_step_max_at_limit": float(np.mean(nmax >= top)),
            "niter_world_hist": o["hist"].tolist(), "niter_world_mean": float(o["niter_mean"].mean())}
    return rec | {"nefc_max": int(o["nefc_max"].max()), "nefc_mean": float(o["nefc_mean"].mean()),
                  "warp_capacity": [ncon, nefc],
                  # what would hold this run with half again as much room (the shared contact buffer is a total)
                  "tight_capacity": [max(1, math.ceil(1.5 * o["nacon"].max() / batch)),
                                     max(1, math.ceil(1.5 * o["nefc_max"].max()))]}


# ---------------------------------------------------------------------------------------------- profile

def _trace_file(trace_dir: Path) -> Path:
    files = sorted(Path(trace_dir).rglob("*.trace.json.gz")) or sorted(Path(trace_dir).rglob("perfetto_trace.json.gz"))
    if not files:
        raise FileNotFoundError(f"no *.trace.json.gz under {trace_dir}")
    return files[-1]


def kind(name: str) -> str:
    """A device kernel's origin: "warp" (warp-lang names its CUDA kernels ``..._cuda_kernel_forward``) or
    XLA's kind: memcpy, memset, copy, select, dynamic-update-slice, reduce, fusion, gemm, other."""
    n = name.lower()
    if "cuda_kernel" in n:
        return "warp"
    for k, pat in (("memcpy", "memcpy"), ("memset", "memset"), ("copy", "copy"), ("select", "select"),
                   ("dynamic-update-slice", "dynamic_update_slice|dynamic-update-slice"), ("reduce", "reduce"),
                   ("fusion", "fusion"), ("gemm", "gemm|cublas|cutlass|gemv")):
        if re.search(pat, n):
            return k
    return "other"


_CONTROL = re.compile(r"^(while|conditional|call|end: )")
_DERIVED = re.compile(r"XLA|Steps|Launch|Framework|TensorFlow|Source", re.IGNORECASE)


def _gap_causes(gaps: list[tuple], events: list[dict], gpu: set, per: float, top: int) -> dict:
    """Where the device's idle gaps (start, end, kernel before, kernel after) sit: per pair of neighbouring kernels
    their count and idle us per step, and per host event (any complete event off the device's processes: the
    runtime's launches, syncs, copies, FFI calls) the us per step of the gaps it overlaps, so that what the host
    does while the GPU waits has a name."""
    pairs: dict[tuple, list] = {}
    for a, b, before, after in gaps:
        s = pairs.setdefault((before[:80], after[:80]), [0, 0.0])
        s[0] += 1
        s[1] += b - a
    # The idle time within [s, e] of any interval: F(e) - F(s), F the gaps' cumulative idle time (piecewise linear).
    xs = np.array([t for a, b, _, _ in gaps for t in (a, b)], np.float64)
    ys = np.concatenate([[0.0], np.repeat(np.cumsum([b - a for a, b, _, _ in gaps]), 2)[:-1]]) if gaps else xs
    host: dict[str, float] = {}
    hosted = [e for e in events if e["pid"] not in gpu]
    if gaps and hosted:
        s0 = np.array([e["ts"] for e in hosted], np.float64)
        idle = np.interp(s0 + np.array([e["dur"] for e in hosted], np.float64), xs, ys) - np.interp(s0, xs, ys)
        for e, d in zip(hosted, idle):
            if d > 0:
                host[e["name"][:80]] = host.get(e["name"][:80], 0.0) + float(d)
    return {"gaps_by_neighbours": [{"after": k[0], "before": k[1], "per_step": c * per, "idle_us_per_step": d * per}
                                   for k, (c, d) in sorted(pairs.items(), key=lambda kv: -kv[1][1])[:top]],
            "host_during_gaps": [{"name": n, "us_per_step": d * per}
                                 for n, d in sorted(host.items(), key=lambda kv: -kv[1])[:top]]}


def parse_trace(path: str | Path, n_steps: int, top: int = 12) -> dict:
    """Kernels per step of a ``jax.profiler.trace`` (its ``*.trace.json.gz``, or the directory holding it).

    The device's kernels are the complete events on the GPU processes' stream threads (``/device:GPU``,
    ``Stream ...``); on a CPU trace, XLA's thunks (events with an ``hlo_op``; loops and calls left out).
    Per step: kernel launches by origin (:func:`kind`), summed kernel time, the span from the first kernel's
    start to the last's end, the time some kernel runs (busy) and the idle rest; and where the gaps of more
    than 5 us sit (:func:`_gap_causes`).
    """
    path = Path(path)
    if path.is_dir():
        path = _trace_file(path)
    with gzip.open(path, "rt") as f:
        t = json.load(f)
    events = t["traceEvents"] if isinstance(t, dict) else t
    procs = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
    threads = {(e["pid"], e.get("tid")): e["args"]["name"] for e in events
               if e.get("ph") == "M" and e.get("name") == "thread_name"}
    gpu = {p for p, n in procs.items() if "/device:gpu" in n.lower()}
    complete = [e for e in events if e.get("ph") == "X" and "dur" in e]
    lines = sorted({threads.get((e["pid"], e.get("tid")), "?") for e in complete if e["pid"] in gpu})
    if gpu:
        source = "gpu"
        streams = {n for n in lines if n.startswith("Stream")}
        if not streams:  # another profiler's naming: every device line but the derived ones (ops, modules, steps)
            streams = {n for n in lines if not _DERIVED.search(n)}
        ks = [e for e in complete if e["pid"] in gpu and threads.get((e["pid"], e.get("tid")), "?") in streams]
    else:
        source = "cpu"
        ks = [e for e in complete if "hlo_op" in e.get("args", {}) and not _CONTROL.match(e["name"])]
    by_kind: dict[str, int] = {}
    kt_kind: dict[str, float] = {}
    by_name: dict[str, list] = {}
    for e in ks:
        k = kind(e["name"])
        by_kind[k] = by_kind.get(k, 0) + 1
        kt_kind[k] = kt_kind.get(k, 0.0) + e["dur"]
        s = by_name.setdefault(e["name"], [0, 0.0, k])
        s[0] += 1
        s[1] += e["dur"]
    iv = sorted((e["ts"], e["ts"] + e["dur"], e["name"]) for e in ks)
    busy, gaps, end, last = 0.0, [], None, None
    for a, b, name in iv:
        if end is None or a > end:
            if end is not None:
                gaps.append((end, a, last, name))
            busy += b - a
            end, last = b, name
        elif b > end:
            busy += b - end
            end, last = b, name
    span = (iv[-1][1] - iv[0][0]) if iv else 0.0
    per = 1.0 / n_steps
    names = sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]
    return {"trace": str(path.name), "source": source, "device_lines": lines[:12], "steps": n_steps, "kernels": len(ks),
            "kernels_per_step": len(ks) * per, "warp_per_step": by_kind.get("warp", 0) * per,
            "xla_per_step": (len(ks) - by_kind.get("warp", 0)) * per,
            "per_step_by_kind": {k: v * per for k, v in sorted(by_kind.items())},
            "kernel_us_per_step_by_kind": {k: v * per for k, v in sorted(kt_kind.items())},
            "kernel_us_per_step": sum(e["dur"] for e in ks) * per, "busy_us_per_step": busy * per,
            "span_us_per_step": span * per, "idle_us_per_step": (span - busy) * per,
            "busy_fraction": busy / span if span else None,
            "gaps_over_5us_per_step": sum(b - a > 5.0 for a, b, _, _ in gaps) * per,
            **_gap_causes([g for g in gaps if g[1] - g[0] > 5.0], complete, gpu, per, top),
            "top_kernels": [{"name": n[:120], "kind": k, "per_step": c * per, "us_per_step": d * per}
                            for n, (c, d, k) in names]}


def profile(cfg, batch: int, n_steps: int, trace_dir: str | Path, graph=None, capacity=None) -> list[dict]:
    """Traces of one run each (after a warm-up run) of the GA's episode (``trace_dir/rollout``) and of the bare
    step (``trace_dir/bare``), and a record of :func:`parse_trace` for each."""
    recs = []
    for what, call in (("rollout", benchmark.rollout_program(cfg, batch, n_steps, graph, capacity)),
                       ("bare", bare_program(cfg, batch, n_steps, graph, capacity))):
        runtime.wait_for(call)
        d = Path(trace_dir) / what
        with jax.profiler.trace(str(d), create_perfetto_trace=False):
            t0 = time.perf_counter()
            runtime.wait_for(call)
            wall = time.perf_counter() - t0
        rec = {"engine": f"profile-{what}", "batch": batch, "steps": n_steps, "wall_ms_per_step": 1e3 * wall / n_steps,
               "trace_dir": str(d), **parse_trace(d, n_steps), **benchmark.warp_settings(cfg, graph, capacity)}
        recs.append(rec)
    return recs


# ---------------------------------------------------------------------------------------------- command

def run(parts: list[str], bodies: list[str], batches: list[int], n_steps: int, out: str | None,
        overrides: dict | None = None, graph: str | None = None, capacity: tuple[int, int] | None = None,
        trace_dir: str | None = None, seed: int = 0, log=print) -> list[dict]:
    """``bench-anatomy``: each of ``parts`` (:data:`PARTS`) for each body at each batch size."""
    meta = runtime.versions()
    records = []
    for body in bodies:
        cfg = backend.concrete(config.resolve(overrides={"body.morphology": body, **(overrides or {})}))
        backend.check_graph(graph, cfg.sim.impl)
        backend.check_capacity(capacity)
        if cfg.morph.genes:
            _plain(cfg)  # refused before any compute
        settings = benchmark.physics_settings(cfg)
        for b in batches:
            for part in parts:
                log(runtime.compiling(f"bench-anatomy {part}: {body} at {b} worlds"))
                if part in ("bare", "position"):
                    recs = [bench_bare(cfg, b, n_steps, graph, capacity, position=part == "position")]
                elif part == "warp":
                    recs = [bench_warp(cfg, b, n_steps, capacity)]
                elif part == "testspeed":
                    recs = [bench_testspeed(cfg, b, n_steps, capacity)]
                elif part == "census":
                    recs = [census(cfg, b, n_steps, graph, capacity, seed)]
                elif part == "profile":
                    recs = profile(cfg, b, n_steps, Path(trace_dir or "anatomy-trace") / f"{body}-{b}", graph, capacity)
                else:
                    raise config.ConfigError(f"bench-anatomy: unknown part {part!r} (one of {', '.join(PARTS)})")
                for r in recs:
                    r.update({**benchmark._stamp(), "device": meta["device"], "jax": meta["jax"],
                              "mujoco": meta["mujoco"], "warp": _warp_version(), "body": body, "part": part,
                              "physics": settings})
                    records.append(r)
                    log(summary(r))
                benchmark._append(out, recs)
    return records


def _warp_version() -> str | None:
    from importlib import metadata

    try:
        return metadata.version("warp-lang")
    except metadata.PackageNotFoundError:
        return None


def summary(r: dict) -> str:
    """One line of a record."""
    head = f"{r['body']:4s} {r['engine']:16s} batch {r['batch']:6d}"
    if r["engine"].startswith("profile"):
        return (f"{head}  {r['kernels_per_step']:6.1f} kernels/step (warp {r['warp_per_step']:.1f}, xla "
                f"{r['xla_per_step']:.1f})  kernel {r['kernel_us_per_step']:8.1f} us  busy {r['busy_us_per_step']:8.1f} us"
                f"  span {r['span_us_per_step']:8.1f} us  wall {1e3 * r['wall_ms_per_step']:8.1f} us per step"
                + "".join(f"\n      idle {g['idle_us_per_step']:6.1f} us/step after {g['after'][:40]} before {g['before'][:40]}"
                          for g in r.get("gaps_by_neighbours", [])[:3])
                + "".join(f"\n      host in gaps {h['us_per_step']:6.1f} us/step: {h['name'][:60]}"
                          for h in r.get("host_during_gaps", [])[:3]))
    if r["engine"] == "census":
        if "nefc_max" not in r:
            return f"{head}  penetrating contacts max {r['nacon_max']} ({r['note']})"
        return (f"{head}  solver iterations: largest {r['niter_max']} of {r['iterations']}, the batch's largest per step "
                f"{r['niter_step_max_hist']} (at the limit {r['niter_step_max_at_limit']:.0%})  rows max {r['nefc_max']} "
                f"(capacity {r['warp_capacity'][1]})  contacts max {r['nacon_max_per_world']:.1f}/world (capacity "
                f"{r['warp_capacity'][0]})  tight {r['tight_capacity'][0]}/{r['tight_capacity'][1]}")
    if r["engine"] == "testspeed":
        if "note" in r:
            return f"{head}  {r['note']}"
        got = [f"{k} {r['latency_ms_' + k]:.3f} ms/step" if "latency_ms_" + k in r else f"{k} {r.get('error_' + k)}"
               for k in ("raw_warp", "jax_warp")]
        return f"{head}  " + "  ".join(got)
    if r["engine"] == "warp-raw":
        more = "".join(f"  {k[11:] or 'calls'} {r[k]:.3f}" for k in ("latency_ms_graph", "latency_ms_graph_sync_each")
                       if k in r)
        return (f"{head}  calls {r['latency_ms_calls']:8.3f}{more} ms/step  launches/step "
                f"{sum(r['launches_per_step'].values())}  load {r['load_s']:.1f} s")
    return f"{head}  {r['latency_ms']:8.3f} ms/step  compile {r['compile_s']:6.1f} s"
