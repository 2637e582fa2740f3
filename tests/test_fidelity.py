"""Physics fidelity (issue 19): the ODE contact and joint models, and walkers of the original program.

The reference set (tests/data/fidelity, scripts/evidence/fidelity_reference.sh) holds walkers evolved by the
original program and random ones, with the original's numbers. The full 60 s judgement is
scripts/evidence/fidelity_judge.py (results/fidelity/); here a few of them over 10 s.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import random_genomes
from mjx_biped import config, genotype
from mjx_biped.evolution import evaluator
from mjx_biped.physics import model, native, rollout

DATA = Path(__file__).parent / "data" / "fidelity"
ODE = {"sim.friction_model": "ode_slip", "body.joint_compliance": "ode"}
OLD = {"sim.friction_model": "coulomb", "body.joint_compliance": "rigid", "controller.at_stop": "servo"}

# Issue 27: per-body traces of the original (scripts/evidence/fidelity_trace_data.sh): reference walker 38 on
# the ground and, with the start height 1 m up, in the air (no contacts: joints, welds, motors only).
ODE_GEOM = {"body.start_height": "literal", "body.leg_geometry": "code"}
FAITHFUL = {**ODE, **ODE_GEOM, "body.welds": "ode", "controller.at_stop": "ode", "sim.dampers": "solver",
            "body.joint_compliance": "ode_each"}


def _cfg(body, **over):
    return config.resolve(overrides={"body.morphology": body, **over})


def test_reference_set_holds_the_originals_numbers():
    for body in ("sq", "bt"):
        r = np.load(DATA / f"{body}.npz")
        n = len(r["genomes"])
        assert r["genomes"].shape == (n, 114) and n == 100 and r["evolved"].sum() == 60
        assert r["x"].shape == (n, 60) and r["foot_per_second"].shape == (n, 60)
        # The harness's fitness is the hip block's x at the end (60 s): its last second.
        np.testing.assert_allclose(r["x"][:, -1], r["fitness"], atol=0.05)
        # Steps with a foot down: per second (TRACE mode) and in all (the harness's count) agree.
        np.testing.assert_allclose(r["foot_per_second"].sum(1) / r["steps"], r["foot_share"], atol=2e-3)
        # The GA's own fitness of the evolved walkers is the harness's, bit for bit.
        np.testing.assert_array_equal(r["ga_fitness"][r["evolved"]], r["fitness"][r["evolved"]])
        assert np.median(r["fitness"][r["evolved"]]) > 10 > np.median(r["fitness"][~r["evolved"]])


def _ten_seconds(body, over):
    """Native 10 s episodes of 12 evolved walkers (6 of each GA run): x at 10 s and the foot share."""
    r = np.load(DATA / f"{body}.npz")
    sel = np.r_[0:6, 30:36]
    cfg = _cfg(body, **{"sim.lifetime": 10.0, **over})
    m, idx = model.build(cfg)
    ep, _ = native.evaluate(m, idx, cfg, r["genomes"][sel].astype(np.float32))
    orig_foot = r["foot_per_second"][sel, :10].sum(1) / 2000.0
    return ep.fitness, r["x"][sel, 9], ep.foot_steps / ep.steps, orig_foot


@pytest.mark.parametrize("body", ["sq", "bt"])
def test_evolved_walkers_of_the_original_walk_as_there(body):
    """The faithful models (the paper preset's default) follow the original's evolved walkers over their
    first 10 s: each walker's distance within ~0.5 m, the feet on the floor as often. The old model
    (Coulomb friction, rigid joints) fails this: sq walkers do not get going, bt walkers keep their
    feet up."""
    assert config.resolve().sim.friction_model == ODE["sim.friction_model"]
    x, x_orig, foot, foot_orig = _ten_seconds(body, ODE)
    assert np.median(np.abs(x - x_orig)) < 0.5
    assert abs(np.mean(foot) - np.mean(foot_orig)) < 0.1


@pytest.mark.slow
def test_the_old_model_fails_the_fidelity_check():
    for body in ("sq", "bt"):
        x, x_orig, foot, foot_orig = _ten_seconds(body, OLD)
        assert np.median(np.abs(x - x_orig)) >= 0.5 or abs(np.mean(foot) - np.mean(foot_orig)) >= 0.1


def _flat_stance(cfg, depth=1e-3):
    """The standing walker's state with its stance sole ``depth`` below the floor."""
    m, idx = model.build(cfg)
    d = mujoco.MjData(m)
    d.qpos[2] -= depth
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    return m, idx, d


def _reference_slip(m, d, idx, cfg, qvel_end):
    """ODE's slip rows written out with MuJoCo's own Jacobians: every corner of a colliding box
    (feet, shanks, base) that is below the floor, and the lowest point of a sphere attachment below
    it, gets f = clip(-v_t / slip, +-mu N) in world x and y (N: ODE's normal row)."""
    s = cfg.sim
    out = np.zeros(m.nv)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    points = []
    for name in ("foot_L", "foot_R", "shank_L", "shank_R", "base", "sphere", "counterweight"):
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        if g < 0:
            continue
        R, c, size = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g], m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
            points.append((g, c - [0, 0, size[0]]))
        else:  # the contact point of a corner is its sphere's lowest point
            points += [(g, c + R @ (np.array(k, float) * size) - [0, 0, model.CORNER_RADIUS])
                       for k in np.ndindex(2, 2, 2) for k in [np.array(k) * 2 - 1]]
    for g, p in points:
        if p[2] >= 0:
            continue
        mujoco.mj_jac(m, d, jacp, jacr, p, m.geom_bodyid[g])
        v = jacp @ qvel_end
        normal = max(0.0, (s.ode_erp / s.timestep * -p[2] - v[2]) / s.ode_cfm)
        f = np.zeros(3)
        f[:2] = np.clip(-v[:2] / s.slip, -s.friction * normal, s.friction * normal)
        out += jacp.T @ f
    return out


