"""Body genes ([morph]): the config table, the JAX map against MuJoCo's own compile of each body, the
trajectories of mapped worlds against bodies compiled alone, no recompile as bodies change, the GA."""

from __future__ import annotations

import json
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from conftest import TINY, put_alone, random_genomes
from mjx_biped import config, genotype
from mjx_biped.config import ConfigError
from mjx_biped.evolution import evaluator, experiment, ga
from mjx_biped.physics import body_genes, model, native, rollout, setconst
from mjx_biped.physics import morphology as morph

R = {"lo": 0.6, "hi": 1.6}
# Every gene kind, spread over the three bodies (leg and thigh/shank cannot share a body: both scale
# the thigh); sq's genes one per side.
GENES = {
    "def": {**{g: R for g in ("thigh", "shank", "foot", "thigh_width", "shank_width", "torso_mass", "hip_mass",
                              "thigh_mass", "shank_mass", "foot_mass")},
            "foot_width": {"lo": 0.6, "hi": 1.2}, "hip_width": {"lo": 0.9, "hi": 1.6}},  # feet apart (check_parts)
    "sq": {**{g: R for g in ("thigh", "foot", "shank_mass")}, "sphere_radius": {"lo": 0.9, "hi": 1.0},
           "base_size": R, "base_mass": R},
    "bt": {g: R for g in ("leg", "foot", "counterweight", "foot_width")},
}
INVERSE = ("actuator_acc0", "body_invweight0", "dof_invweight0", "tendon_invweight0", "geom_solimp", "geom_solref",
           "jnt_solimp", "jnt_solref", "eq_solimp", "eq_solref")
EXTRA = {"def": {}, "sq": {"morph.symmetric": False}, "bt": {"body.welds": "ode"}}  # bt: a tendon, welds' rows


def _cfg(body, **over):
    return config.resolve({"body": {"morphology": body}, "morph": GENES[body]},
                          {**TINY, **EXTRA[body], **over})


def _genes(bm, rng):
    lay = bm.layout
    v = rng.uniform(lay.lo, lay.hi).astype(np.float32)
    return v, dict(zip(lay.names, v.tolist()))


@pytest.mark.fast
@pytest.mark.parametrize("table,msg", [
    ({"thgh": R}, "morph.thgh: 'thgh' is not a body gene of 'def'"),
    ({"thigh": {"lo": 2.0, "hi": 1.0}}, r"morph.thigh: range \[2.0, 1.0\] is empty or inverted"),
    ({"thigh": {"lo": 1.0, "hi": 1.0}}, "empty or inverted"),
    ({"foot": {"lo": 0.0, "hi": 1.0}}, r"morph.foot.lo: 0.0 is out of range \(0, 10.0\] .*vanishes"),
    ({"thigh": {"lo": 1.0, "hi": 2.0, "start": 3.0}}, r"morph.thigh.start: 3.0 is out of range \[1.0, 2.0\]"),
    ({"thigh": {"hi": 2.0}}, "morph.thigh.lo: missing"),
    ({"thigh": {"lo": 1.0, "hi": 2.0, "step": 1}}, "morph.thigh.step: unknown"),
    ({"leg": R, "shank": R}, "morph.shank: scales shank_L, as morph.leg does"),
    ({"sphere_radius": R}, "morph.sphere_radius: 'sphere_radius' is a gene of body sq only"),
    ({"symetric": True}, "morph.symetric: unknown config key"),
    ({"thigh": {}}, r"morph.thigh: an empty table; a body gene needs its range lo, hi"),
    ({"symmetric": False, "thigh": R, "thigh_L": R}, "morph.thigh, morph.thigh_L: both set gene thigh_L"),
    ({"symmetric": False, "thigh_R": R, "thigh": R}, "morph.thigh_R, morph.thigh: both set gene thigh_R"),
])
def test_a_bad_morph_table_is_refused_naming_the_field(table, msg):
    with pytest.raises(ConfigError, match=msg):
        config.resolve({"morph": table})


