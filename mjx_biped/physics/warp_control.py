"""The episode's per-step work as Warp kernels, so that a whole chunk of steps runs in ONE Warp call
(``sim.warp_step = "chunk"``).

Why: on one H100 the default step (``"split"``: two Warp calls per step, the controller and the episode's
bookkeeping in XLA between them) costs 0.70 ms at 3,000 worlds where MuJoCo Warp's own step costs 0.46: the
difference is XLA's small kernels between the calls (~80 per step) and the GPU waiting while the host drives
each call (results/bench/2026-12-24-step-anatomy.md). Here the controller (:func:`rollout.policy`: sensors,
inputs, normalisation, outputs, roles, motor emulation, fall and feet tests), the ODE slip force
(:func:`rollout.slip_friction`) and the outcome's bookkeeping (``make_evaluate``'s ``advance``) are Warp kernels
launched between MuJoCo Warp's two step halves (:func:`backend.warp_step_halves`), ``chunk_steps`` steps per call,
one CUDA graph per chunk.

They compute what the JAX functions compute, in float32 (tests/test_warp.py holds them to the split step on Warp's
CPU backend: within 1e-9 m over 10 steps); the JAX functions stay the reference and the only path of every other
backend. On a GPU the split step's controller products run at ``sim.matmul``'s precision (TF32 by default), these
kernels' at float32, so there the chunk step is the split step at ``sim.matmul = "float32"`` (a physics option:
the protocol's stored conditions, at TF32, keep the split step). The per-world state crosses the call as one
float32 block per world (:class:`Slots`, with the scratch between the kernels); the step's actuator gains as two
per-world parameter arrays the kernels write (the model's own stay untouched).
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
_WIDEST = genotype.Layout(lateral=True)  # the scratch slots hold the most sensors and outputs of any body
_FIXED = ("stance_left", "foot_l", "foot_r", "prev_body", "prev_thigh_l", "prev_thigh_r", "prev_interleg",
          "fallen", "t", "done", "fitness", "fell", "nonfinite", "steps", "foot_steps")


@dataclass(frozen=True)
class Slots:
    """Where each quantity of a world's state lives in its float32 block (ints and flags as exact floats)."""

    nv: int
    n_controllers: int
    n_inputs: int
    n_points: int = 0  # the slip force's contact points (0 without it)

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
    def x(self) -> int:  # this step's sensor inputs (17: the lateral body's), scratch between the kernels
        return self.weights + self.n_controllers * self.n_inputs

    @property
    def y(self) -> int:  # this step's controller outputs (7), scratch
        return self.x + _WIDEST.n_sensors

    @property
    def points(self) -> int:  # each contact point's slip force f and r x f (6), scratch
        return self.y + _WIDEST.n_controllers

    @property
    def size(self) -> int:
        return self.points + 6 * self.n_points


def initial_block(slots: Slots, weights: Any) -> Any:
    """(N, slots.size) float32: every world's state before its first step (``controller.initial_state``, the
    outcome of a world that has not lived) with its (N, C, I) weights (the scratch slots zero)."""
    import jax
    import jax.numpy as jnp

    n = weights.shape[0]
    with jax.ensure_compile_time_eval():  # constants, also inside the program's trace
        cs = ctl.initial_state(nv=slots.nv)
    fixed = np.zeros(len(_FIXED), np.float32)
    fixed[[slots.stance_left, slots.foot_l, slots.foot_r, slots.prev_body, slots.prev_thigh_l, slots.prev_thigh_r,
           slots.prev_interleg]] = np.concatenate([np.atleast_1d(np.asarray(x, np.float32)) for x in (
               cs.stance_left, cs.feet, cs.prev_body, cs.prev_thigh, cs.prev_interleg)])
    fixed[slots.fitness] = -np.inf
    head = jnp.broadcast_to(jnp.asarray(np.concatenate([fixed, np.asarray(cs.prev_qvel, np.float32)])),
                            (n, slots.weights))
    return jnp.concatenate([head, jnp.reshape(weights, (n, -1)).astype(jnp.float32),
                            jnp.zeros((n, slots.size - slots.x), jnp.float32)], axis=1)


