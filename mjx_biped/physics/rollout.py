"""One vmapped, jitted MJX episode for a whole batch of worlds (runs x population).

Per-step order follows the original code's loop:
roles from the previous step's foot contacts -> inputs at q_t -> controller outputs -> motor
targets -> collide at q_t (feet flags, fall test) -> integrate -> done checks.
``mjx.step`` collides at q_t before integrating, so contacts read after it describe q_t.

The episode runs as a ``lax.while_loop`` over ``chunk_steps``-long ``lax.scan`` chunks and stops
as soon as every world is done (early exit). The model may carry per-world fields (the leg-length
gene): pass ``model_axes``, an in_axes prefix tree with 0 on batched leaves and None elsewhere.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from .. import genotype
from ..config import ExperimentConfig
from . import backend
from . import controller as ctl
from . import terrain
from .model import Indices


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Outcome:
    """Per-world episode result."""

    fitness: jax.Array    # forward x of the left hip block at done; -inf if non-finite
    fell: jax.Array       # bool: ended by the fall rule
    nonfinite: jax.Array  # bool: ended by a non-finite state
    steps: jax.Array      # int32: physics steps lived
    foot_steps: jax.Array  # int32: steps lived with a foot on the floor (the original's foot share)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class _Carry:
    data: Any
    cs: ctl.ControllerState
    done: jax.Array
    out: Outcome
    t: jax.Array
    overflow: jax.Array  # bool: MJX-Warp's shared contact or constraint buffer overflowed at some step


class BufferOverflowError(RuntimeError):
    """MJX-Warp dropped contacts or constraint rows: the episode's physics is not the model's."""


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Kinematics:
    """The fields of MuJoCo data that :func:`policy` and :func:`slip_friction` read (for native
    replays: after ``mj_kinematics`` and ``mj_comPos``)."""

    qpos: jax.Array
    qvel: jax.Array
    xquat: jax.Array
    xpos: jax.Array
    site_xpos: jax.Array
    geom_xpos: jax.Array
    geom_xmat: jax.Array
    cdof: jax.Array         # (slip_friction) MuJoCo's com_pos stage: dof motion axes ...
    subtree_com: jax.Array  # ... about the root's subtree centre of mass

    @classmethod
    def of(cls, d) -> "Kinematics":
        return cls(*(jnp.asarray(getattr(d, f)) for f in cls.__dataclass_fields__))


def _rotate(q: jax.Array, v: jax.Array) -> jax.Array:
    """Rotate vector v by unit quaternion q = (w, x, y, z)."""
    w, u = q[0], q[1:]
    return v + 2.0 * jnp.cross(u, jnp.cross(u, v) + w * v)


def hip_block_x(qpos: jax.Array, idx: Indices, point: jax.Array | None = None) -> jax.Array:
    """World x of the left hip-block centre, the code's fitness point (A21): ``point`` in the root frame (a
    world's own, where a body gene moves it; default ``idx.hip_block_L``)."""
    p = jnp.asarray(idx.hip_block_L if point is None else point, qpos.dtype)
    return qpos[0] + _rotate(qpos[3:7], p)[0]


def sensors(d: mjx.Data, cs: ctl.ControllerState, idx: Indices) -> ctl.Sensors:
    """Read the controller's raw sensors from kinematics at q_t."""
    thighs = jnp.asarray(idx.thigh_body)
    q = d.qpos[jnp.asarray(idx.jnt_qpos)]
    v = d.qvel[jnp.asarray(idx.jnt_dof)]
    body = ctl.signed_pitch(d.xquat[idx.torso_body], d.xpos[idx.torso_body, 0], d.site_xpos[idx.pelvis_site, 0])
    thigh = jax.vmap(ctl.signed_pitch)(d.xquat[thighs], d.xpos[thighs, 0], d.site_xpos[jnp.asarray(idx.knee_site), 0])
    return ctl.Sensors(
        body_angle=body, thigh_angle=thigh,
        knee=q[2:4], knee_rate=v[2:4], ankle=q[4:6], ankle_rate=v[4:6],
        feet=cs.feet, foot_x=d.xpos[jnp.asarray(idx.foot_body), 0],
        roll=q[6] if idx.lateral else None, roll_rate=v[6] if idx.lateral else None,
    )


