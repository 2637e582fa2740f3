"""Six linear reactive controllers, their inputs, the stance/swing swap and the ODE-motor emulation.

Reference: reference/original-system.md section 3 (inputs, normalisation, actuation, roles).
Everything here is a pure function of one world's arrays; the rollout vmaps it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .config import ControllerConfig

N_CONTROLLERS = 6
N_INPUTS = 19
GENOME_SIZE = N_CONTROLLERS * N_INPUTS
CONTROLLERS = ("upper_body", "interleg", "stance_knee", "swing_knee", "stance_ankle", "swing_ankle")
UB, IL, STK, SWK, STA, SWA = range(N_CONTROLLERS)
BIAS, SIGMA = 17, 18  # input 17 is the bias; the weight of input 18 IS the controller's mutation rate

# Solomon's PD gains, kept as the constant inputs 15 and 16 (section 3.1).
P_GAIN = np.array([100.0, 100.0, 300.0, 300.0, 5.0, 5.0])
D_GAIN = np.array([5.0, 5.0, 15.0, 15.0, 0.25, 0.25])
# Local configuration: each controller sees its own joint's angle and rate (A28).
LOCAL_INPUTS = np.array([[0, 1], [4, 5], [6, 7], [8, 9], [10, 11], [12, 13]])
ODE_PI = 3.14159  # A8: the code writes PI as 3.14159 in a_st = 2*PI - a_st


def weight_mask(inputs: str = "local") -> np.ndarray:
    """(6, 19) 0/1 mask of the genes each controller reads.

    "local" (the paper, A28): its own joint's angle and rate, the bias and sigma. "full" (Solomon's
    fully connected configuration): every joint angle and rate (inputs 0-13), the bias and sigma.
    The genotype keeps all 19 genes per controller either way; unread genes drift neutrally.
    """
    mask = np.zeros((N_CONTROLLERS, N_INPUTS), np.float32)
    for c, (a, b) in enumerate(LOCAL_INPUTS):
        mask[c, [a, b, BIAS, SIGMA]] = 1.0
        if inputs == "full":
            mask[c, :14] = 1.0
    return mask


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ControllerState:
    """Per-world controller memory carried between physics steps."""

    stance_left: jax.Array   # bool: which leg the stance controllers drive
    feet: jax.Array          # (2,) bool: foot L/R touched the floor in the previous step
    prev_body: jax.Array     # previous upper-body angle
    prev_thigh: jax.Array    # (2,) previous stance-thigh angle per side L/R (A12: stale on swap)
    prev_interleg: jax.Array


def initial_state(start_interleg: float = 0.8) -> ControllerState:
    """The code's initial memory: right stance, prev thigh L = +0.8, prev interleg 0.8."""
    return ControllerState(
        stance_left=jnp.array(False),
        feet=jnp.zeros(2, bool),
        prev_body=jnp.array(0.0, jnp.float32),
        prev_thigh=jnp.array([start_interleg, 0.0], jnp.float32),
        prev_interleg=jnp.array(start_interleg, jnp.float32),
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


def inputs(s: Sensors, cs: ControllerState, dt: float) -> tuple[jax.Array, ControllerState]:
    """The 17 sensor inputs shared by all controllers (slots 15-18 are filled per controller).

    Returns the raw vector (without gains) and the updated controller memory.
    """
    left = assign_roles(cs.stance_left, s.feet, s.foot_x)
    st = jnp.where(left, 0, 1)
    sw = 1 - st
    th_st, th_sw = s.thigh_angle[st], s.thigh_angle[sw]
    interleg = jnp.abs(th_sw - th_st)  # A30: the sign of the leg order is lost
    a_st = 2.0 * ODE_PI - s.ankle[st]  # A8
    x = jnp.stack([
        s.body_angle, (s.body_angle - cs.prev_body) / dt,
        th_st, (th_st - cs.prev_thigh[st]) / dt,
        interleg, (interleg - cs.prev_interleg) / dt,
        s.knee[st], s.knee_rate[st],
        s.knee[sw], s.knee_rate[sw],
        a_st, s.ankle_rate[st],
        s.ankle[sw], s.ankle_rate[sw],
        (s.feet[0] & s.feet[1]).astype(jnp.float32),
    ])
    new = ControllerState(
        stance_left=left,
        feet=s.feet,
        prev_body=s.body_angle,
        prev_thigh=cs.prev_thigh.at[st].set(th_st),
        prev_interleg=interleg,
    )
    return x, new


# Fixed per-input scales for the A6 ablation ("fixed" normalisation): angles / pi, rates / 20.
_FIXED_SCALE = np.array([np.pi, 20.0] * 7 + [1.0], np.float32)


def normalise(x: jax.Array, mode: str) -> jax.Array:
    """(6, 19) normalised inputs, one row per controller.

    "minmax" is the code's literal rule (A6): per controller, the 15 sensor values plus its own two
    gain constants, the bias 1 and the sigma input 1 are min-max scaled to [-1, 1] over all 19
    values; slots 17 and 18 stay 1.
    """
    n = N_CONTROLLERS
    ones = jnp.ones((n, 1), x.dtype)
    gains = jnp.stack([jnp.asarray(P_GAIN, x.dtype), jnp.asarray(D_GAIN, x.dtype)], axis=1)
    full = jnp.concatenate([jnp.broadcast_to(x, (n, x.shape[0])), gains, ones, ones], axis=1)
    if mode == "minmax":
        lo = full.min(axis=1, keepdims=True)
        hi = full.max(axis=1, keepdims=True)
        scaled = 2.0 * (full - lo) / (hi - lo) - 1.0
    else:
        scaled = jnp.concatenate([full[:, :15] / jnp.asarray(_FIXED_SCALE, x.dtype),
                                  jnp.zeros((n, 2), x.dtype)], axis=1)
    return jnp.concatenate([scaled[:, :17], ones, ones], axis=1)


def outputs(weights: jax.Array, xh: jax.Array, inputs: str = "local") -> jax.Array:
    """Desired 'angles' y_c = sum of masked weights x normalised inputs, shape (6,)."""
    return jnp.sum(weights * jnp.asarray(weight_mask(inputs)) * xh, axis=1)


def joint_commands(y: jax.Array, stance_left: jax.Array, c: ControllerConfig) -> tuple[jax.Array, jax.Array]:
    """Target rates and force caps for the joints (hip_L, hip_R, knee_L, knee_R, ankle_L, ankle_R).

    Section 3.3: cap_c = clip(gain*|y_c|, min, max); the hips share u = y_UB - y_IL/2, +S*u on the
    swing hip and -S*u on the stance hip, capped at the mean of the UB and IL caps (A9).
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
    return v_role[perm], f_role[perm]


def motor(target: jax.Array, qvel: jax.Array, fmax: jax.Array, invweight: jax.Array, cfm: float,
          dt: float) -> tuple[jax.Array, jax.Array, jax.Array]:
    """ODE hinge-motor emulation ("option E", mjx-notes section 4).

    ODE solves one soft row: lambda = (v* - qdot) / (CFM + h/I), clipped to +-FMax inside the
    LCP. With I = 1/dof_invweight0 we take ODE's own saturation test per joint and step: when the
    row would stay within FMax, the joint is an implicit velocity servo with kv = 1/CFM (which under
    implicitfast is exactly that ODE row); otherwise it is a pure motor of exactly +-FMax.
    A clamped <velocity> actuator would instead deliver only FMax I/(I + h kv) in MJX.

    Returns (ctrl, gain, bias_velocity) per actuator: force = gain * ctrl + bias_velocity * qdot.
    """
    kv = 1.0 / cfm
    lam = (target - qvel) / (cfm + dt * invweight)
    saturated = jnp.abs(lam) > fmax
    ctrl = jnp.where(saturated, jnp.sign(lam) * fmax, target)
    gain = jnp.where(saturated, 1.0, kv)
    bias = jnp.where(saturated, 0.0, -kv)
    return ctrl, gain, bias
