"""bt's tuck as a body gene: the crouched start pose (its pitches scaled) computed in JAX inside the body map,
against MuJoCo's compile of the same body, the stops and soles it keeps, refusals, and tucked worlds' walks
against each body compiled alone (a file of its own: pytest-xdist keeps a file on one worker, and these are among the slowest)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from conftest import TINY, put_alone, random_genomes
from mjx_biped import config, genotype
from mjx_biped.config import ConfigError
from mjx_biped.physics import body_genes, model, native, rollout
from test_body_genes import R, _matches

# --- bt's tuck: the crouched start pose as a gene (its pitches scaled), computed in JAX inside the map ---------
TUCK = {"tuck": {"lo": 0.0, "hi": 1.3}, "shank": {"lo": 0.8, "hi": 1.25}, "thigh": {"lo": 0.8, "hi": 1.25},
        "hip_width": {"lo": 0.8, "hi": 1.2}}


def _tuck_cfg(**over):
    return config.resolve({"body": {"morphology": "bt"}, "morph": TUCK},
                          {**TINY, "body.welds": "ode", "morph.symmetric": False, **over})


@pytest.fixture(scope="module")
def tucked():
    cfg = _tuck_cfg()
    bm = body_genes.BodyMap(cfg)
    return cfg, bm, jax.jit(jax.vmap(bm.fields_of))


@pytest.mark.slow
def test_tuck_maps_to_mujocos_compile_across_its_range(tucked):
    """Tucks across the range on each side (0 = straight legs, past the table's crouch), with random shank,
    thigh and pelvis genes: every mapped field as MuJoCo compiles that body (poses, frames, joint anchors,
    stops, the start height, and everything derived)."""
    cfg, bm, fields = tucked
    lay, rng = bm.layout, np.random.default_rng(3)
    assert {"body_quat", "body_pos", "jnt_range", "qpos0"} <= set(bm.fields)
    rows = []
    for tl, tr in ((0.0, 0.0), (0.3, 1.3), (1.3, 0.6), (0.9, 0.0)):
        v = rng.uniform(lay.lo, lay.hi)
        v[lay.names.index("tuck_L")], v[lay.names.index("tuck_R")] = tl, tr
        rows.append(v.astype(np.float32))
    got = fields(jnp.asarray(np.stack(rows)))
    m0 = bm.m0
    for i, v in enumerate(rows):
        ref = _matches(cfg, bm, {f: got[f][i] for f in bm.fields}, dict(zip(lay.names, v.tolist())))
        assert not np.allclose(ref.body_quat, m0.body_quat) and not np.isclose(ref.qpos0[2], m0.qpos0[2])


def test_at_tuck_one_the_body_is_the_table_body(tucked):
    """At every gene 1 the compiled body is the table's bit for bit (the same MJCF), and the map gives the
    table's fields: exactly where columns carry them, to float32 rounding where the legs' kinematics are
    computed (the pose's entries)."""
    cfg, bm, fields = tucked
    table = config.resolve({"body": {"morphology": "bt"}}, {**TINY, "body.welds": "ode"})
    ones = dict.fromkeys(bm.layout.names, 1.0)
    assert body_genes.mjcf(cfg, ones) == body_genes.mjcf(table, {})
    got = fields(jnp.ones((1, bm.layout.n_genes), jnp.float32))
    m0 = bm.m0
    assert {"body_pos", "body_quat", "jnt_pos", "site_pos", "qpos0", "jnt_range", "geom_size"} <= set(bm.fields)
    for f in ("body_pos", "body_quat", "jnt_pos", "site_pos", "qpos0", "jnt_range", "geom_size"):
        a, b = np.asarray(got[f][0]), getattr(m0, f).astype(np.float32)
        if f in ("jnt_range", "geom_size"):
            assert np.array_equal(a, b), f
        else:
            ulp = np.finfo(np.float32).eps * np.max(np.abs(b))
            assert np.all(np.abs(a - b) <= 2 * ulp), (f, np.max(np.abs(a - b)) / ulp)


def test_tuck_keeps_the_stops_and_the_stance_sole_where_the_body_has_them():
    cfg = _tuck_cfg()
    m0, _ = body_genes.build(cfg)

    def jr(m, n):
        return np.degrees(m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)])

    def sole(m):  # the right (stance) sole's lowest corner at the start
        return body_genes._lowest_points(m)[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "foot_R")]

    for t in (0.0, 0.5, 1.3):
        m, _ = body_genes.build(cfg, {"tuck_L": t, "tuck_R": t})
        # bt's stops between the segments: hip +-90, knee 0..135, ankle +-70 deg; the table starts right at
        # 45 / 90 / -45 deg, so a tuck t's knee_R range is (0, 135) - 90 t
        assert np.allclose(jr(m, "knee_R"), np.array([0.0, 135.0]) - 90.0 * t)
        assert np.allclose(jr(m, "hip_L"), np.array([-90.0, 90.0]) - 15.0 * t)
        assert np.allclose(jr(m, "ankle_R"), np.array([-70.0, 70.0]) + 45.0 * t)
        assert sole(m) == pytest.approx(sole(m0), abs=1e-9)  # the start height follows the stance leg
    assert body_genes.dimensions(cfg, {"tuck_L": 0.5, "tuck_R": 1.25})["tuck_R"] == 1.25  # winner.json: the factor
    straight, _ = body_genes.build(cfg, {"tuck_L": 0.0, "tuck_R": 0.0})
    assert np.allclose(straight.body_quat[1:], [1, 0, 0, 0])  # no pitch anywhere: straight, vertical legs