def touching(geom_xpos: jax.Array, geom_xmat: jax.Array, half_size: jax.Array, level: float = 0.0) -> jax.Array:
    """Whether each box's lowest corner is below ``level`` (the floor plane z = 0 by default).

    This is exactly when MuJoCo's (and ODE's) box-plane collider reports a contact, so it
    replaces floor contacts for the fall bodies at no collision cost. A box that touches the floor
    through spheres of radius r at its corners (model._corner_points) has a contact when a corner
    is below r: ``level = r``.
    """
    reach = jnp.sum(jnp.abs(geom_xmat[:, 2, :]) * half_size, axis=-1)
    return geom_xpos[:, 2] - reach < level


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float32)


def touching_terrain(geom_xpos: jax.Array, geom_xmat: jax.Array, half_size: jax.Array, hfield: jax.Array,
                     grid: terrain.Grid, level: float = 0.0) -> jax.Array:
    """Whether any corner of each box is below the rough ground beneath it (or off the field).

    The height-field analogue of :func:`touching`: exact for a corner resting on a face of the
    triangulated surface; a box edge across a ridge with every corner above it is missed.
    """
    local = jnp.asarray(_CORNERS, half_size.dtype)[None] * half_size[:, None, :]   # (boxes, 8, 3)
    corners = geom_xpos[:, None, :] + jnp.einsum("gij,gcj->gci", geom_xmat, local)
    ground = terrain.height(hfield, grid, corners[..., 0], corners[..., 1])
    return jnp.any(corners[..., 2] < ground + level, axis=-1)


def feet_touching(d: Any, idx: Indices, foot_half: jax.Array, hfield: jax.Array | None = None) -> jax.Array:
    """(2,) bool: foot L / R below the ground at q_t, from kinematics alone.

    On flat ground this is exactly when the colliders report a penetrating foot contact
    (:meth:`backend.Physics.foot_contacts`; ``idx.foot_level``: the corner points' radius), so an
    implementation whose contacts are not per world (MJX-Warp keeps one buffer for all worlds) reads
    the feet this way.
    """
    feet = jnp.asarray(idx.foot_geoms)
    xmat = jnp.reshape(d.geom_xmat, (-1, 3, 3))[feet]
    if idx.grid is None:
        return touching(d.geom_xpos[feet], xmat, foot_half, idx.foot_level)
    return touching_terrain(d.geom_xpos[feet], xmat, foot_half, hfield, idx.grid, idx.foot_level)


def policy(d: Any, cs: ctl.ControllerState, weights: jax.Array, invweight: jax.Array, geom_half: jax.Array,
           idx: Indices, cfg: ExperimentConfig, hfield: jax.Array | None = None, jnt_range: jax.Array | None = None):
    """Controller, motor emulation and fall test for one world at q_t.

    ``d`` is anything with MuJoCo's kinematic fields at q_t (an ``mjx.Data`` after
    ``mjx.kinematics``, or native ``MjData`` arrays), so MJX and the native reference share it.
    ``hfield`` is the world's height-field data on rough ground (``idx.grid``); ``jnt_range`` the
    actuated joints' stops where they are the world's own (a tuck gene), else ``idx.jnt_range``.
    Returns (ctrl, gain, bias_velocity, controller state, fallen).
    """
    c = cfg.controller
    dt = cfg.sim.timestep
    layout = genotype.layout_of(cfg)
    x, cs = ctl.inputs(sensors(d, cs, idx), cs, dt)
    y = ctl.outputs(weights, ctl.normalise(x, c.normalisation, layout), layout)
    target, fmax = ctl.joint_commands(y, cs.stance_left, c)
    qvel = d.qvel[jnp.asarray(idx.jnt_dof)]
    stop = None
    if c.at_stop == "ode":  # ODE's limit test at q_t (hinge.cpp: angle <= lo or >= hi)
        q, rng = d.qpos[jnp.asarray(idx.jnt_qpos)], jnp.asarray(idx.jnt_range if jnt_range is None else jnt_range,
                                                                 d.qpos.dtype)
        stop = jnp.where(q >= rng[:, 1], 1, jnp.where(q <= rng[:, 0], -1, 0))
    ctrl, gain, bias = ctl.motor(target, qvel, fmax, invweight, c.motor_cfm, dt, stop)
    fall = jnp.asarray(idx.fall_geoms)
    geom_xmat = jnp.reshape(d.geom_xmat, (-1, 3, 3))
    if idx.grid is None:
        fallen = jnp.any(touching(d.geom_xpos[fall], geom_xmat[fall], geom_half))
    else:
        fallen = jnp.any(touching_terrain(d.geom_xpos[fall], geom_xmat[fall], geom_half, hfield, idx.grid))
    return ctrl, gain, bias, cs, fallen