def outcome_of(slots: Slots, block: Any):
    """The rollout's :class:`~mjx_biped.physics.rollout.Outcome` from the worlds' state blocks."""
    import jax.numpy as jnp

    from .rollout import Outcome

    return Outcome(fitness=block[:, slots.fitness], fell=block[:, slots.fell] > 0.5,
                   nonfinite=block[:, slots.nonfinite] > 0.5, steps=block[:, slots.steps].astype(jnp.int32),
                   foot_steps=block[:, slots.foot_steps].astype(jnp.int32))


@functools.cache
def _kernels():
    """The step's kernels (built once per process: Warp compiles a module per kernel set). Each runs over the worlds
    and, where a world's work is a sum or a set of independent rows, over its controllers, joints, contact points or
    dofs too: a GPU thread per world alone would walk ~1,300 dependent memory reads for the slip force (41 contact
    points x 16 dofs, twice), which a first version did, 2.3 against 0.70 ms per step at 3,000 worlds on one H100
    (results/gpu/2026-12-25-h100-s27/). No adjoint kernels (``enable_backward=False``, as MuJoCo Warp's own): the
    step is never differentiated, and Warp would build them by default (on this CPU 5.3 against 3.8 s)."""
    import warp as wp
    from mujoco.mjx.third_party.mujoco_warp._src.types import vec10

    # the state block's slots (Slots), as the kernels' constants
    (STANCE, FOOT_L, FOOT_R, PREV_BODY, PREV_TH_L, PREV_TH_R, PREV_IL, FALLEN, T, DONE, FITNESS, FELL, NONFINITE,
     STEPS, FOOT_STEPS) = range(len(_FIXED))
    UB, IL = genotype.UB, genotype.IL
    ODE_PI = ctl.ODE_PI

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

    @wp.kernel(enable_backward=False)
    def sense(
        qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float), xquat: wp.array2d(dtype=wp.quat),
        xpos: wp.array2d(dtype=wp.vec3), site_xpos: wp.array2d(dtype=wp.vec3),
        geom_xpos: wp.array2d(dtype=wp.vec3), geom_xmat: wp.array2d(dtype=wp.mat33), geom_size: wp.array2d(dtype=wp.vec3),
        jnt_qpos: wp.array(dtype=int), jnt_dof: wp.array(dtype=int),
        bodies: wp.array(dtype=int),       # torso, thigh L, thigh R, foot L, foot R
        sites: wp.array(dtype=int),        # pelvis, knee L, knee R
        fall_geoms: wp.array(dtype=int), foot_geoms: wp.array(dtype=int),
        dt: float, foot_level: float, s_x: int, block: wp.array2d(dtype=float),
    ):
        """Sensors at q_t (rollout.sensors), roles (controller.assign_roles), the inputs and the controller's memory
        (controller.inputs), the fall test and the feet (rollout.policy, rollout.feet_touching)."""
        w = wp.tid()
        wm = w % geom_size.shape[0]
        torso = bodies[0]
        body = signed_pitch(xquat[w, torso], xpos[w, torso][0], site_xpos[w, sites[0]][0])
        th_l = signed_pitch(xquat[w, bodies[1]], xpos[w, bodies[1]][0], site_xpos[w, sites[1]][0])
        th_r = signed_pitch(xquat[w, bodies[2]], xpos[w, bodies[2]][0], site_xpos[w, sites[2]][0])
        feet_l = block[w, FOOT_L] > 0.5  # the previous step's
        feet_r = block[w, FOOT_R] > 0.5
        left = bool(block[w, STANCE] > 0.5)
        if feet_l and feet_r:
            left = xpos[w, bodies[3]][0] <= xpos[w, bodies[4]][0]
        elif feet_l:
            left = True
        elif feet_r:
            left = False
        st = int(1)
        th_st = float(th_r)
        th_sw = float(th_l)
        prev_th_st = float(block[w, PREV_TH_R])
        if left:
            st = 0
            th_st = th_l
            th_sw = th_r
            prev_th_st = block[w, PREV_TH_L]
        sw = 1 - st
        interleg = wp.abs(th_sw - th_st)  # A30
        block[w, s_x + 0] = body
        block[w, s_x + 1] = (body - block[w, PREV_BODY]) / dt
        block[w, s_x + 2] = th_st
        block[w, s_x + 3] = (th_st - prev_th_st) / dt
        block[w, s_x + 4] = interleg
        block[w, s_x + 5] = (interleg - block[w, PREV_IL]) / dt
        block[w, s_x + 6] = qpos[w, jnt_qpos[2 + st]]
        block[w, s_x + 7] = qvel[w, jnt_dof[2 + st]]
        block[w, s_x + 8] = qpos[w, jnt_qpos[2 + sw]]
        block[w, s_x + 9] = qvel[w, jnt_dof[2 + sw]]
        block[w, s_x + 10] = 2.0 * ODE_PI - qpos[w, jnt_qpos[4 + st]]  # A8
        block[w, s_x + 11] = qvel[w, jnt_dof[4 + st]]
        block[w, s_x + 12] = qpos[w, jnt_qpos[4 + sw]]
        block[w, s_x + 13] = qvel[w, jnt_dof[4 + sw]]
        block[w, s_x + 14] = wp.where(feet_l and feet_r, 1.0, 0.0)
        if jnt_qpos.shape[0] > 6:  # the lateral body's hip roll
            block[w, s_x + 15] = qpos[w, jnt_qpos[6]]
            block[w, s_x + 16] = qvel[w, jnt_dof[6]]
        fallen = bool(False)
        for k in range(fall_geoms.shape[0]):
            fg = fall_geoms[k]
            if below(geom_xpos[w, fg], geom_xmat[w, fg], geom_size[wm, fg], 0.0):
                fallen = True
        fl, fr = foot_geoms[0], foot_geoms[1]
        block[w, FOOT_L] = wp.where(below(geom_xpos[w, fl], geom_xmat[w, fl], geom_size[wm, fl], foot_level), 1.0, 0.0)
        block[w, FOOT_R] = wp.where(below(geom_xpos[w, fr], geom_xmat[w, fr], geom_size[wm, fr], foot_level), 1.0, 0.0)
        block[w, STANCE] = wp.where(left, 1.0, 0.0)
        block[w, PREV_BODY] = body
        block[w, PREV_TH_L + st] = th_st
        block[w, PREV_IL] = interleg
        block[w, FALLEN] = wp.where(fallen, 1.0, 0.0)

    @wp.kernel(enable_backward=False)
    def outputs(
        mask: wp.array2d(dtype=float), pd: wp.array2d(dtype=float), fixed_scale: wp.array(dtype=float),
        n_sensors: int, minmax: int, s_x: int, s_y: int, s_weights: int, block: wp.array2d(dtype=float),
    ):
        """One controller's output (controller.normalise, controller.outputs)."""
        w, c = wp.tid()
        n_in = n_sensors + 4
        p = pd[c, 0]
        dd = pd[c, 1]
        lo = float(wp.min(wp.min(p, dd), 1.0))
        hi = float(wp.max(wp.max(p, dd), 1.0))
        for i in range(n_sensors):
            lo = wp.min(lo, block[w, s_x + i])
            hi = wp.max(hi, block[w, s_x + i])
        acc = float(0.0)
        for i in range(n_in):
            v = float(1.0)  # the bias and sigma inputs
            if i < n_sensors:
                if minmax != 0:
                    v = 2.0 * (block[w, s_x + i] - lo) / (hi - lo) - 1.0
                else:
                    v = block[w, s_x + i] / fixed_scale[i]
            elif i < n_sensors + 2:
                gain_in = float(p)
                if i == n_sensors + 1:
                    gain_in = dd
                if minmax != 0:
                    v = 2.0 * (gain_in - lo) / (hi - lo) - 1.0
                else:
                    v = 0.0
            acc += block[w, s_weights + c * n_in + i] * mask[c, i] * v
        block[w, s_y + c] = acc

    @wp.kernel(enable_backward=False)
    def motor(
        qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float), dof_invweight0: wp.array2d(dtype=float),
        jnt_range: wp.array2d(dtype=wp.vec2), jnt_qpos: wp.array(dtype=int), jnt_dof: wp.array(dtype=int),
        jnt_id: wp.array(dtype=int), at_stop: int, dt: float, motor_cfm: float, force_gain: float, force_min: float,
        force_max: float, speed: float, s_y: int, block: wp.array2d(dtype=float),
        ctrl: wp.array2d(dtype=float), gainprm: wp.array2d(dtype=vec10), biasprm: wp.array2d(dtype=vec10),
    ):
        """One joint's command (controller.joint_commands) and motor (controller.motor); joints in JOINTS order."""
        w, j = wp.tid()
        y_ub = block[w, s_y + UB]
        y_il = block[w, s_y + IL]
        role = int(j)
        if block[w, STANCE] < 0.5 and j < 6:
            role = j + 1 - 2 * (j % 2)  # the right leg takes the stance slot
        target = float(0.0)
        fmax = float(0.0)
        if role < 2:  # the hips share u (A9): -S u on the stance hip, +S u on the swing hip
            u = y_ub - 0.5 * y_il
            target = speed * u
            if role == 0:
                target = -speed * u
            fmax = 0.5 * (wp.clamp(force_gain * wp.abs(y_ub), force_min, force_max)
                          + wp.clamp(force_gain * wp.abs(y_il), force_min, force_max))
        else:  # knees, ankles (STK, SWK, STA, SWA = roles 2-5) and the lateral hip (6)
            y = block[w, s_y + role]
            target = speed * y
            fmax = wp.clamp(force_gain * wp.abs(y), force_min, force_max)
        dof = jnt_dof[j]
        lam = (target - qvel[w, dof]) / (motor_cfm + dt * dof_invweight0[w % dof_invweight0.shape[0], dof])
        sat = bool(wp.abs(lam) > fmax)
        out = float(target)
        if sat:
            out = sgn(lam) * fmax
        if at_stop != 0:  # ODE's limit test at q_t
            q = qpos[w, jnt_qpos[j]]
            rng = jnt_range[w % jnt_range.shape[0], jnt_id[j]]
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
        kv = 1.0 / motor_cfm
        gp[0] = wp.where(sat, 1.0, kv)
        bp[2] = wp.where(sat, 0.0, -kv)
        gainprm[w, j] = gp
        biasprm[w, j] = bp

    @wp.kernel(enable_backward=False)
    def slip_points(
        qvel: wp.array2d(dtype=float), geom_xpos: wp.array2d(dtype=wp.vec3), geom_size: wp.array2d(dtype=wp.vec3),
        geom_friction: wp.array2d(dtype=wp.vec3), cdof: wp.array2d(dtype=wp.spatial_vector),
        subtree_com: wp.array2d(dtype=wp.vec3), contact_geoms: wp.array(dtype=int), contact_dofs: wp.array2d(dtype=float),
        root: int, dt: float, ode_erp: float, ode_cfm: float, slip_coef: float, s_prev_qvel: int, s_points: int,
        block: wp.array2d(dtype=float),
    ):
        """One contact point's slip force and its moment arm (rollout.slip_friction), from the previous step's
        velocities; kept as the force f and r x f for :func:`slip_dofs`."""
        w, k = wp.tid()
        g = contact_geoms[k]
        pt = geom_xpos[w, g] - wp.vec3(0.0, 0.0, geom_size[w % geom_size.shape[0], g][0])
        depth = -pt[2]
        ang = wp.vec3(0.0)
        lin = wp.vec3(0.0)
        for j in range(qvel.shape[1]):
            mj = contact_dofs[k, j]
            if mj != 0.0:
                a = mj * (2.0 * qvel[w, j] - block[w, s_prev_qvel + j])
                cd = cdof[w, j]
                ang += a * wp.vec3(cd[0], cd[1], cd[2])
                lin += a * wp.vec3(cd[3], cd[4], cd[5])
        r = pt - subtree_com[w, root]
        vp = lin + wp.cross(ang, r)
        normal = wp.max(0.0, (ode_erp / dt * depth - vp[2]) / ode_cfm)
        cap = float(0.0)
        if depth > 0.0:
            cap = geom_friction[w % geom_friction.shape[0], g][0] * normal
        f = wp.vec3(wp.clamp(-vp[0] / slip_coef, -cap, cap), wp.clamp(-vp[1] / slip_coef, -cap, cap), 0.0)
        tq = wp.cross(r, f)
        base = s_points + 6 * k
        for i in range(3):
            block[w, base + i] = f[i]
            block[w, base + 3 + i] = tq[i]

    @wp.kernel(enable_backward=False)
    def slip_dofs(
        qvel: wp.array2d(dtype=float), cdof: wp.array2d(dtype=wp.spatial_vector), contact_dofs: wp.array2d(dtype=float),
        slip: int, s_prev_qvel: int, s_points: int, block: wp.array2d(dtype=float),
        qfrc_applied: wp.array2d(dtype=float),
    ):
        """One dof's generalised slip force, J^T f summed over the contact points that move it; then the velocity
        the next step's slip force extrapolates from."""
        w, j = wp.tid()
        if slip != 0:
            cd = cdof[w, j]
            ang = wp.vec3(cd[0], cd[1], cd[2])
            lin = wp.vec3(cd[3], cd[4], cd[5])
            acc = float(0.0)
            for k in range(contact_dofs.shape[0]):
                mj = contact_dofs[k, j]
                if mj != 0.0:
                    base = s_points + 6 * k
                    f = wp.vec3(block[w, base], block[w, base + 1], block[w, base + 2])
                    tq = wp.vec3(block[w, base + 3], block[w, base + 4], block[w, base + 5])
                    acc += mj * (wp.dot(f, lin) + wp.dot(tq, ang))
            qfrc_applied[w, j] = acc
        block[w, s_prev_qvel + j] = qvel[w, j]

    @wp.kernel(enable_backward=False)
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

    return sense, outputs, motor, slip_points, slip_dofs, bookkeep


