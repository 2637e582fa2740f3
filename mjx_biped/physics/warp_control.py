"""The episode's per-step work as Warp kernels, so that a whole chunk of steps runs in ONE Warp call
(``sim.warp_step = "chunk"``).

Why: on one H100 the default step (``"split"``: two Warp calls per step, the controller and the episode's
bookkeeping in XLA between them) costs 0.70 ms at 3,000 worlds where MuJoCo Warp's own step costs 0.46: the
difference is XLA's small kernels between the calls (~80 per step) and the GPU waiting while the host drives
each call (results/bench/2026-12-24-step-anatomy.md). Here the controller (:func:`rollout.policy`: sensors,
inputs, normalisation, outputs, roles, motor emulation, fall and feet tests), the ODE slip force
(:func:`rollout.slip_friction`) and the outcome's bookkeeping (``make_evaluate``'s ``advance``) are two kernels
launched between MuJoCo Warp's two step halves (:func:`backend.warp_step_halves`), ``chunk_steps`` steps per call,
one CUDA graph per chunk.

They compute what the JAX functions compute, in the same order, in float32 (tests/test_warp_control.py holds
them to the JAX step on Warp's CPU backend); the JAX functions stay the reference and the only path of every
other backend. The per-world state crosses the call as one float32 block per world (:class:`Slots`); the step's
actuator gains as two per-world parameter arrays the kernel writes (the model's own stay untouched).
"""


import dataclasses
import functools
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .. import genotype
from ..config import ExperimentConfig
from . import controller as ctl
from .model import Indices

# The layout of one world's state block: fixed slots, then prev_qvel (nv), then the weights (C x I).
_FIXED = ("stance_left", "foot_l", "foot_r", "prev_body", "prev_thigh_l", "prev_thigh_r", "prev_interleg",
          "fallen", "t", "done", "fitness", "fell", "nonfinite", "steps", "foot_steps")


@dataclass(frozen=True)
class Slots:
    """Where each quantity of a world's state lives in its float32 block (ints and flags as exact floats)."""

    nv: int
    n_controllers: int
    n_inputs: int

    def __getattr__(self, name: str) -> int:
        if name in _FIXED:
            return _FIXED.index(name)
        raise AttributeError(name)

    @property
    def prev_qvel(self) -> int:
        return len(_FIXED)

    @property
    def weights(self) -> int:
        return self.prev_qvel + self.nv

    @property
    def size(self) -> int:
        return self.weights + self.n_controllers * self.n_inputs


def initial_block(slots: Slots, weights: Any, start_interleg: float = 0.8) -> Any:
    """(N, slots.size) float32: every world's state before its first step (``controller.initial_state``, the
    outcome of a world that has not lived) with its (N, C, I) weights."""
    import jax.numpy as jnp

    n = weights.shape[0]
    fixed = np.zeros(len(_FIXED), np.float32)
    fixed[slots.prev_thigh_l] = fixed[slots.prev_interleg] = start_interleg
    fixed[slots.fitness] = -np.inf
    head = jnp.broadcast_to(jnp.asarray(np.concatenate([fixed, np.zeros(slots.nv, np.float32)])),
                            (n, slots.weights))
    return jnp.concatenate([head, jnp.reshape(weights, (n, -1)).astype(jnp.float32)], axis=1)


def outcome_of(slots: Slots, block: Any):
    """The rollout's :class:`~mjx_biped.physics.rollout.Outcome` from the worlds' state blocks."""
    import jax.numpy as jnp

    from .rollout import Outcome

    return Outcome(fitness=block[:, slots.fitness], fell=block[:, slots.fell] > 0.5,
                   nonfinite=block[:, slots.nonfinite] > 0.5, steps=block[:, slots.steps].astype(jnp.int32),
                   foot_steps=block[:, slots.foot_steps].astype(jnp.int32))


