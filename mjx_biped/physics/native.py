"""Native MuJoCo (C, float64) episodes of genomes: the physics reference for MJX.

The same controller code (``rollout.policy``) and slip-friction force (``rollout.slip_friction``)
drive plain ``mj_step`` loops on the same compiled model, so any difference between this and the
MJX rollout is the physics engine's (float32 vs float64, MJX's fixed contact slots), not the
controller's. :func:`evaluate` runs many genomes side by side (one vmapped controller call per
step for all of them); :func:`replay` one, with its trajectory. Also used to replay winners.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .. import genotype
from ..config import ExperimentConfig
from . import controller as ctl
from . import rollout
from .model import Indices


@dataclass(frozen=True)
class Trajectory:
    """A native replay: per-step qpos (T+1, nq), the episode outcome, and the steps lived."""

    qpos: np.ndarray
    fitness: float
    fell: bool
    nonfinite: bool
    steps: int


def _floor_contacts(m: mujoco.MjModel, d: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """(len(geoms),) bool: a penetrating contact of any of row i's geoms ((n, K) geom ids)."""
    flags = np.zeros(len(geoms), bool)
    for i in range(d.ncon):
        c = d.contact[i]
        if c.dist < 0:
            flags |= np.any((geoms == c.geom1) | (geoms == c.geom2), axis=-1)
    return flags


@dataclass(frozen=True)
class Episodes:
    """Native episodes of N genomes: the outcome fields of ``rollout.Outcome`` as host arrays, and
    ``x`` (N, seconds): the fitness point's x at the end of every second lived (then held)."""

    fitness: np.ndarray
    fell: np.ndarray
    nonfinite: np.ndarray
    steps: np.ndarray
    foot_steps: np.ndarray
    x: np.ndarray