def slip_friction(d: Any, prev_qvel: jax.Array, geom_size: jax.Array, idx: Indices,
                  cfg: ExperimentConfig, hfield: jax.Array | None = None, mu: jax.Array | None = None) -> jax.Array:
    """ODE's force-dependent-slip friction at q_t as generalised forces (nv,) (sim.friction_model =
    "ode_slip"), for MJX and the native replay alike.

    ODE's contact joint (mode dContactSlip1|2, Approx1) has two friction rows per contact point,
    world x and y, each with CFM = slip: J v_new = -slip f, i.e. a viscous force f = -v_t/slip on the
    point's end-of-step tangential velocity, capped at mu times the point's normal force. The points
    are the contact geoms' lowest points: with the ODE contact models those are the boxes' corner
    points (model._corner_points: ODE's box-plane points) and the sphere attachments. The end-of-step
    velocity is extrapolated from the last two steps, v_t + (v_t - v_{t-1}), so the force acts on the
    motion this step makes (an unextrapolated, explicit force lags one step and lets the walkers go
    15-30 % farther than ODE; docs/physics-fidelity.md). The normal force for the cap is ODE's
    normal row at that velocity, max(0, (ERP depth/h - v_z)/CFM); the normal rows themselves are
    MuJoCo's (model.ode_rows). ``d`` has kinematics and com_pos at q_t (MJX data after
    ``fwd_position``, or :class:`Kinematics`); ``geom_size`` is the contact geoms' sizes (per world
    with a leg gene). On rough ground (``hfield``, ``idx.grid``) a point's depth is below the local
    ground height and its friction stays horizontal (the original has no rough ground; the solver's
    normal rows use the true surface normals). ``mu``: the contact geoms' friction coefficients, (G,)
    (the model's ``geom_friction``, per world when conditions of different ``sim.friction`` batch
    together); default ``sim.friction``.
    """
    s = cfg.sim
    g = jnp.asarray(idx.contact_geoms)
    pts = d.geom_xpos[g] - geom_size[:, :1] * jnp.array([0.0, 0.0, 1.0], d.geom_xpos.dtype)   # (G, 3)
    if idx.grid is None:
        depth = -pts[:, 2]
    else:
        ground = terrain.height(hfield, idx.grid, pts[:, 0], pts[:, 1])
        depth = jnp.where(jnp.isfinite(ground), ground, -jnp.inf) - pts[:, 2]  # off the field: no ground
    # Velocities of the points: v_p = v + w x (p - c) from the body twists (cdof is [w, v] at c).
    qvel = 2.0 * d.qvel - prev_qvel
    mask = jnp.asarray(idx.contact_dofs, qvel.dtype)
    twist = (mask * qvel) @ d.cdof                                                   # (G, 6)
    r = pts - d.subtree_com[idx.root_body]
    vp = twist[:, 3:] + jnp.cross(twist[:, :3], r)
    normal = jnp.maximum(0.0, (s.ode_erp / s.timestep * depth - vp[:, 2]) / s.ode_cfm)
    cap = (s.friction if mu is None else mu) * normal * (depth > 0)
    f_t = jnp.clip(-vp[:, :2] / s.slip, -cap[:, None], cap[:, None])
    f = jnp.concatenate([f_t, jnp.zeros_like(f_t[:, :1])], axis=-1)                  # (G, 3)
    # J^T f: dof j of a moving body gets its axis' linear part . force + angular part . torque.
    per_geom = f @ d.cdof[:, 3:].T + jnp.cross(r, f) @ d.cdof[:, :3].T                # (G, nv)
    return jnp.sum(mask * per_geom, axis=0)