@pytest.mark.parametrize("over,msg", [
    ({"body.leg_gene": True}, "body.leg_gene: true together with"),
    ({"body.inertia": "box", "morph.inertia": "table"}, "morph.inertia: 'table' with body.inertia = 'box'"),
])
def test_morph_genes_refuse_what_they_cannot_run_with(over, msg):
    with pytest.raises(ConfigError, match=msg):
        config.resolve({"morph": {"leg": R}}, over)


@pytest.mark.fast
def test_config_round_trips_and_sides_split():
    cfg = config.resolve({"morph": {"symmetric": False, "thigh": R, "torso_mass": {"lo": 0.5, "hi": 2, "start": 1.5}}})
    assert cfg.morph.names == ("thigh_L", "thigh_R", "torso_mass")
    assert config.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert config.resolve(overrides={"morph.thigh.lo": 0.5, "morph.thigh.hi": 1.5}).morph.genes[0].hi == 1.5
    lay = genotype.body_layout_of(cfg)
    assert (lay.size, lay.start, lay.lo) == (6, (1.0, 1.0, 1.5), (0.6, 0.6, 0.5))


def test_a_range_that_sinks_the_body_into_the_floor_is_refused():
    # sq's base hangs flush with the sphere's bottom: a larger sphere lowers the base through the floor.
    bad = config.resolve({"body": {"morphology": "sq"}, "morph": {"sphere_radius": {"lo": 0.9, "hi": 1.6}}})
    with pytest.raises(ConfigError, match=r"morph.sphere_radius: range \[0.9, 1.6\] lets geom 'base.*deeper in the floor"):
        body_genes.check_floor(bad)
    body_genes.check_floor(config.resolve({"body": {"morphology": "sq"}, "morph": {"sphere_radius": {"lo": 0.9, "hi": 1.0}}}))
    body_genes.check_floor(_cfg("def"))  # flush starts: shorter or longer legs keep the sole on the floor


@pytest.mark.parametrize("body", ["def", "sq", "bt"])
def test_the_table_body_is_the_papers(body):
    cfg = config.resolve({"body": {"morphology": body}})
    m = model.morphology_of(cfg)
    assert morph.with_genes(m, {}) is m
    assert body_genes.mjcf(cfg, {}) == model.mjcf(m, cfg.body, cfg.sim, 1.0 / cfg.controller.motor_cfm)


@pytest.fixture(scope="module", params=["def", "sq", "bt"])
def mapped(request):
    cfg = _cfg(request.param)
    bm = body_genes.BodyMap(cfg)
    return cfg, bm, jax.jit(jax.vmap(bm.fields_of))


def _full(inertia, iquat):
    return np.asarray(setconst.full_tensor(jnp.asarray(inertia, jnp.float32), jnp.asarray(iquat, jnp.float32)))


def _matches(cfg, bm, got, genes):
    """Every mapped field ``got`` of one world against MuJoCo's own compile of the same body; returns that."""
    ref, _ = body_genes.build(cfg, genes)
    for f in bm.fields:
        a, b = np.asarray(got[f]), getattr(ref, f)
        if f in ("body_inertia", "body_iquat"):  # any principal frame of the same tensor
            a, b = _full(got["body_inertia"], got["body_iquat"]), _full(ref.body_inertia, ref.body_iquat)
        scale = np.max(np.abs(b), axis=tuple(range(1, b.ndim)), keepdims=True) if b.ndim > 1 else np.max(np.abs(b))
        # float32 against MuJoCo's float64: a few ulp of each field's scale, or of M^-1's where a field
        # comes from the inverse mass matrix (bt's 20 m sphere of 10 mg makes M ill-conditioned: 6e-5 seen)
        tol = 1e-4 if f in INVERSE else 2e-6
        assert np.all(np.abs(a - b) <= tol * np.maximum(scale, 1e-9) + 1e-9), (cfg.body.morphology, f, genes)
    return ref


