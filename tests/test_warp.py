"""MJX-Warp (``sim.impl = "warp"``) against MJX-JAX on the same model, on CPU (Warp's CPU backend).

Warp reads foot contacts from kinematics (``rollout.feet_touching``) because its contact buffer is
shared by all worlds; the first test checks that this equals the contact-based flags of MJX-JAX.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx
from scipy import stats

from conftest import TINY, random_genomes
from mjx_biped.physics import backend, body_genes, model, rollout, controller as ctl
from mjx_biped import config, genotype
from mjx_biped.evolution.evaluator import Evaluator

warp = pytest.importorskip("warp", reason="warp-lang is part of the test extra (pyproject.toml)")


@pytest.fixture(scope="module")
def warp_cfg():
    """The tiny shape on MJX-Warp with its three-call step, the reference the other Warp steps are held to."""
    return config.resolve(overrides={**TINY, "sim.impl": "warp", "sim.warp_step": "separate"})


@pytest.fixture(scope="module")
def genomes(tiny_cfg):
    return random_genomes(np.random.default_rng(7), (tiny_cfg.runs, tiny_cfg.ga.population))


def test_geometric_foot_flags_equal_floor_contacts(tiny_cfg, built, evaluator, genomes):
    """On flat ground 'foot box below z = 0 at q_t' is exactly 'a penetrating foot-floor contact at q_t'."""
    m, idx = built
    feet = jnp.asarray(idx.foot_geoms)

    @jax.jit
    def flags(mx, d0, w):
        def body(c, _):
            d, cs = c
            d_next, cs_next, _ = rollout.world_step(mx, d, cs, w, idx, tiny_cfg)
            geo = rollout.feet_touching(mjx.kinematics(mx, d), idx, mx.geom_size[feet])
            return (d_next, cs_next), (cs_next.feet, geo)

        return jax.lax.scan(body, (d0, ctl.initial_state(nv=m.nv)), None, length=tiny_cfg.n_steps)[1]

    n_contact_steps = 0
    for g in genomes[0, :3]:
        contact, geo = (np.asarray(a) for a in flags(evaluator.mx, evaluator.data0,
                                                      genotype.weights(jnp.asarray(g), genotype.Layout())))
        assert np.array_equal(contact, geo)
        n_contact_steps += int(contact.any(axis=1).sum())
    assert n_contact_steps > 100  # the feet do touch down: the comparison is not vacuous


def test_warp_trajectory_matches_jax(warp_cfg, built, trajectory, evaluator, genomes):
    """One world, 200 steps: MJX-Warp and MJX-JAX (both float32) stay within float rounding."""
    m, idx = built
    traj = rollout.make_trajectory(warp_cfg, idx, warp_cfg.n_steps, mj_model=m)
    mx = backend.put_model(m, "warp")
    for g in genomes[1, :2]:
        w = genotype.weights(jnp.asarray(g), genotype.Layout())
        q_w, fell_w = (np.asarray(a) for a in traj(mx, evaluator.data0, w))
        q_j, fell_j = (np.asarray(a) for a in trajectory(evaluator.mx, evaluator.data0, w))
        assert np.abs(q_w - q_j)[:100].max() < 1e-4
        assert np.abs(q_w - q_j).max() < 1e-2
        assert np.array_equal(fell_w, fell_j)


@pytest.fixture(scope="module")
def strong(genomes):
    g = genomes.copy()
    g[:, ::2] *= 30.0  # strong reflexes: some walkers fall within the tiny 1 s lifetime
    return jnp.asarray(g)


@pytest.fixture(scope="module")
def warp_outcomes(warp_cfg, strong):
    """The batched Warp episode of the strong-reflex walkers (sim.warp_step = "separate", the three-call step;
    the default "split" is held to it bit for bit below)."""
    return Evaluator([warp_cfg])([strong], [None])[0]


def test_warp_evaluator_ranks_like_jax(warp_outcomes, evaluator, strong):
    """The batched Warp episode (early exit, falls, fitness) against MJX-JAX's on 20 walkers."""
    out_w = warp_outcomes
    out_j = evaluator([strong], [None])[0]
    f_w, f_j = np.asarray(out_w.fitness).ravel(), np.asarray(out_j.fitness).ravel()
    assert stats.spearmanr(f_w, f_j).statistic > 0.98
    assert np.median(np.abs(f_w - f_j)) < 2e-3
    assert np.mean(np.asarray(out_w.steps) == np.asarray(out_j.steps)) >= 0.9
    assert np.asarray(out_j.fell).any()  # falls happen, so early exit and the fall rule are exercised


