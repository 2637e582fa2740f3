"""Controller inputs, normalisation, role swap and the ODE-motor emulation."""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_biped import config, genotype
from mjx_biped.physics import controller as ctl

pytestmark = pytest.mark.fast  # make test-fast: this module's tests are all quick

CFG = config.resolve().controller


def test_minmax_normalisation_by_hand():
    x = np.array([0.1, -2.0, 0.3, 4.0, 0.5, 1.0, -0.7, 3.0, -0.2, -9.0, 6.0, 0.4, 0.1, 2.5, 1.0], np.float32)
    w = np.zeros((6, 19), np.float32)
    w[ctl.STK, 6], w[ctl.STK, 7], w[ctl.STK, 17], w[ctl.STK, 18] = 0.02, -0.03, 0.04, 0.025
    w[ctl.STK, 0] = 99.0  # not a stance-knee input: must be ignored
    w[ctl.STA, 10], w[ctl.STA, 11] = 0.05, 0.01
    y = np.asarray(ctl.outputs(jnp.asarray(w), ctl.normalise(jnp.asarray(x), "minmax", genotype.Layout()), genotype.Layout()))
    # Stance knee: the 19 values are x, its gains 300 and 15, bias 1, sigma 1 -> lo = -9, hi = 300.
    xh = lambda v: 2 * (v - (-9.0)) / (300.0 - (-9.0)) - 1
    assert np.isclose(y[ctl.STK], 0.02 * xh(-0.7) - 0.03 * xh(3.0) + 0.04 + 0.025, atol=1e-6)
    # Stance ankle: gains 5 and 0.25, so hi = 6.0 (the raw 2pi - angle slot) and lo = -9.
    xa = lambda v: 2 * (v + 9.0) / 15.0 - 1
    assert np.isclose(y[ctl.STA], 0.05 * xa(6.0) + 0.01 * xa(0.4), atol=1e-6)
    assert np.isclose(y[ctl.UB], 0.0)


def test_full_input_controllers_read_every_joint_input():
    """Solomon's fully connected configuration: same 6 x 19 genotype, 16 read genes per controller."""
    local, full = genotype.weight_mask("local"), genotype.weight_mask("full")
    assert local.shape == full.shape == (6, 19) and genotype.GENOME_SIZE == 114
    assert local.sum() == 6 * 4 and full.sum() == 6 * 16
    assert np.all(full[:, :14] == 1) and np.all(full[:, 14:17] == 0) and np.all(full[:, 17:] == 1)
    x = jnp.asarray(np.linspace(-1.0, 2.0, 15).astype(np.float32))
    w = np.zeros((6, 19), np.float32)
    w[ctl.SWA, 0] = 0.5  # upper-body angle weight in the swing-ankle controller
    xh = ctl.normalise(x, "minmax", genotype.Layout())
    y_local = np.asarray(ctl.outputs(jnp.asarray(w), xh, genotype.Layout(inputs="local")))
    y_full = np.asarray(ctl.outputs(jnp.asarray(w), xh, genotype.Layout(inputs="full")))
    assert y_local[ctl.SWA] == 0.0 and np.isclose(y_full[ctl.SWA], 0.5 * float(xh[ctl.SWA, 0]))
    assert config.resolve(overrides={"controller.inputs": "full"}).controller.inputs == "full"


