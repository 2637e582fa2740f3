"""Native MuJoCo (C, float64) replay of one genome: the physics reference for MJX.

The same controller code (``rollout.policy``) drives a plain ``mj_step`` loop on the same
compiled model, so any difference between this and the MJX rollout is the physics engine's
(float32 vs float64, MJX's fixed contact slots), not the controller's. Also used to replay
winners on the host.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from . import controller as ctl
from . import rollout
from .config import ExperimentConfig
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
    flags = np.zeros(len(geoms), bool)
    for i in range(d.ncon):
        c = d.contact[i]
        if c.dist < 0:
            flags |= (geoms == c.geom1) | (geoms == c.geom2)
    return flags


def replay(m: mujoco.MjModel, idx: Indices, cfg: ExperimentConfig, genome: np.ndarray,
           n_steps: int | None = None, stop_on_done: bool = True, frame_callback=None,
           qpos0: np.ndarray | None = None) -> Trajectory:
    """Run one genome natively; ``frame_callback(m, d, t)`` is called after every step.

    ``qpos0`` overrides the start configuration (default: the model's start pose).
    """
    m = copy.deepcopy(m)  # replay edits actuator parameters in place every step
    d = mujoco.MjData(m)
    if qpos0 is not None:
        d.qpos[:] = qpos0
    n = cfg.n_steps if n_steps is None else n_steps
    weights = jnp.asarray(rollout.genome_weights(jnp.asarray(genome, jnp.float32), ctl.layout_of(cfg)))
    invw = jnp.asarray(m.dof_invweight0[idx.jnt_dof])
    half = jnp.asarray(m.geom_size[idx.fall_geoms])
    hfield = jnp.asarray(m.hfield_data, jnp.float32) if idx.grid is not None else None
    pol = jax.jit(partial(rollout.policy, idx=idx, cfg=cfg))
    cs = ctl.initial_state()
    traj = [d.qpos.copy()]
    fitness, fell, nonfinite, steps = float("nan"), False, False, n
    for t in range(n):
        mujoco.mj_kinematics(m, d)
        ctrl, gain, bias, cs, fallen = pol(rollout.Kinematics.of(d), cs, weights, invw, half, hfield=hfield)
        m.actuator_gainprm[:, 0] = np.asarray(gain)
        m.actuator_biasprm[:, 2] = np.asarray(bias)
        d.ctrl[:] = np.asarray(ctrl)
        mujoco.mj_step(m, d)
        feet = _floor_contacts(m, d, idx.foot_geoms)
        cs = ctl.ControllerState(cs.stance_left, jnp.asarray(feet), cs.prev_body, cs.prev_thigh, cs.prev_interleg)
        traj.append(d.qpos.copy())
        if frame_callback is not None:
            frame_callback(m, d, t)
        finite = bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))
        fitness = float(rollout.hip_block_x(jnp.asarray(d.qpos), idx)) if finite else float("-inf")
        if not finite or bool(fallen):
            fell, nonfinite, steps = bool(fallen) and finite, not finite, t + 1
            if stop_on_done:
                break
    return Trajectory(np.array(traj), fitness, fell, nonfinite, steps)