def test_map_equals_mujocos_compile_of_each_body(mapped):
    """Every mapped field of random bodies (every gene kind) against MuJoCo's own compile of that body's
    MJCF and model.finish: masses, inertia, collision bounds, inverse weights, row impedances, geometry."""
    cfg, bm, fields = mapped
    rng = np.random.default_rng(7)
    draws = [_genes(bm, rng) for _ in range(3)]
    got = fields(jnp.asarray(np.stack([v for v, _ in draws])))
    assert {"body_mass", "geom_size", "geom_rbound", "geom_aabb", "body_invweight0", "dof_invweight0",
            "qpos0"} <= set(bm.fields)
    for i, (_, genes) in enumerate(draws):
        ref = _matches(cfg, bm, {f: got[f][i] for f in bm.fields}, genes)
        assert not np.allclose(ref.body_mass, bm.m0.body_mass) or not np.allclose(ref.geom_size, bm.m0.geom_size)


@pytest.mark.slow
def test_a_mapped_world_walks_as_its_body_compiled_alone(mapped):
    """Two worlds of different bodies in one vmapped program against MJX and native MuJoCo on each body
    compiled alone from its exported MJCF (0.5 s, the same controller)."""
    cfg, bm, _ = mapped
    rng = np.random.default_rng(11)
    draws = [_genes(bm, rng) for _ in range(2)]
    n = 100
    traj = rollout.make_trajectory(cfg, bm.idx, n)
    mx = mjx.put_model(bm.m0)
    mb = jax.jit(bm.apply)(mx, jnp.asarray(np.stack([v for v, _ in draws])))  # one program, not ~800 eager ops
    axes = model.batch_axes(mx, bm.fields)
    w = genotype.weights(jnp.asarray(random_genomes(np.random.default_rng(3), (2,))), genotype.Layout())
    d0 = mjx.make_data(mx)
    batched = jax.jit(jax.vmap(traj, in_axes=(axes, 0, 0)))(mb, jax.vmap(lambda q: d0.replace(qpos=q))(mb.qpos0), w)[0]
    for i, (_, genes) in enumerate(draws):
        ref, idx = body_genes.build(cfg, genes)
        mk = put_alone(ref, mx)
        single = np.asarray(traj(mk, mjx.make_data(mk), w[i])[0])
        assert np.allclose(np.asarray(batched[i]), single, atol=2e-5), (cfg.body.morphology, genes)
        nat = native.replay(ref, idx, cfg, np.asarray(w[i]).reshape(-1), n_steps=n, stop_on_done=False).qpos
        assert np.allclose(nat[: n + 1], single, atol=2e-3), (cfg.body.morphology, genes)
        assert not np.allclose(single[-1], np.asarray(batched[1 - i][-1]), atol=1e-4)  # the bodies differ


@pytest.mark.slow
def test_bodies_change_between_generations_without_a_recompile():
    cfg = _cfg("def")
    ev = evaluator.make_evaluator(cfg)
    lay = genotype.body_layout_of(cfg)
    rng = np.random.default_rng(5)
    g = random_genomes(rng, (cfg.runs, cfg.ga.population))

    def bodies():
        v = rng.uniform(lay.lo, lay.hi, (cfg.runs, cfg.ga.population, lay.n_genes))
        return np.stack([v, np.full_like(v, 0.1)], -1).reshape(cfg.runs, cfg.ga.population, lay.size).astype(np.float32)

    first = ev([g], [bodies()])[0].fitness
    from mjx_biped import runtime

    with runtime.compile_events() as xla:
        second = ev([g], [bodies()])[0].fitness
        third = ev([g], [bodies()])[0].fitness
    assert xla.requests == 0, xla.summary()
    assert not np.array_equal(first, second) and not np.array_equal(second, third)