def _warp_calls(jaxpr) -> int:
    """Warp FFI calls in a jaxpr, its sub-jaxprs (vmap rules, scans) included."""
    n = 0
    for eqn in jaxpr.eqns:
        n += eqn.primitive.name == "ffi_call"
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    n += _warp_calls(inner)
    return n


def _two_worlds(built, strong, cfg):
    """Two strong-reflex walkers on Warp: the model, their first data, controller state and weights."""
    m, _ = built
    mx, d0 = backend.put_model(m, "warp"), backend.make_data(m)
    d = backend.of(cfg).data_batcher(m)(d0, 2)
    cs = jax.tree.map(lambda x: jnp.broadcast_to(x, (2,) + x.shape), ctl.initial_state(nv=m.nv))
    return mx, d, cs, genotype.weights(strong[0, :2], genotype.Layout())


def _world_steps(cfg, idx):
    """``cfg``'s world step over a batch of worlds sharing one model."""
    return jax.vmap(partial(rollout.world_step, idx=idx, cfg=cfg), in_axes=(None, 0, 0, 0))


def test_merged_warp_step_is_the_three_calls_in_one(warp_cfg, built, warp_outcomes, strong):
    """sim.warp_step = "merged": a step is one Warp call (the position stage the controller reads comes out of
    the step before), with the episode's outcomes bit for bit those of the three calls (Warp's CPU backend is
    deterministic); the world's first position stage is computed before its first step."""
    merged = dataclasses.replace(warp_cfg, sim=dataclasses.replace(warp_cfg.sim, warp_step="merged"))
    mx, d, cs, w = _two_worlds(built, strong, warp_cfg)
    for cfg, calls in ((warp_cfg, 3), (merged, 1)):
        step = _world_steps(cfg, built[1])
        assert _warp_calls(jax.make_jaxpr(step)(mx, d, cs, w).jaxpr) == calls, cfg.sim.warp_step
    out = Evaluator([merged])([strong], [None])[0]
    for f in ("fitness", "steps", "fell", "foot_steps"):
        assert np.array_equal(np.asarray(getattr(out, f)), np.asarray(getattr(warp_outcomes, f))), f
    assert len(np.unique(np.asarray(out.fitness))) > 10  # the walkers differ: equality is not vacuous


def test_split_warp_step_is_the_three_calls_in_two(warp_cfg, built, warp_outcomes, strong):
    """sim.warp_step = "split": MuJoCo Warp's step cut where the controller acts, two Warp calls per step (the
    controller reads the first half's kinematics, which the step no longer computes again), with the episode's
    outcomes and end state bit for bit those of the three calls on Warp's CPU backend."""
    split = dataclasses.replace(warp_cfg, sim=dataclasses.replace(warp_cfg.sim, warp_step="split"))
    mx, d, cs, w = _two_worlds(built, strong, warp_cfg)
    ends = []
    for cfg, calls in ((warp_cfg, 3), (split, 2)):
        step = _world_steps(cfg, built[1])
        assert _warp_calls(jax.make_jaxpr(step)(mx, d, cs, w).jaxpr) == calls, cfg.sim.warp_step
        run = jax.jit(lambda d, cs: jax.lax.fori_loop(0, 40, lambda _, c: step(mx, *c, w)[:2], (d, cs)))
        ends.append(run(d, cs)[0])
    for f in ("qpos", "qvel", "qacc", "xpos", "qfrc_constraint"):
        assert np.array_equal(np.asarray(getattr(ends[0], f)), np.asarray(getattr(ends[1], f))), f
    out = Evaluator([split])([strong], [None])[0]
    for f in ("fitness", "steps", "fell", "foot_steps"):
        assert np.array_equal(np.asarray(getattr(out, f)), np.asarray(getattr(warp_outcomes, f))), f
    assert len(np.unique(np.asarray(out.fitness))) > 10  # the walkers differ: equality is not vacuous