def test_lateral_layout_adds_a_hip_roll_controller_and_its_inputs():
    """7 controllers x 21 genes: the roll angle and rate are sensors 15-16; sigma stays last."""
    lat, full = genotype.Layout(lateral=True), genotype.Layout(lateral=True, inputs="full")
    assert (lat.n_controllers, lat.n_inputs, lat.genome_size, lat.bias, lat.sigma) == (7, 21, 147, 19, 20)
    m = lat.mask()
    assert m[ctl.HIP_ROLL].nonzero()[0].tolist() == [15, 16, 19, 20]
    assert np.array_equal(m[:6, :15], genotype.weight_mask("local")[:, :15]) and m[:6, 15:19].sum() == 0
    assert full.mask()[ctl.UB, :17].sum() == 16 and full.mask()[ctl.UB, 14] == 0  # all angles/rates but the flag
    # A roll input reaches only the roll controller (local); its output drives the 7th joint.
    s = _sensors(jnp.array([False, False]), jnp.array([0.0, 0.0]))
    s = ctl.Sensors(**{**vars(s), "roll": jnp.float32(0.3), "roll_rate": jnp.float32(-2.0)})
    x, _ = ctl.inputs(s, ctl.initial_state(), 0.005)
    assert x.shape == (17,) and float(x[15]) == pytest.approx(0.3) and float(x[16]) == pytest.approx(-2.0)
    xh = ctl.normalise(x, "minmax", lat)
    assert xh.shape == (7, 21) and np.all(np.asarray(xh[:, 19:]) == 1.0)
    w = np.zeros((7, 21), np.float32)
    w[ctl.HIP_ROLL, 15] = 0.04
    w[ctl.UB, 15] = 9.0  # not an upper-body input
    y = np.asarray(ctl.outputs(jnp.asarray(w), xh, lat))
    assert y[ctl.UB] == 0.0 and np.isclose(y[ctl.HIP_ROLL], 0.04 * float(xh[ctl.HIP_ROLL, 15]))
    v, f = ctl.joint_commands(jnp.asarray(y), jnp.array(False), CFG)
    assert v.shape == f.shape == (7,) and np.isclose(float(v[6]), CFG.speed * y[ctl.HIP_ROLL])
    assert float(f[6]) == pytest.approx(np.clip(CFG.force_gain * abs(y[ctl.HIP_ROLL]), CFG.force_min, CFG.force_max))


def test_fixed_normalisation_ablation():
    x = jnp.asarray(np.r_[np.full(14, 0.5), 1.0].astype(np.float32))
    xh = np.asarray(ctl.normalise(x, "fixed", genotype.Layout()))
    assert np.isclose(xh[0, 0], 0.5 / np.pi) and np.isclose(xh[0, 1], 0.5 / 20)
    assert np.all(xh[:, 17:] == 1.0) and np.all(xh[:, 15:17] == 0.0)


def _sensors(feet, foot_x, thigh=(0.1, -0.2), knee=(-0.3, -0.6), ankle=(0.05, -0.1)):
    return ctl.Sensors(
        body_angle=jnp.float32(0.05), thigh_angle=jnp.asarray(thigh, jnp.float32),
        knee=jnp.asarray(knee, jnp.float32), knee_rate=jnp.asarray([1.0, 2.0], jnp.float32),
        ankle=jnp.asarray(ankle, jnp.float32), ankle_rate=jnp.asarray([3.0, 4.0], jnp.float32),
        feet=jnp.asarray(feet), foot_x=jnp.asarray(foot_x, jnp.float32))


@pytest.mark.parametrize("feet,foot_x,prev,expected", [
    ((True, False), (0.0, 0.0), False, True),     # only left down -> left stance
    ((False, True), (0.0, 0.0), True, False),     # only right down -> right stance
    ((False, False), (0.0, 0.0), True, True),     # flight keeps the roles
    ((False, False), (0.0, 0.0), False, False),
    ((True, True), (-0.1, 0.2), False, True),     # both down: the rear foot (left) is stance
    ((True, True), (0.3, 0.2), True, False),      # both down: right is behind
    ((True, True), (0.2, 0.2), False, True),      # tie -> left
])
def test_role_assignment(feet, foot_x, prev, expected):
    assert bool(ctl.assign_roles(jnp.asarray(prev), jnp.asarray(feet), jnp.asarray(foot_x))) is expected