def test_body_genes_mutate_cross_and_stay_in_range():
    cfg = config.resolve({"morph": {"thigh": {"lo": 0.9, "hi": 1.1}, "foot_mass": {"lo": 0.5, "hi": 2.0, "start": 1.5}}},
                         {**TINY, "ga.population": 40, "ga.init_sigma": 3.0})
    lay, key = genotype.body_layout_of(cfg), jax.random.PRNGKey(0)
    assert lay.names == ("foot_mass", "thigh")  # in name order
    s = ga.init(key, cfg.ga, 2, genotype.Layout(), body=lay)
    assert np.all(np.asarray(lay.values(s.legs)) == np.array([1.5, 1.0], np.float32))  # init = "start"
    s, _ = ga.tell(s, s.genomes, s.legs, jnp.arange(80.0).reshape(2, 40), cfg.ga)
    g, b, repaired = ga.ask(jax.random.PRNGKey(1), s, cfg.ga, genotype.Layout(), lay)
    v = np.asarray(lay.values(b))
    assert np.all((v >= np.float32(lay.lo)) & (v <= np.float32(lay.hi)))
    assert int(np.sum(repaired)) > 0 and np.any(v[..., 1] == np.float32(1.1))  # sigma 3 on +-0.1: clipped, counted
    assert len(np.unique(v[..., 0])) > 10  # every gene its own draw
    frozen = genotype.BodyLayout(**{**vars(lay), "frozen": True})
    _, bf, _ = ga.ask(jax.random.PRNGKey(1), s, cfg.ga, genotype.Layout(), frozen)
    assert np.all(np.asarray(frozen.values(bf)) == np.array([1.5, 1.0], np.float32))  # the body-frozen control
    # The paper's leg genotype is the K = 1 layout: the same draws as before body genes existed.
    paper = ga.init(key, cfg.ga, 2, genotype.Layout())
    leg = np.asarray(paper.legs[..., 0], np.float64)
    assert paper.legs.shape == (2, 40, 2) and np.allclose(leg * 10, np.round(leg * 10), atol=1e-5)
    assert leg.min() >= 1.0 and leg.max() <= 2.0 and len(np.unique(leg)) > 5  # U{1.0, 1.1, ..., 2.0}


def test_body_genes_initial_rate_sets_how_far_bodies_move():
    """morph.init_sigma sets generation 0's body rates (not the controllers'), and with them how far a mutation
    moves a body (three times the rate: three times the step, from the same draws); refused with evosax."""
    base = {"morph": {"thigh": {"lo": 0.5, "hi": 1.5}, "foot": {"lo": 0.5, "hi": 1.5}}}
    over = {**TINY, "ga.population": 40, "ga.p_mutation_only": 1.0, "ga.p_crossover_only": 0.0}
    lay = genotype.body_layout_of(config.resolve(base, over))
    key, L = jax.random.PRNGKey(3), genotype.Layout()

    def moved(**m):
        cfg = config.resolve(base, {**over, **{f"morph.{k}": v for k, v in m.items()}})
        s = ga.init(key, cfg.ga, 2, L, body=genotype.body_layout_of(cfg))
        s, _ = ga.tell(s, s.genomes, s.legs, jnp.arange(80.0).reshape(2, 40), cfg.ga)
        _, b, _ = ga.ask(jax.random.PRNGKey(4), s, cfg.ga, L, genotype.body_layout_of(cfg))
        return s, np.asarray(b)

    s0, _ = moved(init_sigma=0.0)
    s1, b1 = moved(init_sigma=0.1)
    s3, b3 = moved(init_sigma=0.3)
    assert np.all(np.asarray(lay.sigmas(s3.legs)) == np.float32(0.3))
    assert np.array_equal(s0.genomes, s3.genomes)  # the controllers' rates untouched
    # 0 (runs saved before the setting): each rate drawn as the controllers' are (ga.init_sigma 0.1, fixed)
    assert np.all(np.asarray(lay.sigmas(s0.legs)) == np.float32(0.1)) and np.array_equal(s0.legs, s1.legs)
    dv1, dv3 = (np.abs(lay.values(b) - 1.0) for b in (b1, b3))  # init = "start": every body at 1.0
    assert np.allclose(dv3, 3 * dv1, rtol=1e-4, atol=1e-6) and dv1.max() > 0.002
    assert np.allclose(lay.sigmas(b3), 3 * lay.sigmas(b1), rtol=1e-5)  # a rate mutates relative to itself
    assert config.resolve(base, over).morph.init_sigma == 3.0  # the default (results/cpu/morph-diversity)
    legacy = config.resolve(base, over).to_dict()
    del legacy["morph"]["init_sigma"]
    assert config.from_dict(legacy).morph.init_sigma == 0.0  # a run saved before keeps its draws
    with pytest.raises(ConfigError, match=r"morph.init_sigma: 0.3 applies to the paper GA only"):
        config.resolve(base, {**over, "morph.init_sigma": 0.3, "ga.strategy": "CMA_ES"})
    assert config.resolve(base, {**over, "ga.strategy": "CMA_ES"}).morph.init_sigma == 3.0  # unused there
    with pytest.raises(ConfigError, match=r"morph.init_sigma: -1.0 is out of range"):
        config.resolve(base, {**over, "morph.init_sigma": -1.0})


