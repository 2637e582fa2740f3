"""Beyond the paper: Solomon's lateral joints, rough terrain, and evaluating on other ground."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import TINY
from mjx_biped import config, genotype
from mjx_biped.evolution import evaluator, experiment, ga
from mjx_biped.physics import model, native, rollout, terrain
from mjx_biped.physics import controller as ctl

LATERAL_ROUGH = {**TINY, "body.lateral": True, "sim.terrain": "rough", "condition": "tiny-lateral-rough"}


def _jid(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)


@pytest.fixture(scope="module")
def lateral_cfg():
    return config.resolve(overrides=LATERAL_ROUGH)


@pytest.fixture(scope="module")
def lateral_built(lateral_cfg):
    return model.build(lateral_cfg)


@pytest.mark.parametrize("body", ["def", "sq", "bt"])
def test_lateral_joints_axes_limits_and_passive_ankles(body):
    cfg = config.resolve(overrides={"body.morphology": body, "body.lateral": True, "body.ankle_roll_range": 15.0})
    m, idx = model.build(cfg)
    # free root + 6 pitch hinges + roll hip and ankles + each leg's two compliance slides (joint_compliance "ode")
    assert m.nu == 7 and m.nv == 12 + 3 + 2 * len(model.LEG_SLIDES) and idx.lateral and len(idx.passive_qpos) == 2
    roll = _jid(m, "hip_roll")
    assert m.jnt_bodyid[roll] == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    assert np.allclose(m.jnt_axis[roll], [1, 0, 0]) and np.allclose(m.jnt_range[roll], np.deg2rad([-30, 30]))
    assert np.allclose(m.body_pos[m.jnt_bodyid[roll]] + m.jnt_pos[roll], 0.0)  # at the pelvis centre
    actuated = set(m.actuator_trnid[:, 0].tolist())
    assert roll in actuated and idx.jnt_qpos[6] == m.jnt_qposadr[roll]
    for s in "LR":
        a = _jid(m, f"ankle_roll_{s}")
        assert a not in actuated and np.allclose(m.jnt_axis[a], [1, 0, 0])
        assert np.allclose(m.jnt_range[a], np.deg2rad([-15, 15]))
        assert m.jnt_stiffness[a] == 50.0 and m.dof_damping[m.jnt_dofadr[a]] == 1.0
        assert np.allclose(m.jnt_pos[a], m.jnt_pos[_jid(m, f"ankle_{s}")])  # same anchor as the pitch ankle
    # Sign: a positive hip roll leans the torso's top to the right (-y).
    d = mujoco.MjData(m)
    d.qpos[m.jnt_qposadr[roll]] = 0.2
    mujoco.mj_forward(m, d)
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    assert d.xpos[torso][1] < -0.01
    # The passive ankle is a spring: a deflection q gives the torque -k q.
    a = _jid(m, "ankle_roll_L")
    d = mujoco.MjData(m)
    d.qpos[m.jnt_qposadr[a]] = 0.1
    mujoco.mj_forward(m, d)
    assert np.isclose(d.qfrc_spring[m.jnt_dofadr[a]] if hasattr(d, "qfrc_spring") else d.qfrc_passive[m.jnt_dofadr[a]],
                      -50.0 * 0.1)


def test_lateral_body_with_leg_gene_batches_like_compiled_models():
    cfg = config.resolve(overrides={"body.morphology": "sq", "body.leg_gene": True, "body.lateral": True})
    lf = model.LegFields(cfg)
    got = lf(np.array([1.6]))
    ref, _ = model.build(cfg, 1.6)
    for f in lf.fields:
        assert np.allclose(got[f][0], getattr(ref, f), atol=1e-6), f


def test_lateral_genotype_in_the_ga():
    cfg = config.resolve(overrides={**TINY, "body.lateral": True})
    lay = genotype.layout_of(cfg)
    s = ga.init(jax.random.PRNGKey(0), cfg.ga, 2, lay)
    assert s.genomes.shape == (2, 10, 147)
    w = np.asarray(s.genomes).reshape(2, 10, 7, 21)
    assert np.allclose(w[..., lay.sigma], cfg.ga.init_sigma)
    g, _, _ = ga.ask(jax.random.PRNGKey(1), ga.tell(s, s.genomes, s.legs, jnp.arange(20.0).reshape(2, 10), cfg.ga)[0],
                     cfg.ga, lay)
    assert g.shape == (2, 10, 147)
    with pytest.raises(ValueError, match="147 genes"):
        ga.ask(jax.random.PRNGKey(1), s, cfg.ga, genotype.Layout())  # the paper's layout cannot read lateral genomes


def test_terrain_is_deterministic_per_seed_and_differs_across_seeds():
    sim = config.resolve(overrides={"sim.terrain": "rough"}).sim
    g = terrain.grid(sim, 0.607)
    a, b, c = terrain.heights(sim, g, 3), terrain.heights(sim, g, 3), terrain.heights(sim, g, 4)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    assert a.min() >= 0.0 and a.max() <= 1.0 and a.max() > 0.9
    assert np.isclose(g.size[2], 0.05 * 0.607)  # the largest step is terrain_step x the leg length
    x = np.linspace(g.centre[0] - g.size[0], g.centre[0] + g.size[0], g.ncol)
    assert np.all(a.reshape(g.nrow, g.ncol)[:, x <= terrain.FLAT_UNTIL] == 0.0)  # flat start patch
    cfg = config.resolve(overrides={"sim.terrain": "rough", "sim.terrain_seed": 5})
    m0, m1 = model.build(cfg, run=0)[0], model.build(cfg, run=1)[0]
    assert np.array_equal(m0.hfield_data, terrain.heights(cfg.sim, g, 5))
    assert not np.allclose(m0.hfield_data, m1.hfield_data)


def test_terrain_height_is_mujocos_surface(lateral_built):
    """terrain.height against rays cast by MuJoCo onto the compiled height field."""
    m, idx = lateral_built
    d = mujoco.MjData(m)
    d.qpos[2] = 5.0  # lift the walker above the rays' origins
    mujoco.mj_forward(m, d)
    hf = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-1.5, 20.0, 300), rng.uniform(-1.9, 1.9, 300)]
    mine = np.asarray(terrain.height(jnp.asarray(m.hfield_data), idx.grid, jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1])))
    geomid = np.zeros(1, np.int32)
    for (x, y), h in zip(pts, mine):
        dist = mujoco.mj_ray(m, d, np.array([x, y, 1.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        assert geomid[0] == hf and np.isclose(1.0 - dist, h, atol=1e-6)
    assert mine.max() > 0.02 and np.isinf(float(terrain.height(jnp.asarray(m.hfield_data), idx.grid, 50.0, 0.0)))


def test_rough_fall_test_uses_the_local_ground(lateral_built):
    m, idx = lateral_built
    data = jnp.asarray(m.hfield_data)
    x, y = 12.3, 0.4
    ground = float(terrain.height(data, idx.grid, x, y))
    assert ground > 0.002
    half = jnp.array([[0.1, 0.02, 0.02]])
    eye = jnp.eye(3)[None]
    lowest = lambda z: jnp.array([[x + 0.1, y + 0.02, z + 0.02]])  # box whose corner (-,-,-) is at (x, y, z)
    assert bool(rollout.touching_terrain(lowest(ground - 1e-3), eye, half, data, idx.grid)[0])
    assert not bool(rollout.touching(lowest(ground - 1e-3), eye, half)[0])  # above the z = 0 plane
    assert not bool(rollout.touching_terrain(lowest(ground + 0.02), eye, half, data, idx.grid)[0])


@pytest.mark.parametrize("ground, tol_pelvis, tol_joints", [("flat", 1e-4, 1e-3), ("rough", 0.15, 0.35)])
def test_lateral_mjx_matches_native(ground, tol_pelvis, tol_joints):
    """Lateral joints (and the height field): MJX float32 against MuJoCo C float64 over 0.5 s.

    On flat ground they agree to float rounding (measured < 1e-6 m: the boxes touch the floor at
    sphere corner points, one contact each in both engines). On the height field they agree much less
    (measured with the default ODE contact model: pelvis 2 mm after 0.2 s, up to 9 cm and a joint
    0.26 rad after 1 s; with Coulomb box contacts 1 cm): MJX collides a geom with the field's prisms
    through its convex-convex path, MuJoCo C through its own height-field routine, so the contact
    sets differ from the first steps on. The terrain's geometry itself is checked exactly above.
    With ODE's rule at the stops (the default since issue 27: FMax as a plain torque at a stop) the
    two part faster still on the height field (0.38 m after 0.5 s on these genomes), so the rough
    case keeps the servo at the stops that its tolerance was measured with; flat ground is the default.
    """
    cfg = config.resolve(overrides={**LATERAL_ROUGH, "sim.terrain": ground,
                                    **({"controller.at_stop": "servo"} if ground == "rough" else {})})
    m, idx = model.build(cfg)
    ev = evaluator.Evaluator([cfg], per_world_fields=False)
    traj = rollout.make_trajectory(cfg, idx, 100)
    lay = genotype.layout_of(cfg)
    s = ga.init(jax.random.PRNGKey(2), cfg.ga, 1, lay)
    moved = 0.0
    for g in np.asarray(s.genomes[0, :2]):
        g = g.copy()
        g.reshape(7, 21)[ctl.HIP_ROLL, 15] = 0.05  # make sure the roll controller acts
        q_mjx = np.asarray(traj(ev.mx, ev.data0, genotype.weights(jnp.asarray(g), lay))[0])
        nat = native.replay(m, idx, cfg, g, n_steps=100, stop_on_done=False)
        err = np.abs(q_mjx - nat.qpos)
        assert err[:, :3].max() < tol_pelvis and err[:, 7:].max() < tol_joints
        moved = max(moved, np.abs(nat.qpos[:, idx.jnt_qpos[6]]).max(), np.abs(nat.qpos[:, idx.passive_qpos]).max())
    assert moved > 1e-3  # the lateral joints did move


def test_cross_joint_weights_of_fully_connected_controllers():
    from mjx_biped.outputs import analysis

    full = genotype.Layout(inputs="full")
    g = np.zeros((1, 114))
    g.reshape(6, 19)[ctl.SWK, 0] = 0.6  # swing knee reads the upper-body angle (another joint)
    g.reshape(6, 19)[ctl.SWK, 8] = 9.0  # its own angle: not a cross-joint weight
    cw = analysis.cross_weights(g, full)
    assert cw.shape == (1, 6) and np.isclose(cw[0, ctl.SWK], 0.6 / 12) and cw[0, ctl.UB] == 0.0
    assert np.all(analysis.cross_weights(g, genotype.Layout()) == 0.0)  # local controllers read no other joint


@pytest.mark.slow
def test_beyond_conditions_evolve_evaluate_on_other_ground_and_analyze(tmp_path, capsys):
    from mjx_biped.outputs import analysis, robustness
    from mjx_biped import cli

    exp = tmp_path / "exp"
    tiny = [f"--set={k}={v}" for k, v in (("runs", 2), ("ga.population", 10), ("ga.generations", 1),
                                          ("sim.lifetime", 0.5), ("sim.chunk_steps", 50), ("checkpoint_every", 1),
                                          ("ga.reevaluate_elites", "true"))]
    assert cli.main(["evolve", "configs/def-lateral-rough.toml", "--out", str(exp / "def-lateral-rough"), *tiny]) == 0
    experiment.evolve(config.resolve(overrides={**TINY, "ga.generations": 1}), exp / "def", log=lambda s: None)
    cond = exp / "def-lateral-rough"
    winner = np.load(cond / "run_000" / "population.npz")["genomes"]
    assert winner.shape == (10, 147)
    # Fall rates of every run's winner on its own (rough) ground, one batch...
    assert cli.main(["evaluate", str(cond), "--trials", "3", "--noise", "0.05"]) == 0
    summary = json.loads((cond / "fall_rates.json").read_text())
    assert summary["runs"] == 2 and summary["terrain"] == "rough" and len(summary["fall_rate_per_run"]) == 2
    per_run = json.loads((cond / "run_001" / "fall_rate.json").read_text())
    assert per_run["terrain_seeds"] == [10_000, 10_002] and len(per_run["fell_per_trial"]) == 3
    # ... and on flat ground, which it was not evolved on.
    flat = robustness.fall_rate(cond / "run_000", 3, terrain="flat", out=tmp_path / "flat.json", log=lambda s: None)
    assert flat["terrain"] == "flat" and flat["terrain_seeds"] is None
    # A walker sunk into the rough ground falls in every trial.
    m, _ = model.build(config.resolve(overrides=LATERAL_ROUGH))
    sink = np.zeros(m.nq)
    sink[2] = -0.55
    forced = robustness.fall_rate(cond, 3, start_offset=sink, out=tmp_path / "sunk.json", log=lambda s: None)
    assert forced["fall_rate_per_run"] == [1.0, 1.0]
    assert set(json.loads((cond / "run_001" / "fall_rate.json").read_text())["steps_per_trial"]) == {1}
    assert cli.main(["evaluate", str(cond), "--trials", "3", "--terrain-seed", str(2**31 - 3)]) == 2  # seed + trials
    # The analysis reports the extra condition against def.
    res = analysis.analyze(exp)
    assert "def-lateral-rough" in res["conditions"] and "beyond_box.png" in res["figures"]
    report = (exp / "REPORT.md").read_text()
    assert "## Beyond the paper" in report and "| def-lateral-rough | lateral def | rough | local | 2 | 1 |" in report
    assert "| hip_roll |" in report
    stats = json.loads((exp / "stats.json").read_text())
    rec = [r for r in stats if r["comparison"] == "def-lateral-rough vs def (two-tailed)"][0]
    assert rec["n1"] == rec["n2"] == 2 and 0 <= rec["A12"] <= 1
    weights = json.loads((exp / "weights.json").read_text())
    assert len(weights["def-lateral-rough"]) == 7 and len(weights["def"]) == 6