def world_step(m: mjx.Model, d: mjx.Data, cs: ctl.ControllerState, weights: jax.Array, idx: Indices,
               cfg: ExperimentConfig) -> tuple[mjx.Data, ctl.ControllerState, jax.Array]:
    """Advance one world by one physics step. Returns (data, controller state, fallen at q_t).

    The controller reads the world at q_t between the backend's position stage and the rest of
    its step (:class:`~mjx_biped.physics.backend.Physics`); the ODE slip force is applied in between.
    ``d`` comes from the backend's ``start`` or from the step before (with ``sim.warp_step = "merged"``
    its position stage is then done already; with ``"split"`` the position stage is the first half of
    MuJoCo Warp's own step, and the rest of the step its second).
    """
    phys = backend.of(cfg)
    d = phys.position(m, d)
    qvel = d.qvel
    dof, fall = jnp.asarray(idx.jnt_dof), jnp.asarray(idx.fall_geoms)
    hfield = m.hfield_data if idx.grid is not None else None
    stops = m.jnt_range[jnp.asarray(idx.jnt_id)] if genotype.tucked(cfg) else None  # a tuck moves them per world
    ctrl, gain, bias, cs, fallen = policy(d, cs, weights, m.dof_invweight0[dof], m.geom_size[fall], idx, cfg, hfield,
                                          stops)
    if not phys.contacts_per_world:
        feet = feet_touching(d, idx, m.geom_size[jnp.asarray(idx.foot_geoms)], hfield)
    # Per-step actuator switch between implicit servo and pure motor (controller.motor); the gains
    # enter only the actuation and the implicit integration, after the position stage.
    m_t = m.replace(actuator_gainprm=m.actuator_gainprm.at[:, 0].set(gain),
                    actuator_biasprm=m.actuator_biasprm.at[:, 2].set(bias))
    if cfg.sim.dampers == "solver":  # a servo's damper kv = -bias as armature h kv (its force explicit)
        m_t = m_t.replace(dof_armature=m.dof_armature.at[dof].add(-bias * cfg.sim.timestep))
    d = d.replace(ctrl=ctrl.astype(d.ctrl.dtype))
    if phys.slip:
        contact = jnp.asarray(idx.contact_geoms)
        d = d.replace(qfrc_applied=slip_friction(d, cs.prev_qvel, m.geom_size[contact], idx, cfg, hfield,
                                                 m.geom_friction[contact, 0]).astype(qvel.dtype))
    d = phys.finish(m_t, d)
    if phys.contacts_per_world:
        feet = phys.foot_contacts(d, jnp.asarray(idx.foot_contacts))  # the step collided at q_t
    cs = dataclasses.replace(cs, feet=feet, prev_qvel=qvel.astype(cs.prev_qvel.dtype))
    return d, cs, fallen


# What building the rollout's program costs, measured on a 2-core CPU (XLA's default optimisation): about a minute
# for the default physics (results/cpu/test-suite-times.md: the quick run's generation 0, 60 s), and far more for
# the physics options whose ODE rows and welds are more constraint rows and joints in every step's graph
# (issue 48's figures: body.welds = "ode_3d" over 400 s for 8 worlds; the others 130-150 s). On a GPU: 1-2 min.
SLOW_COMPILES = {("welds", "ode_3d"): "7 min or more", ("welds", "ode"): "2-3 min",
                 ("joint_compliance", "ode_rows"): "2-3 min", ("joint_compliance", "ode_3d"): "2-3 min"}