@pytest.mark.slow
def test_morph_evolution_writes_named_bodies_and_resumes_bit_identically(tmp_path):
    cfg = _cfg("def", **{"ga.generations": 2, "morph.init": "uniform"})
    full = experiment.evolve(cfg, tmp_path / "full", log=lambda s: None)
    experiment.evolve(cfg, tmp_path / "part", log=lambda s: None, stop_after=0)
    part = experiment.evolve(cfg, tmp_path / "part", resume=True, log=lambda s: None)
    assert jax.tree.all(jax.tree.map(lambda a, b: np.array_equal(np.asarray(a), np.asarray(b)), full, part))
    w = json.loads((tmp_path / "full" / "run_000" / "winner.json").read_text())
    assert list(w["body_genes"]) == list(cfg.morph.names)
    assert w["body_dimensions"]["thigh_L"] == pytest.approx(morph.DEFAULT.thigh * w["body_genes"]["thigh"])
    assert len(w["body"]) == 2 * len(cfg.morph.names)
    # export-body: the winner's body as MJCF, which compiles (model.finish) to the body the map gives it
    from mjx_biped import cli

    run = tmp_path / "full" / "run_000"
    assert cli.main(["export-body", str(run)]) == 0
    m = model.finish(mujoco.MjModel.from_xml_path(str(run / "body.xml")), cfg)[0]
    ref = body_genes.build(cfg, w["body_genes"])[0]
    assert np.allclose(m.body_mass, ref.body_mass) and np.allclose(m.geom_size, ref.geom_size)
    assert not np.allclose(m.geom_size, body_genes.build(cfg)[0].geom_size)  # not the table body
    if _gl_available():  # render DIR: the best winners' bodies side by side
        assert cli.main(["render", str(tmp_path / "full"), "--top", "2", "--seconds", "0.1"]) == 0
        import imageio.v3 as iio

        from mjx_biped.outputs import render

        img = iio.imread(tmp_path / "full" / "bodies.png")
        assert img.shape == (render.LABEL_HEIGHT + 2 * 352, 2 * 360, 3)
        bands = img[:render.LABEL_HEIGHT, :360], img[:render.LABEL_HEIGHT, 360:]
        assert all((b < 128).any() for b in bands)  # each column is labelled (dark text on white)
        assert not np.array_equal(*bands)            # with its own run, fitness and genes