def test_slip_friction_is_odes_slip_row_at_the_box_plane_points():
    cfg = _cfg("sq", **ODE)
    m, idx, d = _flat_stance(cfg)
    rng = np.random.default_rng(3)
    d.qvel[:] = rng.normal(0, 0.05, m.nv)
    prev = d.qvel - rng.normal(0, 0.02, m.nv)
    fn = jax.jit(partial(rollout.slip_friction, idx=idx, cfg=cfg))
    size = jnp.asarray(m.geom_size[idx.contact_geoms])
    got = np.asarray(fn(rollout.Kinematics.of(d), jnp.asarray(prev, jnp.float32), size))
    # The end-of-step velocity is extrapolated from the last two steps.
    want = _reference_slip(m, d, idx, cfg, 2 * d.qvel - prev)
    assert np.abs(want).max() > 0.1  # the stance foot's four corners are sliding
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    # A corner just touching the floor carries almost no normal force: its friction is capped at mu N.
    m2, idx2, d2 = _flat_stance(cfg, depth=1e-5)
    d2.qvel[0] = 1.0
    got2 = np.asarray(fn(rollout.Kinematics.of(d2), jnp.asarray(d2.qvel, jnp.float32), size))
    np.testing.assert_allclose(got2, _reference_slip(m2, d2, idx2, cfg, d2.qvel), rtol=1e-2, atol=1e-4)
    assert 0 < -got2[0] < 0.9 * 4 * d2.qvel[0] / cfg.sim.slip  # capped below the uncapped 4 v / slip


@pytest.mark.parametrize("friction,creep", [("ode_slip", True), ("ode_slip_implicit", True), ("coulomb", False)])
def test_pushed_standing_walker_creeps_as_odes_slip_law_says(friction, creep):
    """A 10 N push on the standing sq walker (servos holding the joints): ODE's slip rows make the stance
    foot's 4 contact points a damper c = 4 / slip, so the walker (mass M) creeps at
    v(t) = F/c (1 - exp(-c t / M)) towards 0.25 m/s; Coulomb mu = 10 holds the foot."""
    cfg = _cfg("sq", **{"sim.friction_model": friction, "body.joint_compliance": "rigid"})
    m, idx = model.build(cfg)
    d = mujoco.MjData(m)
    d.qpos[2] -= 1e-3
    fn = jax.jit(partial(rollout.slip_friction, idx=idx, cfg=cfg))
    size = jnp.asarray(m.geom_size[idx.contact_geoms])
    prev = d.qvel.copy()
    steps = 100  # 0.5 s, while all four corners of the sole stay down (the walker then starts to roll)
    for _ in range(steps):
        d.xfrc_applied[1, 0] = 10.0
        if friction == "ode_slip":
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            d.qfrc_applied[:] = np.asarray(fn(rollout.Kinematics.of(d), jnp.asarray(prev, jnp.float32), size))
        prev = d.qvel.copy()
        mujoco.mj_step(m, d)
    assert sum(d.contact[i].dist < 0 for i in range(d.ncon)) == 4
    v = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, idx.foot_body[1], v, 0)
    c, mass = 4 / cfg.sim.slip, m.body_subtreemass[1]
    expected = 10.0 / c * (1 - np.exp(-c * steps * cfg.sim.timestep / mass)) if creep else 0.0
    assert abs(v[3] - expected) < (0.015 if creep else 1e-3)