def compile_cost(cfg: ExperimentConfig, platform: str | None = None) -> str:
    """What building ``cfg``'s rollout costs on ``platform`` (default: jax.default_backend()), in words: the compile
    line says it, so that a wait of minutes is expected (and stopped with Ctrl-C at once: runtime.interruptible)."""
    if (platform or jax.default_backend()) != "cpu":
        return "building it takes 1-2 min on a GPU"
    slow = [(f"body.{k} = {v!r}", t) for (k, v), t in SLOW_COMPILES.items() if getattr(cfg.body, k) == v]
    if not slow:
        return "building it takes about 1 min on a 2-core CPU"
    return "building it takes " + "; ".join(f"{t} on a 2-core CPU with {o}" for o, t in slow)


def first_data(phys: backend.Physics, batch_data: Callable, m: mjx.Model, data0: mjx.Data, n: int,
               model_axes: Any = None) -> mjx.Data:
    """``n`` worlds' data before their first step (inside jit): ``data0`` batched (``phys.data_batcher``), each
    world at its own start pose where qpos0 travels per world (``model_axes``), then the backend's ``start``
    (with ``sim.warp_step = "merged"`` the first position stage)."""
    d = batch_data(data0, n)
    if model_axes is not None and getattr(model_axes, "qpos0", None) == 0:
        d = d.replace(qpos=m.qpos0.astype(d.qpos.dtype))
    return jax.vmap(phys.start, in_axes=(model_axes, 0))(m, d)