def test_the_chunk_step_runs_the_controller_in_warp_as_the_split_step_runs_it_in_jax(warp_cfg, built, warp_outcomes,
                                                                                     strong, monkeypatch):
    """sim.warp_step = "chunk": a whole chunk of steps in one Warp call, the controller, slip force and bookkeeping
    as Warp kernels (physics.warp_control). Over 10 steps its outcomes are the split step's to float32 rounding
    (the same operations in another order); over the tiny 1 s episode, with falls and early exit, the same walkers
    fall at the same steps and go as far within the chaos of 200 steps. The program holds one Warp call (per
    chunk) where the split step's holds two (per step)."""
    chunk = dataclasses.replace(warp_cfg, sim=dataclasses.replace(warp_cfg.sim, warp_step="chunk"))
    assert backend.of(chunk).warp_step == "chunk"
    out = Evaluator([chunk])([strong], [None])[0]
    for f in ("steps", "fell", "nonfinite"):
        assert np.array_equal(np.asarray(getattr(out, f)), np.asarray(getattr(warp_outcomes, f))), f
    assert 0 < int(np.sum(np.asarray(out.fell))) < out.fell.size  # some fall early, some live the episode
    # (one walker here is chaotic enough that XLA's optimisation level alone moves it 5e-3 m in 1 s)
    diff = np.abs(np.asarray(out.fitness) - np.asarray(warp_outcomes.fitness))
    assert np.median(diff) < 1e-5 and np.max(diff) < 2e-2
    assert np.max(np.abs(np.asarray(out.foot_steps) - np.asarray(warp_outcomes.foot_steps))) <= 2
    short = {"sim.lifetime": 0.05, "sim.chunk_steps": 10}
    outs, runs, made = {}, {}, []
    # the kernels' constant arrays are copied from NumPy outside the call's graph capture (on a GPU a recorded copy
    # would repeat from freed host memory on every replay): through backend.outside_capture
    inner = backend.outside_capture
    monkeypatch.setattr(backend, "outside_capture", lambda device, make: made.append(inner(device, make)) or made[-1])
    for step in ("split", "chunk"):
        cfg = config.resolve(overrides={**TINY, **short, "sim.impl": "warp", "sim.warp_step": step})
        before = backend.warp_host_runs()
        outs[step] = Evaluator([cfg])([strong], [None])[0]
        runs[step] = backend.warp_host_runs().runs - before.runs
    a, b = outs["split"], outs["chunk"]
    # On a CPU every Warp call runs its Python body (on a GPU only a graph capture does): the bench's
    # warp_host_runs counts two per split step and one per chunk.
    n = int(np.max(np.asarray(a.steps)))
    assert n == 10 and runs == {"split": 2 * n, "chunk": n // 10}
    assert len(made) == 1 and {"jnt_qpos", "points", "dofs", "mask"} <= set(made[0])  # once, by the chunk body
    assert np.allclose(np.asarray(a.fitness), np.asarray(b.fitness), rtol=0, atol=1e-7)
    assert np.array_equal(np.asarray(a.foot_steps), np.asarray(b.foot_steps))
    assert len(np.unique(np.asarray(a.fitness))) > 10
    m, idx = built
    mx, d0 = backend.put_model(m, "warp"), backend.make_data(m)
    w = genotype.weights(strong[0], genotype.Layout())
    for cfg, calls in ((dataclasses.replace(chunk, sim=dataclasses.replace(chunk.sim, warp_step="split")), 2),
                       (chunk, 1)):
        traced = rollout.make_evaluate(cfg, idx, mj_model=m).trace(mx, d0, w)
        assert _warp_calls(traced.jaxpr.jaxpr) == calls, cfg.sim.warp_step


def test_the_split_step_is_not_used_where_the_controller_changes_the_armature():
    """With sim.dampers = "solver" the controller changes the armature each step, after the split step's first half
    has built M: that combination runs the three-call step (which builds M with the step's model), and bench
    records say so."""
    from mjx_biped.outputs import benchmark

    base = {**TINY, "sim.impl": "warp"}
    assert backend.of(config.resolve(overrides=base)).split  # the default elsewhere
    solver = config.resolve(overrides={**base, "sim.dampers": "solver"})
    assert solver.sim.warp_step == "split" and not backend.of(solver).split and not backend.of(solver).merged
    assert benchmark.physics_settings(solver)["step"] == "warp-separate"
    assert benchmark.physics_settings(config.resolve(overrides=base))["step"] == "warp-split"
    assert benchmark.physics_settings(config.resolve(overrides=base))["graph"] == "warp"  # a record says who captured


def test_fixed_solver_loop_is_the_conditional_loop(warp_cfg, built, warp_outcomes, strong):
    """sim.warp_solver_loop = "fixed": MuJoCo Warp's solver iterations as a loop of sim.iterations passes (its path
    without CUDA graph conditional nodes), each world skipping once converged, against the conditional loop that
    stops when every world has: the episode's outcomes bit for bit on Warp's CPU backend."""
    m, _ = built
    assert backend.put_model(m, "warp").opt._impl.graph_conditional is True  # MuJoCo Warp's own default
    assert backend.put_model(m, "warp", solver_loop="fixed").opt._impl.graph_conditional is False
    with pytest.raises(config.ConfigError, match="warp_solver_loop"):
        backend.put_model(m, "warp", solver_loop="unrolled")
    fixed = dataclasses.replace(warp_cfg, sim=dataclasses.replace(warp_cfg.sim, warp_solver_loop="fixed"))
    out = Evaluator([fixed])([strong], [None])[0]
    for f in ("fitness", "steps", "fell", "foot_steps"):
        assert np.array_equal(np.asarray(getattr(out, f)), np.asarray(getattr(warp_outcomes, f))), f
    assert len(np.unique(np.asarray(out.fitness))) > 10  # the walkers differ: equality is not vacuous


def test_sim_warp_graph_xla_is_warp_langs_graph_mode_jax_with_the_fixed_loop(monkeypatch, built):
    """sim.warp_graph: "xla" puts the model with warp-lang's graph mode JAX (XLA records each Warp call), "warp" with
    MJX's default; a benchmark's graph mode takes its place; "xla" beside the conditional solver loop, which cannot
    be a node of XLA's graphs, is refused naming both fields."""
    m, _ = built
    warp = config.resolve(overrides={"sim.impl": "warp", "sim.warp_solver_loop": "fixed"})
    xla = dataclasses.replace(warp, sim=dataclasses.replace(warp.sim, warp_graph="xla"))
    assert int(backend.put_model_of(m, xla).opt._impl.graph_conditional) == 0
    asked = []
    monkeypatch.setattr(backend, "put_model", lambda m, impl, det, graph, rbound, solver_loop: asked.append(
        (impl, det, graph, solver_loop)))
    backend.put_model_of(m, warp), backend.put_model_of(m, xla), backend.put_model_of(m, xla, "WARP_STAGED_EX")
    assert asked == [("warp", False, None, "fixed"), ("warp", False, "JAX", "fixed"),
                     ("warp", False, "WARP_STAGED_EX", "fixed")]
    with pytest.raises(config.ConfigError, match=r"sim.warp_graph: 'xla' needs sim.warp_solver_loop = 'fixed'"):
        config.resolve(overrides={"sim.impl": "warp", "sim.warp_graph": "xla"})
    assert config.default("sim.warp_graph") == config.LEGACY["sim.warp_graph"] == "warp"  # the protocol's capture


def test_warp_calls_recorded_by_xla_keep_their_temporaries_and_compute_the_same(monkeypatch, warp_cfg, built, strong):
    """Under sim.warp_graph = "xla" the project's Warp calls keep MuJoCo Warp's temporary arrays from call to call
    (backend.kept_allocations: a call XLA records may hold no allocation, a memory node): after the first run a
    program's 40 steps allocate no Warp array, where Warp's own capture allocates in every step, and the worlds'
    states are bit for bit the same (Warp's CPU backend)."""
    import warp._src.types as wtypes

    m, idx = built
    fixed = dataclasses.replace(warp_cfg, sim=dataclasses.replace(warp_cfg.sim, warp_step="split",
                                                                  warp_solver_loop="fixed"))
    xla = dataclasses.replace(fixed, sim=dataclasses.replace(fixed.sim, warp_graph="xla"))
    assert backend.of(xla).kept and not backend.of(fixed).kept
    _, d, cs, w = _two_worlds(built, strong, fixed)
    new = wtypes.array._init_new
    ends, allocated = [], []
    for cfg in (fixed, xla):
        mx, step = backend.put_model_of(m, cfg), _world_steps(cfg, idx)
        run = jax.jit(lambda d, cs: jax.lax.fori_loop(0, 40, lambda _, c: step(mx, *c, w)[:2], (d, cs)))
        jax.block_until_ready(run(d, cs))  # built, and the kept arrays made
        count = []
        monkeypatch.setattr(wtypes.array, "_init_new", lambda self, *a, **k: (count.append(1), new(self, *a, **k))[1])
        ends.append(jax.block_until_ready(run(d, cs))[0])
        monkeypatch.setattr(wtypes.array, "_init_new", new)
        allocated.append(len(count))
    assert allocated[0] >= 40 and allocated[1] == 0, allocated
    for f in ("qpos", "qvel", "qacc", "xpos", "qfrc_constraint"):
        assert np.array_equal(np.asarray(getattr(ends[0], f)), np.asarray(getattr(ends[1], f))), f
    assert not np.array_equal(np.asarray(ends[0].qpos), np.asarray(d.qpos))  # the worlds moved


def test_warp_keeps_the_streams_it_did_not_create_registered(monkeypatch, built):
    """After put_model on MJX-Warp, a collected wrapper of XLA's stream (owner False) no longer unregisters it from
    warp-lang (the GPU's "unknown stream": backend.keep_external_streams), and a stream Warp created is still
    destroyed."""
    import types

    import warp._src.context as wctx

    backend.put_model(built[0], "warp")
    calls = []
    core = types.SimpleNamespace(wp_cuda_stream_destroy=lambda ctx, s: calls.append(("destroy", s)),
                                 wp_cuda_stream_unregister=lambda ctx, s: calls.append(("unregister", s)))
    monkeypatch.setattr(wctx, "runtime", types.SimpleNamespace(core=core))
    dev = types.SimpleNamespace(context="ctx")
    wctx.Stream.__del__(types.SimpleNamespace(cuda_stream=11, owner=False, device=dev))  # XLA's, wrapped
    wctx.Stream.__del__(types.SimpleNamespace(cuda_stream=12, owner=True, device=dev))  # Warp's own
    assert calls == [("destroy", 12)]


def test_per_world_leg_fields_in_warp_layout(tiny_cfg):
    """Per-individual leg fields land in MJX-Warp's field layout (geom_aabb (ngeom, 2, 3)) and equal
    the fields of a Warp model compiled for that multiplier."""
    cfg = dataclasses.replace(tiny_cfg, body=dataclasses.replace(tiny_cfg.body, leg_gene=True))
    lf = model.LegFields(cfg)
    mx = backend.put_model(lf.m1, "warp")
    mb, _ = model.batch_model(mx, lf(np.array([1.0, 1.6])))
    ref = backend.put_model(model.build(cfg, 1.6)[0], "warp")
    for f in lf.fields:
        got, want = np.asarray(getattr(mb, f))[1], np.asarray(getattr(ref, f))
        assert got.shape == want.shape, f
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6, err_msg=f)