def _statics(idx: Indices, cfg: ExperimentConfig, device: Any) -> dict:
    """The kernels' constant index arrays, copied from NumPy (made once per device, through
    :func:`backend.outside_capture`: a copy recorded into a graph would be repeated from freed host memory)."""
    import warp as wp

    layout = genotype.layout_of(cfg)
    ints = lambda a: wp.array(np.asarray(a, np.int32).ravel(), dtype=int, device=device)
    floats = lambda a: wp.array(np.asarray(a, np.float32), dtype=float, device=device, ndim=np.ndim(a))
    dofs = np.asarray(idx.contact_dofs, np.float32) if cfg.sim.slip_force else np.zeros((0, 0), np.float32)
    return {"jnt_qpos": ints(idx.jnt_qpos), "jnt_dof": ints(idx.jnt_dof), "jnt_id": ints(idx.jnt_id),
            "bodies": ints([idx.torso_body, *idx.thigh_body, *idx.foot_body]),
            "sites": ints([idx.pelvis_site, *idx.knee_site]), "fall": ints(idx.fall_geoms),
            "feet": ints(idx.foot_geoms),
            "points": ints(idx.contact_geoms if cfg.sim.slip_force else np.zeros(0, np.int32)),
            "dofs": floats(dofs.reshape(len(dofs), -1) if dofs.size else np.zeros((0, 1), np.float32)),
            "mask": floats(layout.mask()), "pd": floats(ctl.gain_inputs(layout)),
            "fixed_scale": floats(ctl._fixed_scale(layout.n_sensors))}