def make_evaluate(cfg: ExperimentConfig, idx: Indices, model_axes: Any = None, early_exit: bool = True,
                  n_steps: int | None = None, mj_model: Any = None, body_map: Callable | None = None,
                  capacity: tuple[int, int] | None = None, unroll: int = 1) -> Callable:
    """Build ``evaluate(model, data0, weights[, genes]) -> Outcome`` (a jitted program; ``evaluate.lower``
    lowers it, ``evaluate.trace`` traces it).

    With MJX-Warp the program also tracks whether its contact or constraint buffer overflowed at
    any step (the counters run past their capacity when they do), and ``evaluate`` raises
    :class:`BufferOverflowError` instead of returning outcomes computed with dropped contacts.

    ``weights`` is (N, 6, 19); ``data0`` one world's initial :class:`mjx.Data` (broadcast to N).
    ``model_axes`` is the in_axes tree of ``model`` (None: every world shares one model).
    ``early_exit=False`` always runs the full lifetime (for benchmarks). ``mj_model`` (the compiled
    MjModel) is needed with ``sim.impl = "warp"`` (:meth:`backend.Physics.data_batcher`).
    ``body_map(model, genes) -> model`` (physics.body_genes.BodyMap.apply): every world's body from its
    (N, K) body genes, inside the program (``model_axes`` then describes the mapped model); ``qpos_offset``
    (N, nq) then shifts the mapped start poses. ``capacity``: MJX-Warp's per-world (contacts, constraint
    rows) (for benchmarks; default :func:`backend.warp_capacity`). ``unroll``: steps per iteration of the
    chunk's ``lax.scan`` (a speed lever for benchmarks: the same steps in the same order, fewer loop
    iterations for the host to drive; at least the chunk's length unrolls the whole chunk).
    """
    n_steps = cfg.n_steps if n_steps is None else n_steps
    chunk = min(cfg.sim.chunk_steps, n_steps)
    step = partial(world_step, idx=idx, cfg=cfg)
    vstep = jax.vmap(step, in_axes=(model_axes, 0, 0, 0))
    phys = backend.of(cfg)
    batch_data = phys.data_batcher(mj_model, capacity)
    own_hip_block = body_map is not None and getattr(model_axes, "body_pos", None) == 0 and idx.hip_block_body >= 0

    def advance(m, w, carry: _Carry, _):
        d, cs, fallen = vstep(m, carry.data, carry.cs, w)
        overflow = carry.overflow | phys.overflowed(d)
        live = ~carry.done
        if own_hip_block:  # each world's own hip block (a hip_width gene moves it)
            x = jax.vmap(lambda q, pos: hip_block_x(q, idx, pos[idx.hip_block_body]))(d.qpos, m.body_pos)
        else:
            x = jax.vmap(lambda q: hip_block_x(q, idx))(d.qpos)
        finite = jnp.all(jnp.isfinite(d.qpos), axis=1) & jnp.all(jnp.isfinite(d.qvel), axis=1)
        t = carry.t + 1
        ended = fallen | ~finite | (t >= n_steps)
        o = carry.out
        out = Outcome(
            fitness=jnp.where(live, jnp.where(finite, x, -jnp.inf), o.fitness),
            fell=jnp.where(live, fallen & finite, o.fell),
            nonfinite=jnp.where(live, ~finite, o.nonfinite),
            steps=jnp.where(live, t, o.steps),
            foot_steps=o.foot_steps + (live & jnp.any(cs.feet, axis=-1)).astype(jnp.int32),
        )
        return _Carry(d, cs, carry.done | ended, out, t, overflow), None

    @jax.jit
    def program(m: mjx.Model, data0: mjx.Data, weights: jax.Array, genes: jax.Array | None = None,
                qpos_offset: jax.Array | None = None) -> tuple[Outcome, jax.Array]:
        with jax.default_matmul_precision(cfg.sim.matmul_precision):  # sim.matmul: TF32 or float32 on a GPU
            return _program(m, data0, weights, genes, qpos_offset)

    if phys.chunk:  # sim.warp_step = "chunk": one Warp call per chunk, the per-step work in Warp kernels
        from . import warp_control

        body = warp_control.chunk_body(idx, cfg, nv=mj_model.nv, n_steps_call=chunk, n_steps=n_steps,
                                       own_hip_block=own_hip_block)
        call = jax.vmap(backend.warp_chunk_call(body, phys.kept), in_axes=(model_axes, 0, 0, 0, 0))
        slots = body.slots

    def _program_chunked(m, data0, weights):
        n = weights.shape[0]
        d = first_data(phys, batch_data, m, data0, n, model_axes)
        per_world = lambda x: x if x.ndim == 3 else jnp.broadcast_to(x, (n,) + x.shape)
        carry = (d, warp_control.initial_block(slots, weights), per_world(m.actuator_gainprm),
                 per_world(m.actuator_biasprm), jnp.array(False))

        def run_chunk(c):
            d, block, gain, bias, overflow = c
            d, (block, gain, bias) = call(m, d, block, gain, bias)
            return d, block, gain, bias, overflow | phys.overflowed(d)

        def more(c):
            block = c[1]
            return (block[0, slots.t] < n_steps) & (jnp.any(block[:, slots.done] < 0.5) | (not early_exit))

        end = jax.lax.while_loop(more, run_chunk, carry)
        return warp_control.outcome_of(slots, end[1]), end[4]

    def _program(m, data0, weights, genes, qpos_offset):
        n = weights.shape[0]
        if body_map is not None:
            m = body_map(m, genes)
            if qpos_offset is not None:  # perturbed start poses of the mapped bodies (robustness.fall_rate)
                m = m.tree_replace({"qpos0": m.qpos0 + qpos_offset.astype(m.qpos0.dtype)})
        if phys.chunk:
            return _program_chunked(m, data0, weights)
        batch = lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x))
        d = first_data(phys, batch_data, m, data0, n, model_axes)
        cs = jax.tree.map(batch, ctl.initial_state(nv=data0.qvel.shape[0]))
        out = Outcome(fitness=jnp.full(n, -jnp.inf, jnp.float32), fell=jnp.zeros(n, bool),
                      nonfinite=jnp.zeros(n, bool), steps=jnp.zeros(n, jnp.int32),
                      foot_steps=jnp.zeros(n, jnp.int32))
        carry = _Carry(d, cs, jnp.zeros(n, bool), out, jnp.array(0, jnp.int32), jnp.array(False))

        def run_chunk(c):
            return jax.lax.scan(partial(advance, m, weights), c, None, length=chunk, unroll=min(unroll, chunk))[0]

        def more(c):
            return (c.t < n_steps) & (jnp.any(~c.done) | (not early_exit))

        end = jax.lax.while_loop(more, run_chunk, carry)
        return end.out, end.overflow

    def evaluate(m: mjx.Model, data0: mjx.Data, weights: jax.Array, genes: jax.Array | None = None,
                 qpos_offset: jax.Array | None = None) -> Outcome:
        out, overflow = program(m, data0, weights, genes, qpos_offset)
        if bool(overflow):
            raise BufferOverflowError(
                f"MJX-Warp's contact or constraint buffer overflowed in a batch of {weights.shape[0]} worlds "
                f"(capacity per world: {capacity or backend.warp_capacity(mj_model)} contacts, constraint rows): "
                "contacts were dropped, "
                "so these outcomes are not the model's physics. Use sim.impl = 'jax', or report this model.")
        return out

    evaluate.lower, evaluate.trace = program.lower, program.trace  # the program itself, without running it
    return evaluate