def test_a_bodies_label_names_rank_run_fitness_and_genes_within_its_band():
    from mjx_biped.outputs import render

    short = render._label_band(["#1  run 3  12.34 m", ""], 360)
    long = render._label_band(["#1  run 3  12.34 m", ", ".join(f"gene_{k} 1.00" for k in range(12))], 360)
    assert short.shape == long.shape == (render.LABEL_HEIGHT, 360, 3)
    ink = lambda b, rows: int((b[rows] < 128).sum())  # noqa: E731
    assert ink(short, slice(0, 14)) > 50 and ink(short, slice(14, None)) == 0   # one line: the rank, run, fitness
    assert ink(long, slice(14, 26)) > 50 and ink(long, slice(26, 38)) > 50     # the genes wrapped to two more


def _gl_available() -> bool:
    try:
        r = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 32, 32)
        r.close()
        return True
    except Exception:  # no GL back-end on this machine
        return False


def test_a_sweep_over_gene_ranges_is_one_compiled_program():
    from mjx_biped.studies import sweep

    p = sweep.plan("configs/def-morph.toml", ["morph.thigh.hi=1.2,1.5", "morph.frozen=true,false"], {"runs": 2})
    assert p.batches == ((0, 1, 2, 3),)  # ranges, frozen: the GA's; one body map serves every point
    assert {pt.cfg.morph.genes[-2].hi for pt in p.points} == {1.2, 1.5}  # thigh, in name order
    two = sweep.plan("configs/def-morph.toml", ["morph.inertia=scaled,table"], {"runs": 2})
    assert len(two.batches) == 2  # the inertia law changes the bodies: its own program


@pytest.mark.parametrize("over", [{}, {"sim.terrain": "rough"}])
def test_a_refused_morph_run_leaves_out_as_it_was(tmp_path, over):
    """A body-gene table refused by the host's checks (a foot 5 mm wide), on flat or rough ground: --out as it was."""
    msg = "morph.foot_width"
    cfg = config.resolve({"morph": {"foot_width": {"lo": 0.05, "hi": 1.0}}}, {**TINY, **over})
    fresh, empty = tmp_path / "fresh", tmp_path / "empty"
    empty.mkdir()
    for out in (fresh, empty):
        with pytest.raises(ConfigError, match=msg):
            experiment.evolve(cfg, out)
    assert not fresh.exists() and list(empty.iterdir()) == []


@pytest.mark.slow
def test_the_map_compiles_without_lapack():
    """The motors' inverse weights invert each world's mass matrix: with the project's own inverse
    (setconst.spd_inverse), not LAPACK's batched getrf, which can deadlock a 2-core CPU (cpu_linalg)."""
    bm = body_genes.BodyMap(_cfg("bt"))  # soft welds: the motors' inverse weights come from the mass matrix
    genes = jnp.ones((4, bm.layout.n_genes), jnp.float32)
    text = jax.jit(jax.vmap(bm.fields_of)).lower(genes).compile().as_text()
    calls = set(re.findall(r'custom_call_target="([^"]+)"', text))
    assert not [t for t in calls if "lapack" in t], calls


def _bent_build(monkeypatch, bend):
    """body_genes.build, with ``bend(model, value)`` applied to every compile of a gene at a value other than 2."""
    real = body_genes.build

    def build(cfg, genes=None, run=0):
        m, idx = real(cfg, genes, run)
        if genes and all(v != 2.0 for v in genes.values()):
            bend(m, next(iter(genes.values())))
        return m, idx

    monkeypatch.setattr(body_genes, "build", build)


@pytest.mark.parametrize("bend,msg", [
    (lambda m, v: m.geom_size.__setitem__((1, 0), m.geom_size[1, 0] * v), r"morph.thigh: geom_size\[1, 0\] is not affine"),
    (lambda m, v: m.geom_type.__setitem__(1, (m.geom_type[1] + 1) % 3 + 2),
     "morph.thigh: the model's geom_type .*changes with the gene"),
])
def test_the_map_refuses_a_gene_that_is_not_affine(monkeypatch, bend, msg):
    cfg = config.resolve({"morph": {"thigh": R}})
    body_genes.BodyMap(cfg)  # the real compiles: affine
    _bent_build(monkeypatch, bend)
    with pytest.raises(ConfigError, match=msg):
        body_genes.BodyMap(cfg)
    with pytest.raises(ConfigError, match=msg):
        evaluator.preflight([cfg], 4)