def test_a_tuck_past_the_stops_or_into_the_floor_is_refused_naming_the_gene():
    with pytest.raises(ConfigError,
                       match=r"morph.tuck: range \[0.0, 1.5\] starts ankle_L at -75.0 deg .* past its stop at -70.0"):
        body_genes.check_floor(config.resolve({"body": {"morphology": "bt"}, "morph": {"tuck": {"lo": 0.0, "hi": 1.5}}}))
    # a deeper crouch lowers the pelvis, and with it the 20 m sphere, whose bottom starts 0.1 m up
    with pytest.raises(ConfigError, match=r"morph.tuck: range \[0.0, 1.4\] lets geom 'sphere' start .* deeper in the floor"):
        body_genes.check_floor(config.resolve({"body": {"morphology": "bt"}, "morph": {"tuck": {"lo": 0.0, "hi": 1.4}}}))
    with pytest.raises(ConfigError, match=r"morph.shank_L: range \[0.8, 1.25\] lets geom 'foot_L.* at tuck_L = 0, tuck_R = 0"):
        body_genes.check_floor(_tuck_cfg())  # a long left shank on straight legs: the left foot below the right's
    body_genes.check_floor(config.load("configs/bt-morph.toml"))  # tuck [0, 1.3], feet, counterweight, masses
    for body in ("def", "sq"):
        with pytest.raises(ConfigError, match=f"morph.tuck: 'tuck' is a gene of body bt only, not '{body}'"):
            config.resolve({"body": {"morphology": body}, "morph": {"tuck": {"lo": 0.5, "hi": 1.0}}})
    with pytest.raises(ConfigError, match="morph.foot.lo: 0.0 is out of range"):  # only a tuck may reach 0
        config.resolve({"morph": {"foot": {"lo": 0.0, "hi": 1.0}}})


@pytest.mark.slow
def test_tucked_worlds_walk_as_their_bodies_compiled_alone(tucked):
    """Two tucked worlds in one vmapped program (their own stops: rollout.world_step) against MJX and native
    MuJoCo on each body compiled alone (0.3 s)."""
    cfg, bm, _ = tucked
    lay = bm.layout
    rows = [np.array([{"tuck_L": 0.2, "tuck_R": 1.25}.get(n, 1.1) for n in lay.names], np.float32),
            np.array([{"tuck_L": 1.3, "tuck_R": 0.4}.get(n, 0.9) for n in lay.names], np.float32)]
    n = 60
    traj = rollout.make_trajectory(cfg, bm.idx, n)
    mx = mjx.put_model(bm.m0)
    mb = jax.jit(bm.apply)(mx, jnp.asarray(np.stack(rows)))  # one program, not ~800 eager ops
    axes = model.batch_axes(mx, bm.fields)
    w = genotype.weights(jnp.asarray(random_genomes(np.random.default_rng(3), (2,))), genotype.Layout())
    d0 = mjx.make_data(mx)
    batched = jax.jit(jax.vmap(traj, in_axes=(axes, 0, 0)))(mb, jax.vmap(lambda q: d0.replace(qpos=q))(mb.qpos0), w)[0]
    for i, v in enumerate(rows):
        genes = dict(zip(lay.names, v.tolist()))
        ref, idx = body_genes.build(cfg, genes)
        mk = put_alone(ref, mx)
        single = np.asarray(traj(mk, mjx.make_data(mk), w[i])[0])
        assert np.allclose(np.asarray(batched[i]), single, atol=2e-5), genes
        nat = native.replay(ref, idx, cfg, np.asarray(w[i]).reshape(-1), n_steps=n, stop_on_done=False).qpos
        assert np.allclose(nat[: n + 1], single, atol=2e-3), genes


@pytest.mark.slow
def test_tuck_maps_with_the_codes_legs_and_per_joint_compliance():
    """The code's bt legs (ga.preset = "original": the shank off its line not by a rotation, so the joint
    anchors move with the pose; the literal start height) and per-joint compliance rows at the anchors."""
    for over in ({"ga.preset": "original"}, {"body.joint_compliance": "ode_each"}):
        cfg = config.resolve({"body": {"morphology": "bt"},
                              "morph": {"tuck": {"lo": 0.0, "hi": 1.3}, "shank": R, "foot": R}}, {**TINY, **over})
        bm = body_genes.BodyMap(cfg)
        rows = np.array([[1.1, 0.9, 0.2], [0.9, 1.2, 1.3], [1.0, 1.0, 0.0]], np.float32)  # foot, shank, tuck
        got = jax.jit(jax.vmap(bm.fields_of))(jnp.asarray(rows))
        assert "jnt_pos" in bm.fields
        for i, v in enumerate(rows):
            _matches(cfg, bm, {f: got[f][i] for f in bm.fields}, dict(zip(bm.layout.names, v.tolist())))