def test_ode_rows_are_odes_soft_constraints():
    """Contact and joint-stop rows get R = CFM/h and a_ref = -v/h - ERP pos/h^2; the friction rows of
    the implicit model R = slip/h; each leg a spring of ERP/(3 h CFM) and a damper of 1/(3 CFM)."""
    cfg = _cfg("sq", **{"sim.friction_model": "ode_slip_implicit", "body.joint_compliance": "ode"})
    s = cfg.sim
    m, idx = model.build(cfg)
    d = mujoco.MjData(m)
    d.qpos[2] -= 1e-3
    mujoco.mj_forward(m, d)
    h = s.timestep
    rows = np.flatnonzero(d.efc_type == mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC)
    assert rows.size == 4 * 3  # the stance foot: 4 points, a normal and two friction rows each
    r = 1.0 / d.efc_D[rows]
    np.testing.assert_allclose(r[0::3], s.ode_cfm / h, rtol=1e-6)
    np.testing.assert_allclose(r[1::3], s.slip / h, rtol=1e-6)
    np.testing.assert_allclose(d.efc_aref[rows[0::3]], -(d.efc_vel[rows[0::3]]) / h - s.ode_erp * d.efc_pos[rows[0::3]] / h ** 2,
                               rtol=1e-6)
    legs = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{j}_{side}") for j in model.LEG_SLIDES for side in "LR"]
    np.testing.assert_allclose(m.jnt_stiffness[legs], s.ode_erp / (h * s.ode_cfm) / 3)
    np.testing.assert_allclose(m.dof_damping[m.jnt_dofadr[legs]], 1 / (3 * s.ode_cfm))
    # Joint stops: the same soft row, from each dof's inverse weight.
    knee = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "knee_R")
    iw = m.dof_invweight0[m.jnt_dofadr[knee]]
    dimp = m.jnt_solimp[knee, 0]
    np.testing.assert_allclose(iw * (1 - dimp) / dimp, s.ode_cfm / h, rtol=1e-9)
    # Every leg multiplier gets its own rows (the inverse weights change with the legs).
    lf = model.LegFields(_cfg("sq", **{"sim.friction_model": "ode_slip_implicit", "body.joint_compliance": "ode",
                                       "body.leg_gene": True}))
    f = lf(np.array([1.0, 2.0]), ("geom_solimp", "body_invweight0"))
    foot = idx.foot_contacts[0][0]  # a corner point of the left foot
    body = m.geom_bodyid[foot]
    for k in range(2):
        dk, iwk = f["geom_solimp"][k][foot, 0], f["body_invweight0"][k][body, 0]
        np.testing.assert_allclose(iwk * (1 - dk) / dk, s.ode_cfm / h, rtol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("friction, extra", [("ode_slip", {}), ("ode_slip_implicit", {}),
                                             ("ode_slip", {k: v for k, v in FAITHFUL.items()
                                                           if k != "sim.friction_model"}),
                                             ("ode_slip", {"body.joint_compliance": "ode_rows"})])
def test_mjx_matches_native_with_the_ode_models(friction, extra):
    """The ODE models in MJX (float32, batched) and native MuJoCo (float64): the sq walker, whose
    sphere and base also take contacts, over 0.5 s of random controllers; also with the faithful set
    (soft welds: the hip blocks' triangle with a tendon, the base on slides; ODE's rule at the stops;
    the dampers in the solve, the armature changing every step; each joint's own compliance); and with
    every hinge's five locked rows as joint equalities in the solve (ode_rows)."""
    cfg = _cfg("sq", **{"sim.friction_model": friction, "body.joint_compliance": "ode", "sim.lifetime": 0.5,
                        **extra})
    ev = evaluator.make_evaluator(cfg)
    m, idx = model.build(cfg)
    traj = rollout.make_trajectory(cfg, idx, cfg.n_steps)
    for g in random_genomes(np.random.default_rng(1), (2,)):
        q_mjx = np.asarray(traj(ev.mx, ev.data0, genotype.weights(jnp.asarray(g), genotype.Layout()))[0])
        nat = native.replay(m, idx, cfg, g, stop_on_done=False)
        err = np.abs(q_mjx - nat.qpos)
        assert err[:, :3].max() < 1e-4
        assert err[:, 7:].max() < 1e-3


def _body_ids(m, names):
    return [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, str(n)) for n in names]