@pytest.mark.parametrize("module", ["mjx_biped.physics.body_genes", "mjx_biped.genotype", "mjx_biped.config",
                                    "mjx_biped.physics.setconst", "mjx_biped.physics.morphology",
                                    "mjx_biped.evolution.evaluator", "mjx_biped.outputs.score"])
def test_the_body_gene_docstrings_name_what_exists(module):
    """Every :func: / :meth: / :class: / :data: / :mod: a docstring names resolves: in the module, as a
    member of one of its classes, or as a dotted path."""
    import importlib
    import inspect

    mod = importlib.import_module(module)
    members = {n for _, c in inspect.getmembers(mod, inspect.isclass) if c.__module__ == module
               for n in (*vars(c), *getattr(c, "__dataclass_fields__", {}))}

    def exists(target):
        path = target.lstrip("~").split(".")
        for base, rest in ((mod, path), *((importlib.import_module(".".join(path[:i])), path[i:])
                                           for i in range(len(path), 0, -1) if _importable(".".join(path[:i])))):
            try:
                for p in rest:
                    base = getattr(base, p)
                return True
            except AttributeError:
                pass
        return len(path) == 1 and path[0] in members

    refs = set(re.findall(r":(?:func|meth|class|data|attr|mod):`([^`]+)`", inspect.getsource(mod)))
    assert refs and not sorted(r for r in refs if not exists(r))


def _importable(name):
    import importlib

    try:
        importlib.import_module(name)
        return True
    except ImportError:
        return False


@pytest.mark.parametrize("body,table,msg", [
    ("def", {"hip_width": {"lo": 0.01, "hi": 0.02, "start": 0.02}},
     r"morph.hip_width: range \[0.01, 0.02\] lets the legs overlap: geoms 'foot_L' and 'foot_R' intersect"),
    ("def", {"foot_width": {"lo": 0.6, "hi": 1.6}}, r"morph.foot_width: range \[0.6, 1.6\] lets the legs overlap"),
    ("def", {"foot_width": {"lo": 0.01, "hi": 1.0}},
     r"morph.foot_width: range \[0.01, 1.0\] makes geom 'foot_L' 0.0010 m in width across .*limit 0.01 m"),
    ("def", {"thigh_width": {"lo": 0.2, "hi": 1.0}}, r"morph.thigh_width: .*'thigh_L' 0.0080 m in width"),
    ("def", {"foot": {"lo": 0.05, "hi": 1.0}}, r"morph.foot: .*'foot_L' 0.0100 m in length .*limit 0.02 m"),
    ("sq", {"sphere_radius": {"lo": 0.02, "hi": 1.0}}, r"morph.sphere_radius: .*'sphere' 0.0080 m in radius"),
])
def test_a_range_that_makes_a_degenerate_body_is_refused(body, table, msg, tmp_path):
    cfg = config.resolve({"body": {"morphology": body}, "morph": table}, TINY)
    with pytest.raises(ConfigError, match=msg):
        body_genes.check_parts(cfg)
    with pytest.raises(ConfigError, match=msg):  # before anything is written
        experiment.evolve(cfg, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_the_limits_of_parts_pass_the_shipped_configs_and_the_table_body():
    for path in ("configs/def-morph.toml", "configs/def-leg.toml"):
        body_genes.check_parts(config.load(path))
    body_genes.check_parts(_cfg("def"))  # thin and wide, long and short: apart and above the limits
    assert (body_genes.MIN_WIDTH, body_genes.MIN_LENGTH) == (0.01, 0.02)