def test_warp_config_errors(monkeypatch, built):
    with pytest.raises(config.ConfigError, match="sim.impl"):
        config.resolve(overrides={"sim.impl": "warp", "sim.terrain": "rough"})
    with pytest.raises(config.ConfigError, match="sim.impl"):
        config.resolve(overrides={"sim.impl": "cuda"})
    from mujoco.mjx import warp as mjx_warp

    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    with pytest.raises(config.ConfigError, match="warp-lang"):
        backend.put_model(built[0], "warp")


def test_auto_picks_warp_only_on_one_nvidia_gpu_with_flat_ground(monkeypatch):
    flat, rough = (config.resolve(overrides={"sim.terrain": t}) for t in ("flat", "rough"))
    assert flat.sim.impl == "auto" and backend.resolve_impl(flat) == "jax"  # this CPU
    assert backend.concrete(flat).sim.impl == "jax" and backend.concrete(flat).body == flat.body

    class Gpu:
        device_kind, platform = "NVIDIA H100 80GB HBM3", "gpu"

    n_dev = [1]
    monkeypatch.setattr(backend.jax, "default_backend", lambda: "gpu")
    monkeypatch.setattr(backend.jax, "devices", lambda *a: [Gpu()] * n_dev[0])
    monkeypatch.setattr(backend.jax, "device_count", lambda *a: n_dev[0])
    monkeypatch.setattr(backend, "warp_installed", lambda: True)
    assert backend.resolve_impl(flat) == "warp" and backend.resolve_impl(rough) == "jax"
    # body genes: MJX-JAX on a GPU until the GPU check of mapped bodies on Warp passes (backend.MORPH_ON_GPU_WARP)
    morph = config.resolve({"morph": {"thigh": {"lo": 0.8, "hi": 1.2}}})
    assert backend.resolve_impl(morph) == "jax"
    with pytest.raises(config.ConfigError, match=r"'warp' with body genes \(\[morph\]\) on a GPU"):
        backend.require([dataclasses.replace(morph, sim=dataclasses.replace(morph.sim, impl="warp"))])
    backend.require([dataclasses.replace(flat, sim=dataclasses.replace(flat.sim, impl="warp"))])  # no genes: fine
    assert backend.resolve_impl(config.resolve(overrides={"sim.impl": "jax"})) == "jax"
    n_dev[0] = 2
    assert backend.resolve_impl(flat) == "jax"
    n_dev[0] = 1
    monkeypatch.setattr(backend, "warp_installed", lambda: False)
    assert backend.resolve_impl(flat) == "jax"