@pytest.mark.parametrize("body, legs, welds", [("sq", "code", "rigid"), ("sq", "code", "ode"), ("sq", "clean", "rigid"),
                                              ("bt", "code", "ode"), ("bt", "clean", "rigid"),
                                              ("def", "code", "ode"), ("def", "clean", "rigid")])
def test_start_pose_is_the_originals_body_by_body(body, legs, welds):
    """With the legs as the code builds them every body starts where the original's does (soft welds or
    not). The table's clean legs miss: sq's and def's left foot by ~7 mm (the code's is level with the
    shank's end, 7.8 mm up the shank, for the whole episode), bt's shanks by 14 mm (further in). def's
    original is scripts/evidence/fidelity_def_program.sh's (the sq program without sphere and base)."""
    t = np.load(DATA / f"trace_{body}.npz")
    cfg = _cfg(body, **{**ODE_GEOM, "body.leg_geometry": legs, "body.welds": welds})
    m, _ = model.build(cfg)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    names = list(t["bodies"])
    err = np.linalg.norm(d.xpos[_body_ids(m, names)] - t["ground_start_pos"], axis=1)
    if legs == "code":
        assert err.max() < 2e-4, dict(zip(names, err.round(5)))
    elif body in ("sq", "def"):
        foot_l = names.index("foot_L")
        assert err[foot_l] > 5e-3 and np.delete(err, [foot_l, foot_l - 2]).max() < 2e-4
    else:
        assert err[[names.index("shank_L"), names.index("shank_R")]].min() > 0.013


# The genomes each trace's reference walker comes from (scripts/evidence/fidelity_trace_data.sh): def's is sq's
# walker 38 on the default body, bt's its own walker 0.
TRACE_GENOMES = {"sq": "sq.npz", "def": "sq.npz", "bt": "bt.npz"}


def _first_step(over, where="air", body="sq"):
    """Angular velocity (bodies, 3) and position (bodies, 3) of every body after the first step of walker 38,
    on the ground or started 1 m up, and the original's."""
    t = np.load(DATA / f"trace_{body}.npz")
    cfg = _cfg(body, **{**over, "sim.lifetime": 0.01})
    m, idx = model.build(cfg)
    g = np.load(DATA / TRACE_GENOMES[body])["genomes"][int(t["genome_index"])].astype(np.float64)
    g = np.where(np.arange(g.size) % 19 == 18, np.where(g <= 0, 0.01, g), g).astype(np.float32)
    ids, out = _body_ids(m, t["bodies"]), []

    def cb(mm, d, step):
        if step == 0:
            mujoco.mj_forward(mm, d)  # velocities of the state after the step
            v = np.zeros((len(ids), 6))
            for k, b in enumerate(ids):
                mujoco.mj_objectVelocity(mm, d, mujoco.mjtObj.mjOBJ_BODY, b, v[k], 0)
            out.append((v[:, :3], d.xpos[ids].copy()))

    q0 = m.qpos0.copy()
    q0[2] += 1.0 if where == "air" else 0.0
    native.replay(m, idx, cfg, g, n_steps=1, stop_on_done=False, frame_callback=cb, qpos0=q0)
    ref = t[f"{where}_bodies"][0]
    return out[0][0], out[0][1], ref[:, 10:], ref[:, :3]


