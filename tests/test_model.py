"""Body construction and joint/angle sign conventions against the original ODE code."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjx_biped.physics import controller as ctl
from mjx_biped.physics import model, morphology, rollout

pytestmark = pytest.mark.fast  # make test-fast: this module's tests are all quick


def _pitch_y(q):
    """Rotation angle about +y of a quaternion that only rotates about y."""
    return 2.0 * np.arctan2(q[2], q[0])


def _bid(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)


# ODE hinge (body1, body2) per joint: angle = theta(body1) - theta(body2) about +y (section 2.3).
ODE_BODIES = {
    "hip_L": ("thigh_L", "hipblock_L"), "hip_R": ("thigh_R", "hipblock_R"),
    "knee_L": ("thigh_L", "shank_L"), "knee_R": ("thigh_R", "shank_R"),
    "ankle_L": ("shank_L", "foot_L"), "ankle_R": ("shank_R", "foot_R"),
}


def test_default_body_table(built):
    m, idx = built
    # free root + 6 pitch hinges (no lateral joints) + each leg's two compliance slides (joint_compliance "ode")
    assert m.nu == 6 and m.nv == 12 + 2 * len(model.LEG_SLIDES)
    assert np.isclose(m.body_subtreemass[_bid(m, "pelvis")], 10.99, atol=1e-3)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    g = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
    # Stance (right) sole flush with the floor; left leg raised 0.8 rad forward.
    foot_r = d.geom_xpos[g("foot_R")]
    assert np.isclose(foot_r[2] - morphology.FOOT_HEIGHT / 2, 0.0, atol=1e-9)
    assert d.geom_xpos[g("foot_L")][0] > 0.3 and d.geom_xpos[g("foot_L")][2] > 0.15
    # Legspan 2 (L_th + L_sh) = 1.214 m ("about 1.2", paper section 3.1).
    assert np.isclose(2 * (morphology.DEFAULT.thigh + morphology.DEFAULT.shank), 1.214)
    # Literal inertia tensor of the torso (A5) survives compilation (principal moments).
    eig = np.sort(np.linalg.eigvalsh(np.array([[189.7, -0.2369, 1.429], [-0.2369, 193.7, 2.203], [1.429, 2.203, 30.8]])))
    assert np.allclose(np.sort(m.body_inertia[_bid(m, "torso")]), eig, rtol=1e-6)


@pytest.mark.parametrize("joint", list(ODE_BODIES))
def test_joint_angle_and_rate_match_ode_convention(built, joint):
    m, idx = built
    d = mujoco.MjData(m)
    j = model.JOINTS.index(joint)
    b1, b2 = (_bid(m, n) for n in ODE_BODIES[joint])
    mujoco.mj_kinematics(m, d)
    rest = _pitch_y(d.xquat[b1]) - _pitch_y(d.xquat[b2])
    d.qpos[idx.jnt_qpos[j]] = 0.2
    d.qvel[idx.jnt_dof[j]] = 1.5
    mujoco.mj_forward(m, d)
    ode_angle = _pitch_y(d.xquat[b1]) - _pitch_y(d.xquat[b2]) - rest
    assert np.isclose(ode_angle, 0.2, atol=1e-9)
    # ODE AngleRate = w1 . axis - w2 . axis with axis +y (world).
    w = np.zeros((2, 6))
    for k, b in enumerate((b1, b2)):
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, w[k], 0)
    assert np.isclose(w[0, 1] - w[1, 1], 1.5, atol=1e-9)


def test_positive_angles_mean_what_the_code_means(built):
    """Hip + swings the thigh back; knee - flexes (shank back); ankle + lifts the toe."""
    m, idx = built
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    knee0 = d.site_xpos[idx.knee_site[1]].copy()
    d.qpos[idx.jnt_qpos[1]] = 0.3  # hip_R
    mujoco.mj_kinematics(m, d)
    assert d.site_xpos[idx.knee_site[1]][0] < knee0[0] - 0.05
    d.qpos[:] = m.qpos0
    d.qpos[idx.jnt_qpos[3]] = -0.5  # knee_R flexion
    mujoco.mj_kinematics(m, d)
    assert d.xpos[_bid(m, "foot_R")][0] < knee0[0] - 0.05
    d.qpos[:] = m.qpos0
    mujoco.mj_kinematics(m, d)
    z0 = d.xpos[_bid(m, "foot_R")][2]
    d.qpos[idx.jnt_qpos[5]] = 0.3  # ankle_R: toe up (foot centre is ahead of the ankle)
    mujoco.mj_kinematics(m, d)
    assert d.xpos[_bid(m, "foot_R")][2] > z0 + 0.005


def test_joint_ranges_follow_the_code(built):
    m, idx = built
    deg = np.degrees(m.jnt_range[[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in model.JOINTS]])
    assert np.allclose(deg, [[-90, 90], [-90, 90], [-90, 0], [-90, 0], [-25, 25], [-25, 25]])


def test_signed_pitch_signs(built):
    """Inputs 0 and 2: + = torso leaning forward / thigh pointing back (section 3.1)."""
    m, idx = built
    d = mujoco.MjData(m)
    d.qpos[3:7] = [np.cos(0.1), 0, np.sin(0.1), 0]  # root pitched +0.2 rad about +y: torso top forward
    d.qpos[idx.jnt_qpos[1]] = 0.3                   # right thigh swung back
    mujoco.mj_kinematics(m, d)
    kin = rollout.Kinematics.of(d)
    s = rollout.sensors(kin, ctl.initial_state(), idx)
    assert np.isclose(float(s.body_angle), 0.2, atol=1e-5)
    assert np.isclose(float(s.thigh_angle[1]), 0.5, atol=1e-5)   # 0.2 root + 0.3 hip
    assert float(s.thigh_angle[0]) < 0  # left thigh raised forward: negative


def test_geometric_fall_test_equals_box_plane_contact():
    """The fall bodies' floor contact is detected geometrically; it must agree with MuJoCo's collider."""
    xml = """<mujoco><worldbody><geom type="plane" size="0 0 1"/>
      <body><freejoint/><geom name="b" type="box" size="0.02 0.02 0.15"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    agree = 0
    for _ in range(300):
        q = rng.normal(size=4)
        d.qpos[:3] = [0, 0, rng.uniform(-0.05, 0.2)]
        d.qpos[3:] = q / np.linalg.norm(q)
        mujoco.mj_forward(m, d)
        contact = any(d.contact[i].dist < 0 for i in range(d.ncon))
        geom = bool(rollout.touching(d.geom_xpos[1:], d.geom_xmat[1:].reshape(-1, 3, 3), m.geom_size[1:])[0])
        agree += contact == geom
    assert agree == 300