def test_warp_buffer_overflow_fails_loudly(monkeypatch, warp_cfg, genomes):
    """Room for 1 contact per world while each walker's feet make several: Warp drops contacts, and the
    evaluation refuses to return those outcomes."""
    real = backend.warp_capacity
    monkeypatch.setattr(backend, "warp_capacity", lambda m: (1, real(m)[1]))
    ev = Evaluator([warp_cfg])
    with pytest.raises(rollout.BufferOverflowError, match="overflowed"):
        ev([jnp.asarray(genomes)], [None])


def test_warp_runs_say_they_are_not_bit_deterministic_and_the_mode_reaches_warp_lang():
    """MJX-Warp's atomics make reruns differ in the last digits (measured on the GPU: results/bench); every
    evolve on Warp says so and names the bit-exact choice. sim.warp_deterministic sets warp-lang's mode."""
    assert backend.determinism_note("jax", False) is None
    note = backend.determinism_note("warp", False)
    assert "not bit-deterministic" in note and "sim.impl = 'jax'" in note
    assert "even in warp-lang's deterministic mode" in backend.determinism_note("warp", True)
    try:
        backend.set_warp_determinism(True)
        assert warp.config.deterministic == warp.DeterministicMode.RUN_TO_RUN
    finally:
        backend.set_warp_determinism(False)
    assert warp.config.deterministic == warp.DeterministicMode.NOT_GUARANTEED