def evaluate(m: mujoco.MjModel, idx: Indices, cfg: ExperimentConfig, genomes: np.ndarray,
             n_steps: int | None = None, stop_on_done: bool = True, frame_callback=None,
             qpos0: np.ndarray | None = None, record_qpos: bool = False) -> tuple[Episodes, np.ndarray | None]:
    """Run N genomes (N, genes) natively, each in its own ``MjData``; a world stops when it is done.

    ``frame_callback(m, d, i, t)`` is called after world i's step t. ``qpos0`` overrides the start
    configuration. With ``record_qpos`` also returns the per-step qpos (N, T+1, nq) (frozen at done).
    """
    genomes = np.atleast_2d(np.asarray(genomes, np.float32))
    n_worlds, n = len(genomes), cfg.n_steps if n_steps is None else n_steps
    # Each world edits its actuator parameters in place every step.
    ms = [copy.deepcopy(m) for _ in range(n_worlds)]
    ds = [mujoco.MjData(mm) for mm in ms]
    for d in ds:
        if qpos0 is not None:
            d.qpos[:] = qpos0
    weights = jnp.asarray(genotype.weights(jnp.asarray(genomes), genotype.layout_of(cfg)))
    invw = jnp.asarray(m.dof_invweight0[idx.jnt_dof])
    half = jnp.asarray(m.geom_size[idx.fall_geoms])
    contact_size = jnp.asarray(m.geom_size[idx.contact_geoms])
    hfield = jnp.asarray(m.hfield_data, jnp.float32) if idx.grid is not None else None
    pol = jax.jit(jax.vmap(partial(rollout.policy, idx=idx, cfg=cfg, hfield=hfield), in_axes=(0, 0, 0, None, None)))
    hip_x = jax.jit(jax.vmap(partial(rollout.hip_block_x, idx=idx)))
    slip = jax.jit(jax.vmap(partial(rollout.slip_friction, idx=idx, cfg=cfg, hfield=hfield), in_axes=(0, 0, None))) \
        if cfg.sim.slip_force else None
    cs = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_worlds,) + x.shape), ctl.initial_state(nv=m.nv))
    solver_dampers, armature0 = cfg.sim.dampers == "solver", m.dof_armature[idx.jnt_dof].copy()
    live = np.ones(n_worlds, bool)
    fitness = np.full(n_worlds, np.nan)
    fell, nonfinite = np.zeros(n_worlds, bool), np.zeros(n_worlds, bool)
    steps, foot_steps = np.full(n_worlds, n, np.int32), np.zeros(n_worlds, np.int32)
    per_second = int(round(1.0 / cfg.sim.timestep))
    x = np.full((n_worlds, n // per_second), np.nan)
    traj = [[d.qpos.copy()] for d in ds] if record_qpos else None
    feet = np.zeros((n_worlds, 2), bool)
    for t in range(n):
        for d, mm in zip(ds, ms):
            mujoco.mj_kinematics(mm, d)
            mujoco.mj_comPos(mm, d)
        kin = rollout.Kinematics(*(jnp.asarray(np.stack([getattr(d, f) for d in ds]))
                                   for f in rollout.Kinematics.__dataclass_fields__))
        qvel = np.stack([d.qvel.copy() for d in ds])
        ctrl, gain, bias, cs, fallen = pol(kin, cs, weights, invw, half)
        ctrl, gain, bias, fallen = (np.asarray(a) for a in (ctrl, gain, bias, fallen))
        qfrc = np.asarray(slip(kin, cs.prev_qvel, contact_size)) if slip is not None else None
        stepped = live.copy()
        for i, (mm, d) in enumerate(zip(ms, ds)):
            if not live[i]:
                continue
            mm.actuator_gainprm[:, 0] = gain[i]
            mm.actuator_biasprm[:, 2] = bias[i]
            if solver_dampers:  # rollout.world_step: a servo's damper as armature
                mm.dof_armature[idx.jnt_dof] = armature0 - bias[i] * cfg.sim.timestep
            d.ctrl[:] = ctrl[i]
            if qfrc is not None:
                d.qfrc_applied[:] = qfrc[i]
            mujoco.mj_step(mm, d)
            feet[i] = _floor_contacts(mm, d, idx.foot_contacts)
            foot_steps[i] += bool(feet[i].any())
            if record_qpos:
                traj[i].append(d.qpos.copy())
            if frame_callback is not None:
                frame_callback(mm, d, i, t)
        q = np.stack([d.qpos for d in ds])
        finite = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(np.stack([d.qvel for d in ds])), axis=1)
        fitness = np.where(stepped, np.where(finite, np.asarray(hip_x(jnp.asarray(q)), np.float64), -np.inf), fitness)
        if (t + 1) % per_second == 0 and (t + 1) // per_second <= x.shape[1]:
            x[stepped, (t + 1) // per_second - 1] = fitness[stepped]
        ended = stepped & (~finite | fallen)
        fell[ended], nonfinite[ended], steps[ended] = fallen[ended] & finite[ended], ~finite[ended], t + 1
        if stop_on_done:
            live &= ~ended
        cs = dataclasses.replace(cs, feet=jnp.asarray(feet), prev_qvel=jnp.asarray(qvel, cs.prev_qvel.dtype))
        if not live.any():
            break
    # A world that stopped holds its last position for the rest of its seconds.
    for i in range(n_worlds):
        seen = np.flatnonzero(np.isfinite(x[i]))
        if seen.size and seen[-1] + 1 < x.shape[1]:
            x[i, seen[-1] + 1:] = x[i, seen[-1]]
        elif not seen.size:
            x[i] = fitness[i]
    qpos = None
    if record_qpos:
        width = max(len(q) for q in traj)
        qpos = np.stack([np.concatenate([q, np.repeat(q[-1:], width - len(q), axis=0)]) for q in (np.array(q) for q in traj)])
    return Episodes(fitness, fell, nonfinite, steps, foot_steps, x), qpos


def replay(m: mujoco.MjModel, idx: Indices, cfg: ExperimentConfig, genome: np.ndarray,
           n_steps: int | None = None, stop_on_done: bool = True, frame_callback=None,
           qpos0: np.ndarray | None = None) -> Trajectory:
    """Run one genome natively; ``frame_callback(m, d, t)`` is called after every step.

    ``qpos0`` overrides the start configuration (default: the model's start pose).
    """
    cb = None if frame_callback is None else (lambda mm, d, i, t: frame_callback(mm, d, t))
    ep, qpos = evaluate(m, idx, cfg, np.asarray(genome)[None], n_steps, stop_on_done, cb, qpos0, record_qpos=True)
    steps = int(ep.steps[0])
    return Trajectory(qpos[0][: steps + 1] if stop_on_done else qpos[0], float(ep.fitness[0]), bool(ep.fell[0]),
                      bool(ep.nonfinite[0]), steps)
