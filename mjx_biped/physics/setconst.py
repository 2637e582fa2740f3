"""MuJoCo's derived model fields (``mj_setConst`` and parts of the compiler) in JAX, per world.

Why: body-brain co-evolution (issue 39) gives every world its own segment lengths, masses and
inertias. The fields MuJoCo derives from those (inverse weights, ``actuator_acc0``, bounding
volumes, ...) must then be recomputed per world inside the jitted program, without recompiling
the model and without the host (``model.LegFields`` does it on the host with MuJoCo itself).

:func:`derived` mirrors MuJoCo 3.17's ``engine_setconst.c`` (``setFixed``, ``mj_setM0`` and
``set0``) at ``qpos0`` with MJX-JAX's own kinematics, composite inertia and mass matrix, and the
compiler's ``mjCGeom::GetRBound`` / ``ComputeAABB``; :func:`principal_inertia` is the compiler's
``mjuu_fullInertia``. Everything is float32, jit- and vmap-able over a leading world axis of the
fields; the topology (tree, joint and geom types, tendon and transmission layout) is fixed by a
:class:`Statics` built once on the host.

Not reproduced: the ``stat`` statistics (MJX-JAX's solver scales by the current mass matrix's
trace instead; ``stat.meaninertia`` would be ``mean(diag(mass_matrix(...)))``), ``dof_length``
(MJX reads none), ``geom_fluid`` (fluid forces off), ``tendon_lengthspring`` (the compiler has
resolved it already), meshes' and height fields' bounding volumes (kept: the asset's). Refused by
:meth:`Statics.of`: flexes, spatial tendons, transmissions other than hinge / slide joints and
fixed tendons, and the ``eq_data`` of body connect / weld equalities.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

_MINVAL = mujoco.mjMINVAL  # engine_setconst.c guards 1/mass with it
_MAXVAL = 1e10  # mjMAXVAL: a plane's bounding box (mjCGeom::ComputeAABB)
_EPS32 = float(np.finfo(np.float32).eps)
# principal_inertia: MuJoCo's mjuu_eig3 stops at |off-diagonal| < 1e-12 (kEigEPS, float64); float32's
# rounding of R' A R is ~eps * trace(A), so a smaller coupling is noise (and would turn a degenerate
# pair of moments by 45 degrees where MuJoCo sees none).
_EIG_EPS, _EIG_REL = 1e-12, 8 * _EPS32
_EIG_ITERS = 16  # mjuu_eig3 needs <= 8 Jacobi rotations in float64 on random tensors

_FREE, _BALL, _SLIDE, _HINGE = (int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL),
                                 int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))


def _quat2mat(q: jax.Array) -> jax.Array:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices (mju_quat2Mat)."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def _mulquat(a: jax.Array, b: jax.Array) -> jax.Array:
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw], -1)


def _normalize(q: jax.Array) -> jax.Array:
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def full_tensor(inertia: jax.Array, iquat: jax.Array) -> jax.Array:
    """(..., 3) principal moments and (..., 4) principal frames -> (..., 6) tensors in the body frame
    (Ixx, Iyy, Izz, Ixy, Ixz, Iyz: MJCF's fullinertia order), R diag(I) R^T: the inverse of
    :func:`principal_inertia`, to edit a body's inertia as a tensor."""
    r = _quat2mat(jnp.asarray(iquat))
    a = jnp.einsum("...ik,...k,...jk->...ij", r, jnp.asarray(inertia), r)
    return jnp.stack([a[..., 0, 0], a[..., 1, 1], a[..., 2, 2], a[..., 0, 1], a[..., 0, 2], a[..., 1, 2]], -1)


def principal_inertia(full: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Principal moments and frame of inertia tensors, as MuJoCo's compiler makes them.

    Args:
      full: (..., 6) tensors in the body frame, (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) (MJCF fullinertia).

    Returns:
      ``body_inertia`` (..., 3), the moments in decreasing order, and ``body_iquat`` (..., 4), the
      principal frame (w, x, y, z) in the body frame: R diag(I) R^T reproduces ``full``.

    MuJoCo's own algorithm (user_util.cc ``mjuu_eig3``): Jacobi rotations, each zeroing the largest
    off-diagonal element, accumulated in a quaternion from the identity, then a bubble sort of the
    moments whose swaps are 90-degree turns of the frame. Its choices are replayed here (a fixed
    number of rotations; a converged one is the identity), so the frame is MuJoCo's, not just any
    principal frame, up to float32 rounding (tests/test_setconst.py). Where two moments coincide to
    ~1e-6 the frame within their plane is arbitrary (MuJoCo's as much as this one): every choice
    gives the same tensor, hence the same dynamics. No LAPACK ``eigh``: its batched CPU call is the
    kind that deadlocks XLA:CPU's thread pool (mjx_biped.cpu_linalg).
    """
    full = jnp.asarray(full)
    xx, yy, zz, xy, xz, yz = jnp.moveaxis(full, -1, 0)
    a = jnp.stack([jnp.stack([xx, xy, xz], -1), jnp.stack([xy, yy, yz], -1), jnp.stack([xz, yz, zz], -1)], -2)
    tol = jnp.maximum(_EIG_EPS, _EIG_REL * jnp.abs(xx + yy + zz))
    one = jnp.ones_like(xx)

    def rotated(q):
        r = _quat2mat(q)
        return jnp.einsum("...ki,...kl,...lj->...ij", r, a, r)

    def step(_, q):
        d = rotated(q)
        d01, d02, d12 = d[..., 0, 1], d[..., 0, 2], d[..., 1, 2]
        c0 = (jnp.abs(d01) > jnp.abs(d02)) & (jnp.abs(d01) > jnp.abs(d12))  # pivot (0, 1), about z
        c1 = ~c0 & (jnp.abs(d02) > jnp.abs(d12))                             # pivot (0, 2), about y
        dpq = jnp.where(c0, d01, jnp.where(c1, d02, d12))
        dpp = jnp.where(c0 | c1, d[..., 0, 0], d[..., 1, 1])
        dqq = jnp.where(c0, d[..., 1, 1], d[..., 2, 2])
        small = jnp.abs(dpq) < tol
        tau = (dqq - dpp) / (2 * jnp.where(small, one, dpq))
        t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + jnp.sqrt(1 + tau * tau))
        # sin of half the rotation, sqrt(0.5 - 0.5 c) with c = 1 / sqrt(1 + t^2), without cancellation
        r = jnp.sqrt(1 + t * t)
        s = jnp.abs(t) / jnp.sqrt(2 * (1 + r) * r)
        v = jnp.where(tau >= 0, -s, s) * jnp.where(c1, -1.0, 1.0)  # mjuu_eig3: the y rotation's sign flips
        zero = jnp.zeros_like(v)
        rot = jnp.stack([jnp.sqrt(1 - v * v), jnp.where(c0 | c1, zero, v), jnp.where(c1, v, zero),
                         jnp.where(c0, v, zero)], -1)
        # mjuu_eig3 also stops once c > 1 - 1e-12, i.e. |t| < sqrt(2e-12)
        done = small | (jnp.abs(t) < 1.4142135e-6)
        return jnp.where(done[..., None], q, _normalize(_mulquat(q, rot)))

    q0 = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0], full.dtype), full.shape[:-1] + (4,))
    q = jax.lax.fori_loop(0, _EIG_ITERS, step, q0)
    ev = jnp.diagonal(rotated(q), axis1=-2, axis2=-1)
    h = np.float32(np.sqrt(0.5))
    for j1 in (0, 1, 0):  # mjuu_eig3's sort: swap j1, j1 + 1 by a quarter turn about the third axis
        swap = ev[..., j1] + tol < ev[..., j1 + 1]
        turn = np.zeros(4, np.float32)
        turn[0] = turn[(j1 + 2) % 3 + 1] = h
        perm = np.arange(3)
        perm[[j1, j1 + 1]] = perm[[j1 + 1, j1]]
        ev = jnp.where(swap[..., None], ev[..., perm], ev)
        q = jnp.where(swap[..., None], _normalize(_mulquat(q, jnp.asarray(turn))), q)
    return ev, q


def _is_static(x) -> bool:
    return isinstance(x, np.ndarray) or np.isscalar(x)


@dataclass(frozen=True, eq=False)
class Statics:
    """The topology of one compiled model, as the numpy constants :func:`derived` needs.

    Built once on the host (:meth:`of`); every world whose fields :func:`derived` recomputes must
    have this topology. It is a pytree without leaves (hashed by identity), so it can be passed
    to a jitted function as an ordinary argument.
    """

    nbody: int
    nv: int
    ntendon: int
    nu: int
    body_moving: np.ndarray      # (nbody,) bool: its weld root has dofs (engine_setconst.c set0)
    body_simple2: np.ndarray     # (nbody,) bool: body_simple == 2 (translation only, diagonal inertia)
    body_rootid: np.ndarray      # (nbody,)
    body_dofs: np.ndarray        # (nbody, nv) 0/1: the dofs that move each body (mj_jac's chain)
    subtree: np.ndarray          # (nbody, nbody) 0/1: [p, b] = p is b or an ancestor of b
    dof_average: np.ndarray      # (nv, nv): diag(M^-1) -> dof_invweight0 (free / ball dofs averaged)
    dof_simple2: np.ndarray      # (nv,) bool: a dof of a body_simple == 2 body
    dof_bodyid: np.ndarray       # (nv,)
    dof_act_armature: np.ndarray     # (nv,) mj_actuatorArmature(mjOBJ_JOINT, dof_jntid)
    tendon_act_armature: np.ndarray  # (ntendon,) mj_actuatorArmature(mjOBJ_TENDON, ...)
    ten_J: np.ndarray            # (ntendon, nv) the (fixed) tendons' Jacobian: constant
    actuator_moment: np.ndarray  # (nu, nv) the (joint or fixed-tendon) transmissions' moments: constant
    geom_type: np.ndarray        # (ngeom,)
    cam_bodyid: np.ndarray       # (ncam,)
    cam_comid: np.ndarray        # (ncam,) the body whose subtree com cam_poscom0 is taken from
    light_bodyid: np.ndarray     # (nlight,)
    light_comid: np.ndarray      # (nlight,) as cam_comid

    @classmethod
    def of(cls, m: mujoco.MjModel) -> "Statics":
        """The statics of compiled model ``m``; refuses what :func:`derived` does not reproduce."""
        if m.nflex:
            raise NotImplementedError("flexes")
        if m.nout != m.nu:
            raise NotImplementedError("actuators with several outputs")
        eq_body = np.isin(m.eq_type, (mujoco.mjtEq.mjEQ_CONNECT, mujoco.mjtEq.mjEQ_WELD)) & \
            (m.eq_objtype == mujoco.mjtObj.mjOBJ_BODY)
        if eq_body.any():
            raise NotImplementedError("eq_data of body connect / weld equalities")
        if m.ntendon and (m.tendon_num > 0).any() and (m.wrap_type != mujoco.mjtWrap.mjWRAP_JOINT).any():
            raise NotImplementedError("spatial tendons")
        nv, nb = m.nv, m.nbody

        anc = np.zeros((nb, nb))  # anc[p, b] = p is b or an ancestor of b
        for b in range(nb):
            p = b
            while True:
                anc[p, b] = 1.0
                if p == 0:
                    break
                p = m.body_parentid[p]
        anc[0, :] = 1.0
        body_dofs = anc[m.dof_bodyid, :].T.copy() if nv else np.zeros((nb, 0))
        # mj_jac walks the dofs from the body's weld root: the world's own subtree has none
        body_dofs[m.body_dofnum[m.body_weldid] == 0] = 0.0

        avg = np.zeros((nv, nv))
        for j in range(m.njnt):
            a = m.jnt_dofadr[j]
            groups = {_FREE: ((0, 3), (3, 6)), _BALL: ((0, 3),)}.get(int(m.jnt_type[j]), ((0, 1),))
            for lo, hi in groups:  # engine_setconst.c set0: average the diagonal over translations / rotations
                avg[a + lo:a + hi, a + lo:a + hi] = 1.0 / (hi - lo)

        trn_joint, trn_tendon = int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_TENDON)

        def act_armature(trn: tuple[int, ...], i: int) -> float:
            # engine_core_util.c mj_actuatorArmature: every actuator on the object (the -2 sentinel's sum)
            k = np.isin(m.actuator_trntype, trn) & (m.actuator_trnid[:, 0] == i)
            return float(np.sum(m.actuator_armature[k] * m.actuator_gear[k, 0] ** 2))

        dof_arm = np.array([act_armature((trn_joint, int(mujoco.mjtTrn.mjTRN_JOINTINPARENT)), m.dof_jntid[i])
                            for i in range(nv)])
        ten_arm = np.array([act_armature((trn_tendon,), i) for i in range(m.ntendon)])

        ten_J = np.zeros((m.ntendon, nv))
        for t in range(m.ntendon):
            for w in range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t]):
                jnt = m.wrap_objid[w]
                if int(m.jnt_type[jnt]) not in (_HINGE, _SLIDE):
                    raise NotImplementedError("fixed tendons on free / ball joints")
                ten_J[t, m.jnt_dofadr[jnt]] += m.wrap_prm[w]
        moment = np.zeros((m.nu, nv))
        for i in range(m.nu):
            trn, tid, gear = int(m.actuator_trntype[i]), m.actuator_trnid[i, 0], m.actuator_gear[i, 0]
            if trn == trn_joint and int(m.jnt_type[tid]) in (_HINGE, _SLIDE):
                moment[i, m.jnt_dofadr[tid]] = gear
            elif trn == trn_tendon:
                moment[i] = gear * ten_J[tid]
            else:
                raise NotImplementedError(f"actuator {i}: transmission {mujoco.mjtTrn(trn)!r} on this joint")

        simple2 = m.body_simple == 2
        return cls(
            nbody=nb, nv=nv, ntendon=m.ntendon, nu=m.nu,
            body_moving=(m.body_dofnum[m.body_weldid] > 0) & (np.arange(nb) > 0),
            body_simple2=simple2, body_rootid=m.body_rootid.copy(), body_dofs=body_dofs, subtree=anc,
            dof_average=avg, dof_simple2=simple2[m.dof_bodyid], dof_bodyid=m.dof_bodyid.copy(),
            dof_act_armature=dof_arm, tendon_act_armature=ten_arm, ten_J=ten_J, actuator_moment=moment,
            geom_type=m.geom_type.copy(), cam_bodyid=m.cam_bodyid.copy(),
            cam_comid=np.where(m.cam_targetbodyid >= 0, m.cam_targetbodyid, m.cam_bodyid),
            light_bodyid=m.light_bodyid.copy(),
            light_comid=np.where(m.light_targetbodyid >= 0, m.light_targetbodyid, m.light_bodyid),
        )


jax.tree_util.register_static(Statics)


def with_fields(mx: mjx.Model, fields: dict[str, jax.Array]) -> mjx.Model:
    """``mx`` with one world's ``fields`` (MjModel shapes) in place, in ``mx``'s dtype and layout."""
    out = {}
    for k, v in fields.items():
        ref = getattr(mx, k)
        if _is_static(ref):
            raise ValueError(f"{k} is a static field of mjx.Model: it cannot change per world")
        out[k] = jnp.asarray(v, ref.dtype).reshape(ref.shape)
    return mx.tree_replace(out)


def at_qpos0(statics: Statics, mx: mjx.Model, fields: dict[str, jax.Array]) -> tuple[mjx.Model, mjx.Data]:
    """The model with ``fields`` and its data at ``qpos0`` after the position stage mj_setConst runs
    (engine_setconst.c set0: kinematics, com_pos, camlight with fixed cameras, composite inertia,
    tendons, transmissions). ``d``'s mass matrix holds the dof armature only; see :func:`mass_matrix`."""
    m = with_fields(mx, fields)
    d = mjx.make_data(m, impl=m.impl).replace(qpos=m.qpos0)
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    # set0 fixes every camera (and light) for mj_camlight: cam_*0 are then the plain offsets
    d = mjx.camlight(m.tree_replace({"cam_mode": np.zeros_like(m.cam_mode)}), d)
    d = mjx.crb(m, d)
    d = mjx.tendon(m, d)
    d = mjx.transmission(m, d)
    return m, d


def _mass(statics: Statics, m: mjx.Model, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """(dense M as mj_makeM builds it, dof_M0)."""
    mc = mjx.full_m(m, d) + jnp.diag(jnp.asarray(statics.dof_act_armature, d.qpos.dtype))
    dof_m0 = jnp.diagonal(mc)  # mj_setM0: armature + cdof' crb cdof, before the tendons' armature
    if statics.ntendon:
        jt = jnp.asarray(statics.ten_J, mc.dtype)
        arm = m.tendon_armature + jnp.asarray(statics.tendon_act_armature, mc.dtype)
        mc = mc + jt.T @ (arm[:, None] * jt)  # mj_tendonArmature
    return mc, dof_m0


def mass_matrix(statics: Statics, mx: mjx.Model, fields: dict[str, jax.Array]) -> jax.Array:
    """Dense (nv, nv) mass matrix at ``qpos0`` of the model with ``fields``, as ``mj_fullM`` after
    ``mj_makeM``: composite inertia, dof and tendon armature (and actuator armature). For the
    project's ``model.motor_invweight`` add h diag(dof_damping) + h ten_J' diag(tendon_damping) ten_J
    (``statics.ten_J``: fixed tendons' Jacobian is constant) and invert."""
    with jax.default_matmul_precision("highest"):
        m, d = at_qpos0(statics, mx, fields)
        return _mass(statics, m, d)[0]


def spd_inverse(a: jax.Array) -> jax.Array:
    """Inverse of a symmetric positive-definite (n, n) matrix: Gauss-Jordan without pivoting (stable for
    SPD: its pivots are an LDL' factor's), one loop step per pivot, so it compiles in constant time (an
    unrolled Cholesky solve, mjx_biped.cpu_linalg's, takes ~9 s at nv = 42 under -O0), with no LAPACK.

    The pivots go from the last dof to the first, each dof before its parents, as MuJoCo's own
    factorisation (mj_factorM, leaves first): on the soft welds' mass matrix (condition ~6e3) its float32
    error is ~10x smaller than root first (5e-6 against 4e-5 of the largest entry).
    """
    n = a.shape[-1]
    idx = jnp.arange(n)

    def pivot(i, a):
        k = n - 1 - i
        e = idx == k
        p = a[k, k]
        row = jnp.where(e, 1.0, a[k]) / p
        col = jnp.where(e, 0.0, a[:, k])
        a = a - col[:, None] * row[None, :]
        a = jnp.where(e[None, :], (-col / p)[:, None], a)
        return jnp.where(e[:, None], row[None, :], a)

    return jax.lax.fori_loop(0, n, pivot, a)


def bounds(statics: Statics, mx: mjx.Model, size: jax.Array) -> tuple[jax.Array, jax.Array]:
    """geom_rbound (ngeom,) and geom_aabb (ngeom, 6) from geom_size by type (mjCGeom::GetRBound,
    mjCGeom::ComputeAABB); meshes, height fields and SDFs keep ``mx``'s (their size is the asset's)."""
    g = mujoco.mjtGeom
    t = statics.geom_type
    s0, s1, s2 = size[:, 0], size[:, 1], size[:, 2]
    zero = jnp.zeros_like(s0)
    keep = np.isin(t, (g.mjGEOM_MESH, g.mjGEOM_HFIELD, g.mjGEOM_SDF))
    rb = jnp.select([t == g.mjGEOM_SPHERE, t == g.mjGEOM_CAPSULE, t == g.mjGEOM_CYLINDER, t == g.mjGEOM_ELLIPSOID,
                     t == g.mjGEOM_BOX],
                    [s0, s0 + s1, jnp.sqrt(s0 * s0 + s1 * s1), jnp.maximum(jnp.maximum(s0, s1), s2),
                     jnp.sqrt(s0 * s0 + s1 * s1 + s2 * s2)], zero)  # a plane's is 0
    rb = jnp.where(keep, mx.geom_rbound, rb)
    half = jnp.select([(t == g.mjGEOM_SPHERE)[:, None], (t == g.mjGEOM_CAPSULE)[:, None],
                       (t == g.mjGEOM_CYLINDER)[:, None]],
                      [jnp.stack([s0, s0, s0], -1), jnp.stack([s0, s0, s0 + s1], -1), jnp.stack([s0, s0, s1], -1)],
                      size)  # box, ellipsoid: the sizes themselves
    aabb = jnp.concatenate([jnp.zeros_like(half), half], -1)
    # a plane: (-MAXVAL, -MAXVAL, -MAXVAL) .. (MAXVAL, MAXVAL, 0) whatever its size
    plane = jnp.array([0.0, 0.0, -_MAXVAL / 2, _MAXVAL, _MAXVAL, _MAXVAL / 2], aabb.dtype)
    aabb = jnp.where((t == g.mjGEOM_PLANE)[:, None], plane, aabb)
    aabb = jnp.where(keep[:, None], jnp.reshape(mx.geom_aabb, aabb.shape), aabb)
    return rb, aabb


def derived(statics: Statics, mx: mjx.Model, fields: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """The fields MuJoCo derives from one world's primary fields, as ``mj_setConst`` at ``qpos0``.

    Args:
      statics: :meth:`Statics.of` the compiled model ``mx`` was put from.
      mx: an MJX-JAX model of that topology (``mjx.put_model(mj_model, impl="jax")``).
      fields: the world's primary fields in MjModel shapes, any of ``qpos0``, ``body_pos``, ``body_quat``,
        ``body_ipos``, ``body_iquat``, ``body_mass``, ``body_inertia``, ``jnt_pos``, ``jnt_axis``,
        ``geom_size``, ``geom_pos``, ``geom_quat``, ``site_pos``, ``cam_pos``, ``dof_armature``,
        ``tendon_armature``, ... (any array field of ``mx``; the others stay ``mx``'s).

    Returns:
      MjModel-shaped ``body_subtreemass``, ``body_invweight0``, ``dof_invweight0``, ``dof_M0``,
      ``actuator_acc0``, ``actuator_length0``, ``geom_rbound``, ``geom_aabb`` (centre, half sizes),
      and where the model has them ``tendon_invweight0``, ``tendon_length0``, ``cam_pos0``,
      ``cam_poscom0``, ``cam_mat0``, ``light_pos0``, ``light_poscom0``, ``light_dir0``.
      ``model.batch_model`` takes them (and the primaries) as rows.
    """
    with jax.default_matmul_precision("highest"):  # no TF32 on GPUs: M^-1 needs float32's digits
        return _derived(statics, mx, fields)


def _derived(statics: Statics, mx: mjx.Model, fields: dict[str, jax.Array]) -> dict[str, jax.Array]:
    m, d = at_qpos0(statics, mx, fields)
    mc, dof_m0 = _mass(statics, m, d)
    dt = mc.dtype
    out = {"body_subtreemass": jnp.asarray(statics.subtree, dt) @ m.body_mass}  # setFixed
    minv = spd_inverse(mc)
    inv_mass = 1.0 / jnp.maximum(_MINVAL, m.body_mass)

    # body_invweight0: A = J M^-1 J' of the body's Jacobian at its centre of mass (mj_jacBodyCom),
    # the translational and the rotational diagonal each averaged
    cdof = d.cdof
    off = d.xipos - d.subtree_com[statics.body_rootid]  # mj_jac: the point against the root's subtree com
    jacp = cdof[None, :, 3:] + jnp.cross(cdof[None, :, :3], off[:, None, :])
    mask = jnp.asarray(statics.body_dofs, dt)[..., None]
    jac = jnp.concatenate([jacp, jnp.broadcast_to(cdof[None, :, :3], jacp.shape)], -1) * mask  # (nbody, nv, 6)
    a = jnp.einsum("bvi,vw,bwi->bi", jac, minv, jac)
    biw = jnp.stack([a[:, :3].mean(-1), a[:, 3:].mean(-1)], -1)
    simple = jnp.stack([inv_mass, jnp.zeros_like(inv_mass)], -1)
    biw = jnp.where(statics.body_simple2[:, None], simple, biw)
    out["body_invweight0"] = jnp.where(statics.body_moving[:, None], biw, 0.0)

    out["dof_invweight0"] = jnp.where(statics.dof_simple2, inv_mass[statics.dof_bodyid],
                                      jnp.asarray(statics.dof_average, dt) @ jnp.diagonal(minv))
    out["dof_M0"] = dof_m0
    if statics.ntendon:
        jt = jnp.asarray(statics.ten_J, dt)
        out["tendon_invweight0"] = jnp.einsum("tv,vw,tw->t", jt, minv, jt)
        out["tendon_length0"] = d.ten_length
    moment = jnp.asarray(statics.actuator_moment, dt)
    out["actuator_acc0"] = jnp.linalg.norm(moment @ minv, axis=-1)  # |M^-1 moment|, M symmetric
    out["actuator_length0"] = d.actuator_length
    out["geom_rbound"], out["geom_aabb"] = bounds(statics, mx, m.geom_size)
    if len(statics.cam_bodyid):
        out["cam_pos0"] = d.cam_xpos - d.xpos[statics.cam_bodyid]
        out["cam_poscom0"] = d.cam_xpos - d.subtree_com[statics.cam_comid]
        out["cam_mat0"] = d.cam_xmat.reshape(-1, 9)
    if len(statics.light_bodyid):  # mj_camlight's fixed mode (MJX computes no lights)
        xmat = d.xmat[statics.light_bodyid]
        xpos = d.xpos[statics.light_bodyid] + jnp.einsum("lij,lj->li", xmat, m.light_pos)
        out["light_pos0"] = xpos - d.xpos[statics.light_bodyid]
        out["light_poscom0"] = xpos - d.subtree_com[statics.light_comid]
        out["light_dir0"] = jnp.einsum("lij,lj->li", xmat, m.light_dir)
    return out