# Body genes on MJX-Warp: every gene kind of def, and bt's tuck (the posed fields), as the runs map them.
WARP_BODIES = {
    "def": ({"body": {"morphology": "def"},
             "morph": {**{g: {"lo": 0.7, "hi": 1.4} for g in ("thigh", "shank", "foot", "thigh_width", "shank_width",
                                                            "torso_mass", "hip_mass", "thigh_mass", "shank_mass",
                                                            "foot_mass")},
                       "foot_width": {"lo": 0.7, "hi": 1.2}, "hip_width": {"lo": 0.9, "hi": 1.4}}}, {}),
    "bt": ({"body": {"morphology": "bt"},
            "morph": {"tuck": {"lo": 0.2, "hi": 1.2}, "leg": {"lo": 0.8, "hi": 1.2}, "foot": {"lo": 0.8, "hi": 1.2},
                      "counterweight": {"lo": 0.7, "hi": 1.4}}}, {"morph.symmetric": False}),
}


def mapped_genes(body, n_worlds, impl="warp", overrides=None):
    """``body``'s config at ``n_worlds`` worlds on ``impl`` (with ``overrides``, e.g. ``{"sim.warp_step": ...}``),
    its BodyMap and the worlds' (n_worlds, K) gene values, drawn in the genes' ranges (the draw of every
    mapped-worlds check here and in warp_batch_check.py)."""
    table, over = WARP_BODIES[body]
    cfg = config.resolve(table, {**TINY, "sim.impl": impl, "runs": 1, "ga.population": n_worlds, **over,
                                 **(overrides or {})})
    bm = body_genes.BodyMap(cfg)
    values = np.random.default_rng(5).uniform(bm.layout.lo, bm.layout.hi, (n_worlds, bm.layout.n_genes))
    return cfg, bm, values.astype(np.float32)