def test_role_swap_moves_inputs_and_commands():
    cs = ctl.initial_state()  # right stance
    x, cs1 = ctl.inputs(_sensors((True, False), (0.0, 0.5)), cs, 0.005)
    assert bool(cs1.stance_left)
    x = np.asarray(x)
    assert np.isclose(x[6], -0.3) and np.isclose(x[8], -0.6)        # stance knee = left, swing = right
    assert np.isclose(x[10], 2 * ctl.ODE_PI - 0.05) and np.isclose(x[12], -0.1)  # A8 quirk on stance ankle
    assert np.isclose(x[2], 0.1) and np.isclose(x[4], 0.3)          # stance thigh, |sw - st|
    # Per-side memory (A12): prev thigh of the left side was the initial +0.8.
    assert np.isclose(x[3], (0.1 - 0.8) / 0.005)
    assert np.isclose(float(cs1.prev_thigh[0]), 0.1) and np.isclose(float(cs1.prev_thigh[1]), 0.0)
    assert x[14] == 0.0
    x2, cs2 = ctl.inputs(_sensors((True, True), (0.4, 0.1)), cs1, 0.005)  # both down, right behind
    assert not bool(cs2.stance_left) and np.asarray(x2)[14] == 1.0
    # Commands follow roles: the stance knee controller drives whichever knee is stance.
    y = jnp.asarray([0.01, 0.02, 0.03, -0.04, 0.05, 0.06], jnp.float32)
    v_l, f_l = (np.asarray(a) for a in ctl.joint_commands(y, jnp.asarray(True), CFG))
    v_r, _ = (np.asarray(a) for a in ctl.joint_commands(y, jnp.asarray(False), CFG))
    u = 0.01 - 0.5 * 0.02
    assert np.allclose(v_l, 25 * np.array([-u, u, 0.03, -0.04, 0.05, 0.06]), atol=1e-7)
    assert np.allclose(v_r, 25 * np.array([u, -u, -0.04, 0.03, 0.06, 0.05]), atol=1e-7)
    # Caps: clip(10000 |y|, 250, 750); hips share the mean of UB and IL caps.
    assert np.allclose(f_l, [250, 250, 300, 400, 500, 600])


def _one_hinge(inertia: float) -> mujoco.MjModel:
    xml = f"""<mujoco><option timestep="0.005" integrator="implicitfast" gravity="0 0 0"/>
      <worldbody><body><joint name="j" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0" mass="1" diaginertia="{inertia} {inertia} {inertia}"/></body></worldbody>
      <actuator><velocity joint="j" kv="200"/></actuator></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


@pytest.mark.parametrize("target,fmax", [(0.3, 1e6), (-2.0, 750.0), (50.0, 20.0), (-50.0, 5.0)])
def test_motor_matches_the_analytic_ode_row(target, fmax):
    """One hinge, one step: unsaturated -> ODE's soft row F = (v* - v)/(CFM + h/I); saturated -> exactly FMax."""
    inertia, h, cfm, v0 = 0.09, 0.005, 0.005, 0.4
    m = _one_hinge(inertia)
    mx = mjx.put_model(m)
    d = mjx.make_data(mx).replace(qvel=jnp.array([v0]))
    ctrl, gain, bias = ctl.motor(jnp.array([target]), d.qvel, jnp.array([fmax]), mx.dof_invweight0, cfm, h)
    mt = mx.replace(actuator_gainprm=mx.actuator_gainprm.at[:, 0].set(gain),
                    actuator_biasprm=mx.actuator_biasprm.at[:, 2].set(bias))
    v1 = float(mjx.step(mt, d.replace(ctrl=ctrl)).qvel[0])
    row = (target - v0) / (cfm + h / inertia)
    force = np.clip(row, -fmax, fmax)
    assert np.isclose(v1, v0 + h * force / inertia, rtol=1e-5, atol=1e-6)


def test_motor_at_a_stop_is_odes_plain_fmax_torque():
    """controller.at_stop = "ode": a joint at or past a stop gets +-FMax toward its target rate as a
    plain torque (gain 1, no velocity term), into the stop when the target is zero; others keep the
    servo (joint.cpp, addLimot)."""
    target = jnp.array([2.0, -2.0, 0.0, 0.0, 0.5])
    fmax = jnp.full(5, 100.0)
    stop = jnp.array([1, 1, 1, -1, 0])
    ctrl, gain, bias = ctl.motor(target, jnp.zeros(5), fmax, jnp.ones(5), 0.005, 0.005, stop)
    np.testing.assert_allclose(ctrl, [100.0, -100.0, 100.0, -100.0, 0.5])
    np.testing.assert_allclose(gain, [1, 1, 1, 1, 200.0])
    np.testing.assert_allclose(bias, [0, 0, 0, 0, -200.0])