@functools.cache
def _kernels():
    """The two kernels (built once per process: Warp compiles a module per kernel set)."""
    import warp as wp
    from mujoco.mjx.third_party.mujoco_warp._src.types import vec10

    vec17 = wp.types.vector(length=17, dtype=float)  # the sensor inputs, 15 or 17 (lateral)
    vec7 = wp.types.vector(length=7, dtype=float)    # the controllers' outputs, 6 or 7
    # the state block's slots (Slots), as the kernels' constants
    (STANCE, FOOT_L, FOOT_R, PREV_BODY, PREV_TH_L, PREV_TH_R, PREV_IL, FALLEN, T, DONE, FITNESS, FELL, NONFINITE,
     STEPS, FOOT_STEPS) = range(len(_FIXED))
    UB, IL = genotype.UB, genotype.IL

    @wp.func
    def sgn(x: float) -> float:  # jnp.sign: 0 at 0
        if x > 0.0:
            return 1.0
        if x < 0.0:
            return -1.0
        return 0.0

    @wp.func
    def signed_pitch(q: wp.quat, centre_x: float, ref_x: float) -> float:  # controller.signed_pitch, q = (w, x, y, z)
        phi = 2.0 * wp.atan2(wp.sqrt(q[1] * q[1] + q[2] * q[2]), wp.abs(q[0]))
        return phi * sgn(centre_x - ref_x)

    @wp.func
    def below(pos: wp.vec3, xmat: wp.mat33, half: wp.vec3, level: float) -> bool:  # rollout.touching
        reach = wp.abs(xmat[2, 0]) * half[0] + wp.abs(xmat[2, 1]) * half[1] + wp.abs(xmat[2, 2]) * half[2]
        return pos[2] - reach < level

    @wp.kernel
    def control(
        qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float), xquat: wp.array2d(dtype=wp.quat),
        xpos: wp.array2d(dtype=wp.vec3), site_xpos: wp.array2d(dtype=wp.vec3),
        geom_xpos: wp.array2d(dtype=wp.vec3), geom_xmat: wp.array2d(dtype=wp.mat33),
        cdof: wp.array2d(dtype=wp.spatial_vector), subtree_com: wp.array2d(dtype=wp.vec3),
        dof_invweight0: wp.array2d(dtype=float), geom_size: wp.array2d(dtype=wp.vec3),
        jnt_range: wp.array2d(dtype=wp.vec2), geom_friction: wp.array2d(dtype=wp.vec3),
        jnt_qpos: wp.array(dtype=int), jnt_dof: wp.array(dtype=int), jnt_id: wp.array(dtype=int),
        bodies: wp.array(dtype=int),       # torso, thigh L, thigh R, foot L, foot R, root
        sites: wp.array(dtype=int),        # pelvis, knee L, knee R
        fall_geoms: wp.array(dtype=int), foot_geoms: wp.array(dtype=int), contact_geoms: wp.array(dtype=int),
        contact_dofs: wp.array2d(dtype=float), mask: wp.array2d(dtype=float), pd: wp.array2d(dtype=float),
        fixed_scale: wp.array(dtype=float),
        n_sensors: int, n_controllers: int, minmax: int, at_stop: int, slip: int,
        dt: float, motor_cfm: float, force_gain: float, force_min: float, force_max: float, speed: float,
        foot_level: float, ode_erp: float, ode_cfm: float, slip_coef: float,
        s_prev_qvel: int, s_weights: int,
        block: wp.array2d(dtype=float),
        ctrl: wp.array2d(dtype=float), qfrc_applied: wp.array2d(dtype=float),
        gainprm: wp.array2d(dtype=vec10), biasprm: wp.array2d(dtype=vec10),
    ):
        w = wp.tid()
        wm_inv = w % dof_invweight0.shape[0]
        wm_size = w % geom_size.shape[0]
        wm_rng = w % jnt_range.shape[0]
        wm_fr = w % geom_friction.shape[0]
        nj = jnt_qpos.shape[0]
        lateral = nj > 6

        # sensors at q_t (rollout.sensors)
        torso, root = bodies[0], bodies[5]
        body = signed_pitch(xquat[w, torso], xpos[w, torso][0], site_xpos[w, sites[0]][0])
        th_l = signed_pitch(xquat[w, bodies[1]], xpos[w, bodies[1]][0], site_xpos[w, sites[1]][0])
        th_r = signed_pitch(xquat[w, bodies[2]], xpos[w, bodies[2]][0], site_xpos[w, sites[2]][0])
        feet_l = block[w, FOOT_L] > 0.5
        feet_r = block[w, FOOT_R] > 0.5
        fx_l = xpos[w, bodies[3]][0]
        fx_r = xpos[w, bodies[4]][0]

        # roles (controller.assign_roles) and inputs (controller.inputs)
        left = bool(block[w, STANCE] > 0.5)
        if feet_l and feet_r:
            left = fx_l <= fx_r
        elif feet_l:
            left = True
        elif feet_r:
            left = False
        st = int(1)
        if left:
            st = 0
        sw = 1 - st
        th_st = float(th_r)
        th_sw = float(th_l)
        prev_th_st = float(block[w, PREV_TH_R])
        if st == 0:
            th_st = th_l
            th_sw = th_r
            prev_th_st = block[w, PREV_TH_L]
        interleg = wp.abs(th_sw - th_st)  # A30
        q_kst = qpos[w, jnt_qpos[2 + st]]
        q_ksw = qpos[w, jnt_qpos[2 + sw]]
        q_ast = qpos[w, jnt_qpos[4 + st]]
        q_asw = qpos[w, jnt_qpos[4 + sw]]
        x = vec17()
        x[0] = body
        x[1] = (body - block[w, PREV_BODY]) / dt
        x[2] = th_st
        x[3] = (th_st - prev_th_st) / dt
        x[4] = interleg
        x[5] = (interleg - block[w, PREV_IL]) / dt
        x[6] = q_kst
        x[7] = qvel[w, jnt_dof[2 + st]]
        x[8] = q_ksw
        x[9] = qvel[w, jnt_dof[2 + sw]]
        x[10] = 2.0 * 3.14159 - q_ast  # A8: ODE_PI
        x[11] = qvel[w, jnt_dof[4 + st]]
        x[12] = q_asw
        x[13] = qvel[w, jnt_dof[4 + sw]]
        both = float(0.0)
        if feet_l and feet_r:
            both = 1.0
        x[14] = both
        if lateral:
            x[15] = qpos[w, jnt_qpos[6]]
            x[16] = qvel[w, jnt_dof[6]]

        # normalisation (controller.normalise) and outputs (controller.outputs)
        y = vec7()
        n_in = n_sensors + 4
        for c in range(n_controllers):
            p = pd[c, 0]
            dd = pd[c, 1]
            lo = float(wp.min(wp.min(p, dd), 1.0))
            hi = float(wp.max(wp.max(p, dd), 1.0))
            for i in range(n_sensors):
                lo = wp.min(lo, x[i])
                hi = wp.max(hi, x[i])
            acc = float(0.0)
            for i in range(n_in):
                v = float(1.0)  # the bias and sigma inputs
                if i < n_sensors:
                    if minmax != 0:
                        v = 2.0 * (x[i] - lo) / (hi - lo) - 1.0
                    else:
                        v = x[i] / fixed_scale[i]
                elif i < n_sensors + 2:
                    gain_in = float(p)
                    if i == n_sensors + 1:
                        gain_in = dd
                    if minmax != 0:
                        v = 2.0 * (gain_in - lo) / (hi - lo) - 1.0
                    else:
                        v = 0.0
                acc += block[w, s_weights + c * n_in + i] * mask[c, i] * v
            y[c] = acc

        # joint commands (controller.joint_commands), per joint in JOINTS order, then the motor (controller.motor)
        kv = 1.0 / motor_cfm
        u = y[UB] - 0.5 * y[IL]
        cap_ub = wp.clamp(force_gain * wp.abs(y[UB]), force_min, force_max)
        cap_il = wp.clamp(force_gain * wp.abs(y[IL]), force_min, force_max)
        hip_cap = 0.5 * (cap_ub + cap_il)
        for j in range(nj):
            role = int(j)
            if not left and j < 6:
                role = j + 1 - 2 * (j % 2)  # the right leg takes the stance slot
            target = float(0.0)
            fmax = float(0.0)
            if role == 0:
                target = -speed * u
                fmax = hip_cap
            elif role == 1:
                target = speed * u
                fmax = hip_cap
            else:  # knees, ankles (STK, SWK, STA, SWA = roles 2-5) and the lateral hip (6)
                target = speed * y[role]
                fmax = wp.clamp(force_gain * wp.abs(y[role]), force_min, force_max)
            dof = jnt_dof[j]
            qv = qvel[w, dof]
            lam = (target - qv) / (motor_cfm + dt * dof_invweight0[wm_inv, dof])
            sat = bool(wp.abs(lam) > fmax)
            out = float(target)
            if sat:
                out = sgn(lam) * fmax
            if at_stop != 0:  # ODE's limit test at q_t
                q = qpos[w, jnt_qpos[j]]
                rng = jnt_range[wm_rng, jnt_id[j]]
                stop = float(0.0)
                if q >= rng[1]:
                    stop = 1.0
                elif q <= rng[0]:
                    stop = -1.0
                if stop != 0.0:
                    push = float(stop)
                    if target > 0.0:
                        push = 1.0
                    elif target < 0.0:
                        push = -1.0
                    sat = True
                    out = push * fmax
            ctrl[w, j] = out
            gp = gainprm[w, j]
            bp = biasprm[w, j]
            if sat:
                gp[0] = 1.0
                bp[2] = 0.0
            else:
                gp[0] = kv
                bp[2] = -kv
            gainprm[w, j] = gp
            biasprm[w, j] = bp

        # the fall test and the feet at q_t (rollout.policy, rollout.feet_touching)
        fallen = bool(False)
        for k in range(fall_geoms.shape[0]):
            fg = fall_geoms[k]
            if below(geom_xpos[w, fg], geom_xmat[w, fg], geom_size[wm_size, fg], 0.0):
                fallen = True
        new_l = below(geom_xpos[w, foot_geoms[0]], geom_xmat[w, foot_geoms[0]], geom_size[wm_size, foot_geoms[0]],
                      foot_level)
        new_r = below(geom_xpos[w, foot_geoms[1]], geom_xmat[w, foot_geoms[1]], geom_size[wm_size, foot_geoms[1]],
                      foot_level)

        # ODE's slip friction (rollout.slip_friction), from the previous step's velocities
        nv = qvel.shape[1]
        if slip != 0:
            for j in range(nv):
                qfrc_applied[w, j] = 0.0
            com = subtree_com[w, root]
            for k in range(contact_geoms.shape[0]):
                cg = contact_geoms[k]
                pt = geom_xpos[w, cg] - wp.vec3(0.0, 0.0, geom_size[wm_size, cg][0])
                depth = -pt[2]
                ang = wp.vec3(0.0)
                lin = wp.vec3(0.0)
                for j in range(nv):
                    a = contact_dofs[k, j] * (2.0 * qvel[w, j] - block[w, s_prev_qvel + j])
                    cd = cdof[w, j]
                    ang += a * wp.vec3(cd[0], cd[1], cd[2])
                    lin += a * wp.vec3(cd[3], cd[4], cd[5])
                r = pt - com
                vp = lin + wp.cross(ang, r)
                normal = wp.max(0.0, (ode_erp / dt * depth - vp[2]) / ode_cfm)
                cap = float(0.0)
                if depth > 0.0:
                    cap = geom_friction[wm_fr, cg][0] * normal
                f = wp.vec3(wp.clamp(-vp[0] / slip_coef, -cap, cap), wp.clamp(-vp[1] / slip_coef, -cap, cap), 0.0)
                tq = wp.cross(r, f)
                for j in range(nv):
                    cd = cdof[w, j]
                    qfrc_applied[w, j] = qfrc_applied[w, j] + contact_dofs[k, j] * (
                        wp.dot(f, wp.vec3(cd[3], cd[4], cd[5])) + wp.dot(tq, wp.vec3(cd[0], cd[1], cd[2])))

        # the controller's memory for the next step (controller.inputs; rollout.world_step's feet and prev_qvel)
        block[w, STANCE] = wp.where(left, 1.0, 0.0)
        block[w, FOOT_L] = wp.where(new_l, 1.0, 0.0)
        block[w, FOOT_R] = wp.where(new_r, 1.0, 0.0)
        block[w, PREV_BODY] = body
        block[w, PREV_TH_L + st] = th_st
        block[w, PREV_IL] = interleg
        block[w, FALLEN] = wp.where(fallen, 1.0, 0.0)
        for j in range(nv):
            block[w, s_prev_qvel + j] = qvel[w, j]

    @wp.kernel
    def bookkeep(
        qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float), body_pos: wp.array2d(dtype=wp.vec3),
        hip_block: wp.vec3, hip_block_body: int, n_steps: int, block: wp.array2d(dtype=float),
    ):
        """make_evaluate's ``advance`` after the step: the fitness point's x, the end tests, the outcome."""
        w = wp.tid()
        p = wp.vec3(hip_block)
        if hip_block_body >= 0:
            p = body_pos[w % body_pos.shape[0], hip_block_body]
        qw = qpos[w, 3]
        u = wp.vec3(qpos[w, 4], qpos[w, 5], qpos[w, 6])
        x = qpos[w, 0] + (p + 2.0 * wp.cross(u, wp.cross(u, p) + qw * p))[0]  # rollout._rotate, A21
        finite = bool(True)
        for i in range(qpos.shape[1]):
            if not wp.isfinite(qpos[w, i]):
                finite = False
        for i in range(qvel.shape[1]):
            if not wp.isfinite(qvel[w, i]):
                finite = False
        t = block[w, T] + 1.0
        fallen = block[w, FALLEN] > 0.5
        live = block[w, DONE] < 0.5
        ended = fallen or (not finite) or t >= float(n_steps)
        if live:
            block[w, FITNESS] = wp.where(finite, x, -wp.inf)
            block[w, FELL] = wp.where(fallen and finite, 1.0, 0.0)
            block[w, NONFINITE] = wp.where(finite, 0.0, 1.0)
            block[w, STEPS] = t
            if block[w, FOOT_L] > 0.5 or block[w, FOOT_R] > 0.5:
                block[w, FOOT_STEPS] = block[w, FOOT_STEPS] + 1.0
        if ended:
            block[w, DONE] = 1.0
        block[w, T] = t

    return control, bookkeep