def mapped_and_alone(body, n_worlds, impl="warp", n_alone=None, graph=None, overrides=None, record="before"):
    """``n_worlds`` mapped worlds of ``body``'s genes in one program on ``impl`` (the runs' per-world model:
    body_map, model axes, Warp's batched data), and the first ``n_alone`` (default all) of those bodies each
    compiled alone on ``impl`` (its own model, one world), over the lifetime (1 s): qpos (steps + 1, N, nq) and
    (steps + 1, n_alone, nq). ``graph``: a Warp graph mode (backend.GRAPH_MODES; None: MJX's default).
    (scripts/evidence/warp_batch_check.py runs it on a GPU by graph mode; ``overrides`` as in :func:`mapped_genes`,
    ``record`` as in rollout.make_trajectories.)"""
    cfg, bm, values = mapped_genes(body, n_worlds, impl, overrides)
    lay, m0 = bm.layout, bm.m0
    w = strong_reflexes(n_worlds)
    # The genes change every mapped field between the worlds (none trivially the same), but the principal
    # axes of inertia, which scaling a part's size or mass does not turn.
    fields = jax.jit(jax.vmap(bm.fields_of))(jnp.asarray(values))
    same = [f for f in bm.fields if not np.any((v := np.asarray(fields[f]).reshape(n_worlds, -1))[1:] != v[:1], axis=1).all()]
    assert set(same) <= {"body_iquat"}, same
    mx = backend.put_model_of(m0, cfg, graph)  # cfg's solver loop and graph capture (sim.warp_graph) too
    axes = model.batch_axes(mx, bm.fields)
    run = rollout.make_trajectories(cfg, bm.idx, cfg.n_steps, mj_model=m0, model_axes=axes, body_map=bm.apply,
                                    record=record)
    batched = np.asarray(run(mx, backend.make_data(m0), w, jnp.asarray(values))[0])
    alone = []
    for i in range(n_worlds if n_alone is None else n_alone):
        m, idx = body_genes.build(cfg, dict(zip(lay.names, values[i].tolist())))
        one = rollout.make_trajectories(cfg, idx, cfg.n_steps, mj_model=m, record=record)
        alone.append(np.asarray(one(backend.put_model_of(m, cfg, graph), backend.make_data(m), w[i : i + 1])[0])[:, 0])
    return batched, np.stack(alone, 1)


def strong_reflexes(n_worlds):
    """Controller weights of ``n_worlds`` random walkers with strong reflexes: they move, and different bodies
    move differently."""
    g = random_genomes(np.random.default_rng(9), (n_worlds,))
    g[:, ::3] *= 20.0
    return genotype.weights(jnp.asarray(g), genotype.Layout())


@pytest.mark.slow
@pytest.mark.parametrize("body", ["def", "bt"])
def test_the_chunk_step_runs_mapped_bodies_as_the_split_step(body):
    """sim.warp_step = "chunk" with body genes (every def gene kind; bt's tuck, which moves the joint stops, and its
    leg): each world's own sizes, masses, stops and fitness point read in the Warp kernels, its outcomes over 10 steps
    the split step's to float32 rounding."""
    outs = {}
    for step in ("split", "chunk"):
        cfg, bm, values = mapped_genes(body, 8, overrides={"sim.lifetime": 0.05, "sim.chunk_steps": 10,
                                                           "sim.warp_step": step})
        genomes = random_genomes(np.random.default_rng(9), (1, 8))
        genomes[..., ::3] *= 20.0
        bodies = np.zeros((1, 8, 2 * bm.layout.n_genes), np.float32)
        bodies[..., 0::2] = values
        outs[step] = Evaluator([cfg])([jnp.asarray(genomes)], [bodies])[0]
    assert backend.of(cfg).warp_step == "chunk"
    a, b = outs["split"], outs["chunk"]
    assert np.allclose(np.asarray(a.fitness), np.asarray(b.fitness), rtol=0, atol=1e-6)
    assert np.array_equal(np.asarray(a.foot_steps), np.asarray(b.foot_steps))
    assert len(np.unique(np.asarray(a.fitness))) == 8