@pytest.mark.parametrize("body, where", [("sq", "air"), ("sq", "ground"), ("def", "air"), ("def", "ground")])
def test_first_step_is_the_originals_body_by_body(body, where):
    """The first step of the original, every body to 2e-3 rad/s and 0.1 mm, in the air and on the ground
    (the stance foot starts 12 mm in the floor; 0.5 mm there), with the faithful set: the hip blocks pitch at 0.87
    rad/s (body.welds), the knees start at their stops (controller.at_stop), the dampers are in the
    solve as in ODE's LCP (sim.dampers) and each joint has its own compliance (the light stance foot
    pops out alone). Dropping any one of them misses the original by far more. def: the same against the
    original's default body (scripts/evidence/fidelity_def_program.sh: the sq program without sphere and base)."""
    names = list(np.load(DATA / f"trace_{body}.npz")["bodies"])
    w, x, w_ref, x_ref = _first_step(FAITHFUL, where, body)
    assert np.abs(w[:, 1] - w_ref[:, 1]).max() < 2e-3, dict(zip(names, (w[:, 1] - w_ref[:, 1]).round(4)))
    assert np.abs(x - x_ref).max() < (1e-4 if where == "air" else 5e-4)
    assert abs(w_ref[names.index("hipblock_L"), 1]) > 0.8
    ablations = {"body.welds": ("rigid", "hipblock_L", 0.5), "controller.at_stop": ("servo", "shank_R", 0.1),
                 "sim.dampers": ("implicit", "shank_L", 0.1)}
    for key, (value, part, miss) in ablations.items():
        w, _, _, _ = _first_step({**FAITHFUL, key: value}, where, body)
        assert abs(w[names.index(part), 1] - w_ref[names.index(part), 1]) > miss, key
    if where == "ground" and body == "sq":
        _, x, _, _ = _first_step({**FAITHFUL, "body.joint_compliance": "ode"}, where)
        assert np.abs(x - x_ref)[names.index("foot_R"), 2] > 1e-3


def test_bt_first_step_is_the_originals_body_by_body():
    """bt's own reference walker (walker 0 of bt.npz, not sq's) on the ground: its first step matches the original's
    every body to 2e-3 rad/s (4e-5 seen) and 0.5 mm (6 um seen) with the faithful set; the hip blocks pitch at
    0.7 rad/s on their soft welds (rigid welds miss them by as much), and the table's clean legs start the
    shanks 14 mm off."""
    names = list(np.load(DATA / "trace_bt.npz")["bodies"])
    w, x, w_ref, x_ref = _first_step(FAITHFUL, "ground", "bt")
    assert np.abs(w[:, 1] - w_ref[:, 1]).max() < 2e-3, dict(zip(names, (w[:, 1] - w_ref[:, 1]).round(4)))
    assert np.abs(x - x_ref).max() < 5e-4
    assert abs(w_ref[names.index("hipblock_L"), 1]) > 0.6 and abs(w_ref[names.index("shank_L"), 1]) > 0.3
    w, _, _, _ = _first_step({**FAITHFUL, "body.welds": "rigid"}, "ground", "bt")
    assert abs(w[names.index("hipblock_L"), 1] - w_ref[names.index("hipblock_L"), 1]) > 0.5
    _, x, _, _ = _first_step({**FAITHFUL, "body.leg_geometry": "clean"}, "ground", "bt")
    assert np.abs(x - x_ref).max() > 1e-2


def test_soft_welds_are_the_hip_blocks_weld_triangle():
    """body.welds = "ode": each hip block's pitch meets its weld to the torso and the blocks' mutual weld,
    ODE rows of k = ERP/(h CFM), b = 1/CFM; after one step of a hip torque tau on a resting, weightless
    walker a block turns at h tau / (I + 3 h b) when the hips push apart and h tau / (I + h b) when
    together (the mutual weld idle). The base hangs on two welds in series (k/2, b/2)."""
    cfg = _cfg("sq", **FAITHFUL)
    s = cfg.sim
    k, b, h = s.ode_erp / (s.timestep * s.ode_cfm), 1 / s.ode_cfm, s.timestep
    m, _ = model.build(cfg)
    jid = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in
           ("weld_pitch_L", "weld_pitch_LR", "hip_L", "hip_R", "base_x", "base_z", "base_pitch")}
    np.testing.assert_allclose(m.jnt_stiffness[[jid["weld_pitch_L"], jid["weld_pitch_LR"]]], k)
    np.testing.assert_allclose(m.tendon_stiffness, [k])
    np.testing.assert_allclose(m.jnt_stiffness[[jid["base_x"], jid["base_z"], jid["base_pitch"]]], k / 2)
    np.testing.assert_allclose(m.dof_damping[m.jnt_dofadr[[jid["base_x"], jid["base_pitch"]]]], b / 2)
    m.opt.gravity[:] = 0
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
    m.actuator_gainprm[:, 0] = 0
    m.actuator_biasprm[:, 2] = 0
    i_y = _pitch_inertia(m, "hipblock_L")
    tau = 500.0
    for sign, damping in ((-1, 3 * b), (1, b)):
        d = mujoco.MjData(m)
        d.qfrc_applied[m.jnt_dofadr[jid["hip_L"]]] = tau
        d.qfrc_applied[m.jnt_dofadr[jid["hip_R"]]] = sign * tau
        mujoco.mj_step(m, d)
        left = d.qvel[m.jnt_dofadr[jid["weld_pitch_L"]]]
        right = left + d.qvel[m.jnt_dofadr[jid["weld_pitch_LR"]]]
        np.testing.assert_allclose([left, right], [-h * tau / (i_y + h * damping), -sign * h * tau / (i_y + h * damping)],
                                   rtol=2e-3)