def _statics(idx: Indices, cfg: ExperimentConfig, device: Any) -> tuple:
    """The control kernel's constant arguments after the data and model arrays (made once, outside any capture)."""
    import warp as wp

    c, s = cfg.controller, cfg.sim
    layout = genotype.layout_of(cfg)
    ints = lambda a: wp.array(np.asarray(a, np.int32).ravel(), dtype=int, device=device)
    floats = lambda a, nd=1: wp.array(np.asarray(a, np.float32), dtype=float, device=device, ndim=nd)
    bodies = [idx.torso_body, *idx.thigh_body, *idx.foot_body, idx.root_body]
    sites = [idx.pelvis_site, *idx.knee_site]
    dofs = np.asarray(idx.contact_dofs, np.float32)
    if dofs.size == 0:
        dofs = np.zeros((0, 1), np.float32)
    return (ints(idx.jnt_qpos), ints(idx.jnt_dof), ints(idx.jnt_id), ints(bodies), ints(sites), ints(idx.fall_geoms),
            ints(idx.foot_geoms), ints(idx.contact_geoms if s.slip_force else np.zeros(0, np.int32)),
            floats(dofs, 2), floats(layout.mask(), 2), floats(ctl.gain_inputs(layout), 2),
            floats(ctl._fixed_scale(layout.n_sensors)),
            layout.n_sensors, layout.n_controllers, int(c.normalisation == "minmax"), int(c.at_stop == "ode"),
            int(s.friction_model == "ode_slip"), s.timestep, c.motor_cfm, c.force_gain, c.force_min, c.force_max,
            c.speed, float(idx.foot_level), s.ode_erp, s.ode_cfm, s.slip)