def _mapped_worlds_against_compiled_alone(body, n_worlds, impl="warp", n_alone=None):
    """:func:`mapped_and_alone` as the tests read it: (K, steps + 1) largest |qpos difference| per step of each
    of the first K (``n_alone``, default all) mapped worlds against its body compiled alone, and the same of each
    against world 0's body compiled alone (what a field shared across worlds would give)."""
    batched, alone = mapped_and_alone(body, n_worlds, impl, n_alone)
    err = np.abs(batched[:, : alone.shape[1]] - alone).max(axis=-1).T
    shared = np.abs(alone - alone[:, :1]).max(axis=-1).T
    return err, shared


# The chaos floor: the float32 rounding of mapped against compiled fields (~6e-8 m at the start) grows in some
# walkers to 1e-3-1e-1 m within 1 s, on MJX-JAX as on MJX-Warp and in the same walkers (seen: 4 of 8 def
# worlds); in the first 0.25 s it stays below 1.2e-5 in every world, where a field shared across worlds moves
# a world by centimetres (its start height alone).
EARLY = 50


@pytest.mark.slow
@pytest.mark.parametrize("body", sorted(WARP_BODIES))
def test_mapped_bodies_on_warp_walk_as_each_body_compiled_alone(body):
    """On Warp's CPU backend (the same kernels as on a GPU; deterministic here): 8 worlds over 1 s, the first 4
    against their bodies compiled alone (each alone is a program of its own, ~9 s to build here; a field shared
    or misindexed across worlds parts worlds 1-3 already)."""
    err, shared = _mapped_worlds_against_compiled_alone(body, 8, n_alone=4)
    assert err[:, : EARLY + 1].max() < 1e-4, err[:, EARLY]
    assert np.mean(err.max(axis=1) < 1e-4) >= 0.25, err.max(axis=1)  # the non-chaotic walkers, the whole second
    assert (shared[1:, : EARLY + 1].max(axis=1) > 1e-2).all()  # world 0's body would part every other world


@pytest.mark.gpu
@pytest.mark.parametrize("body", sorted(WARP_BODIES))
def test_mapped_bodies_on_warp_walk_as_each_body_compiled_alone_on_the_gpu(body):
    """On one GPU (``pytest -m gpu``: scripts/gpu_run.sh gpu-tests): 64 worlds over 1 s. Warp's GPU atomics
    make two runs of one body differ in the last digits, so the floor is looser than on the CPU."""
    err, shared = _mapped_worlds_against_compiled_alone(body, 64)
    early, whole = err[:, : EARLY + 1].max(axis=1), err.max(axis=1)
    print(f"{body}: 64 worlds, largest |qpos difference| to the body compiled alone over 0.25 s: median "
          f"{np.median(early):.1e}, max {early.max():.1e}; over 1 s: median {np.median(whole):.1e}, {np.sum(whole < 1e-4)} "
          f"of 64 below 1e-4; world 0's body against the others over 0.25 s: min {shared[1:, : EARLY + 1].max(axis=1).min():.1e}")
    assert np.mean(early < 1e-4) >= 0.95 and early.max() < 1e-3, early
    assert (shared[1:, : EARLY + 1].max(axis=1) > 1e-2).all()


def test_a_per_world_field_warp_would_share_is_refused(built):
    """A per-world value of a field MuJoCo Warp reads but keeps once for all worlds is refused naming it
    (on MJX-JAX every field may vary per world); the body map's fields pass."""
    m, _ = built
    assert backend.warp_shared(["site_size", "body_mass", "dof_M0", "dof_length"]) == ["dof_length", "site_size"]
    rows = {"site_size": np.zeros((2,) + m.site_size.shape)}
    with pytest.raises(config.ConfigError, match=r"sim.impl: 'warp' keeps site_size once for all worlds"):
        model.batch_model(backend.put_model(m, "warp"), rows)
    model.batch_model(backend.put_model(m, "jax"), rows)