def _pitch_inertia(m, body):
    """A body's moment of inertia about its frame's y axis (from MuJoCo's principal axes)."""
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, m.body_iquat[b])
    r = r.reshape(3, 3)
    return float((r @ np.diag(m.body_inertia[b]) @ r.T)[1, 1])


def test_ode_3d_welds_add_the_roll_and_yaw_rows_with_odes_row_law():
    """body.welds = "ode_3d": each hip block also rolls and yaws against its parent (block R against the
    torso through a tendon per axis), each row ODE's spring-damper (k = ERP/(h CFM), b = 1/CFM), and the
    first step still matches the original's in pitch (the sagittal rows are the same)."""
    cfg = _cfg("sq", **{**FAITHFUL, "body.welds": "ode_3d"})
    m, _ = model.build(cfg)
    k, b = cfg.sim.ode_erp / (cfg.sim.timestep * cfg.sim.ode_cfm), 1.0 / cfg.sim.ode_cfm
    for axis, name in ((0, "weld_roll"), (2, "weld_yaw"), (1, "weld_pitch")):
        for part in ("_L", "_LR"):
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name + part)
            assert j >= 0 and m.jnt_axis[j][axis] == 1.0
            assert np.isclose(m.jnt_stiffness[j], k) and np.isclose(m.dof_damping[m.jnt_dofadr[j]], b)
        t = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, name + "_R")
        assert t >= 0 and np.isclose(m.tendon_stiffness[t], k)
    m2, _ = model.build(_cfg("sq", **FAITHFUL))
    assert m.nv == m2.nv + 4
    names = list(np.load(DATA / "trace_sq.npz")["bodies"])
    w, _, w_ref, _ = _first_step({**FAITHFUL, "body.welds": "ode_3d"}, "air")
    assert np.abs(w[:, 1] - w_ref[:, 1]).max() < 2e-3, dict(zip(names, (w[:, 1] - w_ref[:, 1]).round(4)))


def test_ode_rows_hold_each_hinge_by_its_five_soft_rows():
    """body.joint_compliance = "ode_rows": each leg hinge's five locked rows (slides along x, y, z and turns
    about x and z, across its own axis) are joints held at 0 by joint equalities whose solver rows are
    ODE's (R = CFM/h, as the stops'). The original's def walkers rest on those rows (its program with them
    stiff keeps 42 % of them: results/fidelity/ode-variants.md); in the faithful set they bring def's first
    step closer to the original's, in the air and on the ground."""
    rows = {**FAITHFUL, "body.joint_compliance": "ode_rows"}
    cfg = _cfg("def", **rows)
    m, _ = model.build(cfg)
    names = model.compliance_joints(cfg.body)
    assert m.neq == len(names) == 30
    assert list(m.eq_obj1id) == [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
    assert (m.eq_type == mujoco.mjtEq.mjEQ_JOINT).all() and (m.eq_obj2id == -1).all()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    eq = d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert eq.sum() == 30
    np.testing.assert_allclose(d.efc_R[eq], cfg.sim.ode_cfm / cfg.sim.timestep, rtol=1e-6)
    for where in ("air", "ground"):
        w, _, w_ref, _ = _first_step(rows, where, "def")
        w0, _, _, _ = _first_step(FAITHFUL, where, "def")
        err, err0 = np.abs(w - w_ref).max(), np.abs(w0 - w_ref).max()
        assert err < 0.008 and err < 0.6 * err0, (where, err, err0)