def make_trajectories(cfg: ExperimentConfig, idx: Indices, n_steps: int, mj_model: Any = None,
                      model_axes: Any = None, body_map: Callable | None = None, record: str = "before") -> Callable:
    """Build ``trajectories(model, data0, weights[, genes]) -> (qpos (n_steps+1, N, nq), fallen (n_steps, N))``
    for N worlds (``weights`` (N, 6, 19)), ignoring termination: every step of a batch, for checks of
    per-world bodies against bodies compiled alone. ``model_axes``, ``body_map`` and ``mj_model`` as in
    :func:`make_evaluate` (the same per-world models and start poses). ``record``: each step's qpos stacked from
    the state the step starts from, the last one appended ("before", the default), or from the step's result
    ("after"); the same array, read from another buffer. On one H100 at 64 MJX-Warp worlds "after" stacked all
    zeros from step 1 on, in the same process where "before" agreed with each body compiled alone to 8.6e-6
    (results/gpu/2026-12-25-h100-s26/: the stacked update read a Warp call's aliased output in the same loop
    iteration; the evolution's program, which reads the state only from the loop's carry, was never affected)."""
    if record not in ("after", "before"):
        raise ValueError(f"make_trajectories: record {record!r} is not 'after' or 'before'")
    step = jax.vmap(partial(world_step, idx=idx, cfg=cfg), in_axes=(model_axes, 0, 0, 0))
    phys = backend.of(cfg)
    batch_data = phys.data_batcher(mj_model)

    @jax.jit
    def trajectories(m, data0, weights, genes=None):
        with jax.default_matmul_precision(cfg.sim.matmul_precision):  # as make_evaluate's program
            return _trajectories(m, data0, weights, genes)

    def _trajectories(m, data0, weights, genes):
        n = weights.shape[0]
        if body_map is not None:
            m = body_map(m, genes)
        d = first_data(phys, batch_data, m, data0, n, model_axes)
        cs = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), ctl.initial_state(nv=data0.qvel.shape[0]))

        def body(c, _):
            d, cs = c
            q = d.qpos
            d, cs, fallen = step(m, d, cs, weights)
            return (d, cs), (q if record == "before" else d.qpos, fallen)

        (d_end, _), (qpos, fallen) = jax.lax.scan(body, (d, cs), None, length=n_steps)
        if record == "before":
            return jnp.concatenate([qpos, d_end.qpos[None].astype(qpos.dtype)]), fallen
        return jnp.concatenate([d.qpos[None].astype(qpos.dtype), qpos]), fallen

    return trajectories


def make_trajectory(cfg: ExperimentConfig, idx: Indices, n_steps: int, mj_model: Any = None) -> Callable:
    """Build ``trajectory(model, data0, weights) -> (qpos (n_steps+1, nq), fallen (n_steps,))`` for one
    world, ignoring termination: for checks against native MuJoCo and for replays.
    (:func:`make_trajectories` for a batch of one world, so that MJX-Warp runs it too; ``mj_model`` as in
    :func:`make_evaluate`.)"""
    run = make_trajectories(cfg, idx, n_steps, mj_model)

    def trajectory(m, data0, weights):
        qpos, fallen = run(m, data0, jnp.asarray(weights)[None])
        return qpos[:, 0], fallen[:, 0]

    return trajectory
