"""Six linear reactive controllers, their inputs, the stance/swing swap and the ODE-motor emulation.

Follows the original code's controller (inputs, normalisation, actuation, roles); its quirks are
numbered as in docs/deviations.md.
Everything here is a pure function of one world's arrays; the rollout vmaps it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..config import ControllerConfig
from ..genotype import HIP_ROLL, IL, N_CONTROLLERS, STA, STK, SWA, SWK, UB, Layout  # noqa: F401 (the rows' names)

# Solomon's PD gains, kept as the constant inputs 15 and 16 (section 3.1). The lateral hip has no
# published gains; it takes the upper body's (both act on the torso).
P_GAIN = np.array([100.0, 100.0, 300.0, 300.0, 5.0, 5.0, 100.0])
D_GAIN = np.array([5.0, 5.0, 15.0, 15.0, 0.25, 0.25, 5.0])
ODE_PI = 3.14159  # A8: the code writes PI as 3.14159 in a_st = 2*PI - a_st


def gain_inputs(layout: Layout) -> np.ndarray:
    """(C, 2) the constant P and D inputs of each controller of ``layout``."""
    c = layout.n_controllers
    return np.stack([P_GAIN[:c], D_GAIN[:c]], axis=1)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ControllerState:
    """Per-world memory carried between physics steps: the controller's, and the previous joint
    velocities that the slip-friction model extrapolates from (rollout.slip_friction)."""

    stance_left: jax.Array   # bool: which leg the stance controllers drive
    feet: jax.Array          # (2,) bool: foot L/R touched the floor in the previous step
    prev_body: jax.Array     # previous upper-body angle
    prev_thigh: jax.Array    # (2,) previous stance-thigh angle per side L/R (A12: stale on swap)
    prev_interleg: jax.Array
    prev_qvel: jax.Array     # (nv,) qvel at the start of the previous step (zeros at the start)


def initial_state(start_interleg: float = 0.8, nv: int = 0) -> ControllerState:
    """The code's initial memory: right stance, prev thigh L = +0.8, prev interleg 0.8; a walker
    of ``nv`` dofs at rest."""
    return ControllerState(
        stance_left=jnp.array(False),
        feet=jnp.zeros(2, bool),
        prev_body=jnp.array(0.0, jnp.float32),
        prev_thigh=jnp.array([start_interleg, 0.0], jnp.float32),
        prev_interleg=jnp.array(start_interleg, jnp.float32),
        prev_qvel=jnp.zeros(nv, jnp.float32),
    )


def signed_pitch(quat: jax.Array, centre_x: jax.Array, ref_x: jax.Array) -> jax.Array:
    """The code's segment angle: total rotation from the quaternion, signed by centre-vs-anchor x.

    phi = 2 atan2(|(qx, qy)|, |qw|); sign + when the segment centre is ahead of its reference
    anchor (torso leaning forward, thigh pointing back), 0 when level (section 3.1).
    """
    w, x, y = quat[0], quat[1], quat[2]
    phi = 2.0 * jnp.arctan2(jnp.sqrt(x * x + y * y), jnp.abs(w))
    return phi * jnp.sign(centre_x - ref_x)


def assign_roles(stance_left: jax.Array, feet: jax.Array, foot_x: jax.Array) -> jax.Array:
    """Stance side from the previous step's foot contacts (section 3.4).

    Both feet down: the rear-most foot (smaller x) is stance, left on ties. One foot down: it is
    stance. Flight: roles are kept.
    """
    lf, rf = feet[0], feet[1]
    return jnp.where(lf & rf, foot_x[0] <= foot_x[1], jnp.where(lf, True, jnp.where(rf, False, stance_left)))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Sensors:
    """Raw sensor values of one world at q_t."""

    body_angle: jax.Array
    thigh_angle: jax.Array   # (2,) L, R
    knee: jax.Array          # (2,) angle L, R (ODE sign)
    knee_rate: jax.Array
    ankle: jax.Array
    ankle_rate: jax.Array
    feet: jax.Array          # (2,) bool, previous step's contacts
    foot_x: jax.Array        # (2,) foot centre x
    roll: jax.Array | None = None       # lateral body: hip roll angle (torso vs pelvis, + leans right)
    roll_rate: jax.Array | None = None


def inputs(s: Sensors, cs: ControllerState, dt: float) -> tuple[jax.Array, ControllerState]:
    """The sensor inputs shared by all controllers (15; 17 with the lateral hip roll).

    Returns the raw vector (without the per-controller gains, bias and sigma) and the updated
    controller memory.
    """
    left = assign_roles(cs.stance_left, s.feet, s.foot_x)
    st = jnp.where(left, 0, 1)
    sw = 1 - st
    th_st, th_sw = s.thigh_angle[st], s.thigh_angle[sw]
    interleg = jnp.abs(th_sw - th_st)  # A30: the sign of the leg order is lost
    a_st = 2.0 * ODE_PI - s.ankle[st]  # A8
    lateral = [] if s.roll is None else [s.roll, s.roll_rate]
    x = jnp.stack([
        s.body_angle, (s.body_angle - cs.prev_body) / dt,
        th_st, (th_st - cs.prev_thigh[st]) / dt,
        interleg, (interleg - cs.prev_interleg) / dt,
        s.knee[st], s.knee_rate[st],
        s.knee[sw], s.knee_rate[sw],
        a_st, s.ankle_rate[st],
        s.ankle[sw], s.ankle_rate[sw],
        (s.feet[0] & s.feet[1]).astype(jnp.float32),
        *lateral,
    ])
    new = ControllerState(
        stance_left=left,
        feet=s.feet,
        prev_body=s.body_angle,
        prev_thigh=cs.prev_thigh.at[st].set(th_st),
        prev_interleg=interleg,
        prev_qvel=cs.prev_qvel,
    )
    return x, new


def _fixed_scale(n_sensors: int) -> np.ndarray:
    """Per-sensor scales of the A6 ablation ("fixed" normalisation): angles / pi, rates / 20."""
    scale = np.array([np.pi, 20.0] * 7 + [1.0] + [np.pi, 20.0] * ((n_sensors - 15) // 2), np.float32)
    return scale[:n_sensors]


def normalise(x: jax.Array, mode: str, layout: Layout) -> jax.Array:
    """(C, I) normalised inputs, one row per controller.

    "minmax" is the code's literal rule (A6): per controller, the sensor values plus its own two
    gain constants, the bias 1 and the sigma input 1 are min-max scaled to [-1, 1] over all of them
    (19 values in the paper's body); the bias and sigma slots then stay 1.
    """
    n, k = layout.n_controllers, layout.n_sensors
    ones = jnp.ones((n, 1), x.dtype)
    gains = jnp.asarray(gain_inputs(layout), x.dtype)
    full = jnp.concatenate([jnp.broadcast_to(x, (n, k)), gains, ones, ones], axis=1)
    if mode == "minmax":
        lo = full.min(axis=1, keepdims=True)
        hi = full.max(axis=1, keepdims=True)
        scaled = 2.0 * (full - lo) / (hi - lo) - 1.0
    else:
        scaled = jnp.concatenate([full[:, :k] / jnp.asarray(_fixed_scale(k), x.dtype),
                                  jnp.zeros((n, 2), x.dtype)], axis=1)
    return jnp.concatenate([scaled[:, :k + 2], ones, ones], axis=1)


def outputs(weights: jax.Array, xh: jax.Array, layout: Layout) -> jax.Array:
    """Desired 'angles' y_c = sum of masked weights x normalised inputs, shape (C,)."""
    return jnp.sum(weights * jnp.asarray(layout.mask()) * xh, axis=1)


def joint_commands(y: jax.Array, stance_left: jax.Array, c: ControllerConfig) -> tuple[jax.Array, jax.Array]:
    """Target rates and force caps for the joints (hip_L, hip_R, knee_L, knee_R, ankle_L, ankle_R
    [, hip_roll]).

    Section 3.3: cap_c = clip(gain*|y_c|, min, max); the hips share u = y_UB - y_IL/2, +S*u on the
    swing hip and -S*u on the stance hip, capped at the mean of the UB and IL caps (A9). A 7th
    output (the lateral body) drives the hip roll joint directly: rate S*y, cap as any other.
    """
    cap = jnp.clip(c.force_gain * jnp.abs(y), c.force_min, c.force_max)
    u = y[UB] - 0.5 * y[IL]
    hip_cap = 0.5 * (cap[UB] + cap[IL])
    # Per role: (stance, swing) for hip, knee, ankle.
    v_role = c.speed * jnp.array([-u, u, y[STK], y[SWK], y[STA], y[SWA]])
    f_role = jnp.array([hip_cap, hip_cap, cap[STK], cap[SWK], cap[STA], cap[SWA]])
    # JOINTS order is (hip_L, hip_R, knee_L, knee_R, ankle_L, ankle_R).
    left_stance = jnp.array([0, 1, 2, 3, 4, 5])  # L gets the stance slot
    right_stance = jnp.array([1, 0, 3, 2, 5, 4])
    perm = jnp.where(stance_left, left_stance, right_stance)
    v, f = v_role[perm], f_role[perm]
    if y.shape[0] > N_CONTROLLERS:
        v = jnp.concatenate([v, c.speed * y[N_CONTROLLERS:]])
        f = jnp.concatenate([f, cap[N_CONTROLLERS:]])
    return v, f


def motor(target: jax.Array, qvel: jax.Array, fmax: jax.Array, invweight: jax.Array, cfm: float,
          dt: float, stop: jax.Array | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
    """ODE hinge-motor emulation.

    ODE solves one soft row: lambda = (v* - qdot) / (CFM + h/I), clipped to +-FMax inside the
    LCP. With I = 1/dof_invweight0 we take ODE's own saturation test per joint and step: when the
    row would stay within FMax, the joint is an implicit velocity servo with kv = 1/CFM (which under
    implicitfast is exactly that ODE row); otherwise it is a pure motor of exactly +-FMax.
    A clamped <velocity> actuator would instead deliver only FMax I/(I + h kv) in MJX.

    ``stop`` (controller.at_stop = "ode"): per joint -1 / +1 at or past its low / high stop, else 0.
    There ODE drops the motor row (joint.cpp, addLimot) and adds FMax as a plain torque toward the
    target rate (at a zero target: into the stop), its fudge factor being 1; the stop's row holds.

    Returns (ctrl, gain, bias_velocity) per actuator: force = gain * ctrl + bias_velocity * qdot.
    """
    kv = 1.0 / cfm
    lam = (target - qvel) / (cfm + dt * invweight)
    saturated = jnp.abs(lam) > fmax
    ctrl = jnp.where(saturated, jnp.sign(lam) * fmax, target)
    if stop is not None:
        at = stop != 0
        push = jnp.where(target > 0, 1.0, jnp.where(target < 0, -1.0, stop.astype(fmax.dtype)))
        saturated = saturated | at
        ctrl = jnp.where(at, push * fmax, ctrl)
    gain = jnp.where(saturated, 1.0, kv)
    bias = jnp.where(saturated, 0.0, -kv)
    return ctrl, gain, bias