def chunk_body(idx: Indices, cfg: ExperimentConfig, nv: int, n_steps_call: int, n_steps: int,
               own_hip_block: bool = False) -> Callable:
    """``body(m, d, block, gainprm, biasprm)``: ``n_steps_call`` whole steps of MuJoCo Warp (its step cut where
    the controller acts: :func:`backend.warp_step_halves`' halves) with the kernels between and after."""
    import warp as wp

    from . import backend

    first, second = backend.warp_step_bodies()
    sense, outputs, motor, slip_points, slip_dofs, bookkeep = _kernels()
    layout = genotype.layout_of(cfg)
    c, sim = cfg.controller, cfg.sim
    n_points = len(idx.contact_geoms) if sim.slip_force else 0
    slots = Slots(nv=nv, n_controllers=layout.n_controllers, n_inputs=layout.n_inputs, n_points=n_points)
    cache: dict = {}
    hip = wp.vec3(*np.asarray(idx.hip_block_L, np.float32))
    hip_body = idx.hip_block_body if own_hip_block else -1
    n_joints = len(idx.jnt_qpos)

    def body(m, d, block, gainprm, biasprm):
        key = str(block.device)
        if key not in cache:  # on a GPU this first run is a graph capture: the constants are made outside it
            cache[key] = backend.outside_capture(block.device, lambda: _statics(idx, cfg, block.device))
        a, s, n = cache[key], slots, d.nworld
        m_t = dataclasses.replace(m, actuator_gainprm=gainprm, actuator_biasprm=biasprm)
        for _ in range(n_steps_call):
            first(m, d)
            wp.launch(sense, dim=n, inputs=[
                d.qpos, d.qvel, d.xquat, d.xpos, d.site_xpos, d.geom_xpos, d.geom_xmat, m.geom_size, a["jnt_qpos"],
                a["jnt_dof"], a["bodies"], a["sites"], a["fall"], a["feet"], sim.timestep, float(idx.foot_level),
                s.x, block])
            wp.launch(outputs, dim=(n, layout.n_controllers), inputs=[
                a["mask"], a["pd"], a["fixed_scale"], layout.n_sensors, int(c.normalisation == "minmax"), s.x, s.y,
                s.weights, block])
            wp.launch(motor, dim=(n, n_joints), inputs=[
                d.qpos, d.qvel, m.dof_invweight0, m.jnt_range, a["jnt_qpos"], a["jnt_dof"], a["jnt_id"],
                int(c.at_stop == "ode"), sim.timestep, c.motor_cfm, c.force_gain, c.force_min, c.force_max, c.speed,
                s.y, block, d.ctrl, gainprm, biasprm])
            if n_points:
                wp.launch(slip_points, dim=(n, n_points), inputs=[
                    d.qvel, d.geom_xpos, m.geom_size, m.geom_friction, d.cdof, d.subtree_com, a["points"], a["dofs"],
                    idx.root_body, sim.timestep, sim.ode_erp, sim.ode_cfm, sim.slip, s.prev_qvel, s.points, block])
            wp.launch(slip_dofs, dim=(n, nv), inputs=[
                d.qvel, d.cdof, a["dofs"], int(n_points > 0), s.prev_qvel, s.points, block, d.qfrc_applied])
            second(m_t, d)
            wp.launch(bookkeep, dim=n, inputs=[d.qpos, d.qvel, m.body_pos, hip, hip_body, n_steps, block])

    body.slots = slots
    return body