def chunk_body(idx: Indices, cfg: ExperimentConfig, nv: int, n_steps_call: int, n_steps: int,
               own_hip_block: bool = False) -> Callable:
    """``body(m, d, block, gainprm, biasprm)``: ``n_steps_call`` whole steps of MuJoCo Warp (its step cut where
    the controller acts: :func:`backend.warp_step_halves`' halves) with the two kernels between and after."""
    import warp as wp

    from . import backend

    first, second = backend.warp_step_bodies()
    control, bookkeep = _kernels()
    layout = genotype.layout_of(cfg)
    slots = Slots(nv=nv, n_controllers=layout.n_controllers, n_inputs=layout.n_inputs)
    cache: dict = {}
    hip = wp.vec3(*np.asarray(idx.hip_block_L, np.float32))
    hip_body = idx.hip_block_body if own_hip_block else -1

    def body(m, d, block, gainprm, biasprm):
        key = str(block.device)
        if key not in cache:
            cache[key] = _statics(idx, cfg, block.device)
        statics, s = cache[key], slots
        m_t = dataclasses.replace(m, actuator_gainprm=gainprm, actuator_biasprm=biasprm)
        for _ in range(n_steps_call):
            first(m, d)
            wp.launch(control, dim=d.nworld, inputs=[
                d.qpos, d.qvel, d.xquat, d.xpos, d.site_xpos, d.geom_xpos, d.geom_xmat, d.cdof, d.subtree_com,
                m.dof_invweight0, m.geom_size, m.jnt_range, m.geom_friction, *statics, s.prev_qvel, s.weights,
                block, d.ctrl, d.qfrc_applied, gainprm, biasprm])
            second(m_t, d)
            wp.launch(bookkeep, dim=d.nworld, inputs=[d.qpos, d.qvel, m.body_pos, hip, hip_body, n_steps, block])

    body.slots = slots
    return body
