"""setconst: MuJoCo's derived model fields in JAX, checked against MuJoCo itself (mj_setConst and the compiler).

Tolerance: every field to a relative 1e-4 of MuJoCo's (float64). The JAX side runs in float32 (eps 1.2e-7) and
inverts the mass matrix, whose condition number (light hip blocks on soft welds, the code's heavy literal
inertias; condition up to ~6e3) turns into errors of up to 2e-5 here; the mistakes these tests guard against (a
Jacobian taken at the body origin instead of its centre of mass, a missing armature term, unaveraged free-joint
dofs, a frame from the wrong rotation) move the fields by 3e-3 or more.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_biped import config
from mjx_biped.physics import model, morphology as morph, setconst

RTOL = 1e-4
WORLDS = 3
BODIES = {"def": {"body": {"morphology": "def"}}, "sq": {"body": {"morphology": "sq"}},
          "bt": {"body": {"morphology": "bt"}},
          "welds": {"body": {"welds": "ode"}},                    # a fixed tendon (block R's weld)
          "rows": {"body": {"joint_compliance": "ode_rows"}}}     # 30 joint equalities, nv = 42
PRIMARY = ("qpos0", "body_pos", "body_quat", "body_ipos", "body_iquat", "body_mass", "body_inertia", "jnt_pos",
           "geom_size", "geom_pos", "site_pos", "dof_armature", "tendon_armature", "light_pos")
# What mj_setConst derives from those (geom_rbound / geom_aabb are the compiler's: tests on recompiled models).
SETCONST = ("body_subtreemass", "body_invweight0", "dof_invweight0", "dof_M0", "tendon_invweight0", "tendon_length0",
            "actuator_acc0", "actuator_length0", "cam_pos0", "cam_poscom0", "cam_mat0", "light_pos0", "light_poscom0",
            "light_dir0")


def _primaries(ms: list[mujoco.MjModel]) -> dict[str, jax.Array]:
    """The primary fields of each model, stacked over a leading world axis."""
    keys = [k for k in PRIMARY if getattr(ms[0], k).size]
    return {k: jnp.asarray(np.stack([getattr(m, k) for m in ms]), jnp.float32) for k in keys}


def _close(got, want, what: str, rtol: float = RTOL) -> None:
    """Assert ``got`` matches ``want`` elementwise to ``rtol`` (zeros to 1e-3 rtol x the field's largest entry,
    a plane's 1e10 bounding box aside)."""
    got, want = np.asarray(got, np.float64).reshape(np.shape(want)), np.asarray(want, np.float64)
    scale = np.abs(want[np.abs(want) < 1e9]).max(initial=0.0)
    np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * 1e-3 * scale, err_msg=what)


@pytest.fixture(scope="module", params=list(BODIES))
def body(request):
    """One project model, its statics and MJX model, and derived() jitted over WORLDS worlds (one compile each)."""
    m, _ = model.build(config.resolve(BODIES[request.param]))
    statics = setconst.Statics.of(m)
    mx = mjx.put_model(m, impl="jax")
    fn = jax.jit(jax.vmap(setconst.derived, in_axes=(None, None, 0)))
    return request.param, m, statics, mx, fn


def _name(m, obj, i):
    return mujoco.mj_id2name(m, obj, i) or ""


def perturbed(m: mujoco.MjModel, rng: np.random.Generator) -> mujoco.MjModel:
    """A copy of ``m`` with the body genes' kind of change, and mj_setConst's fields recomputed by MuJoCo.

    Masses x [0.5, 2]; each leg segment's (and attachment's) position, joint anchors, geoms and sites x [0.7, 1.5];
    its centre of mass moved by up to 2 cm (so that the Jacobian point matters); its inertia tensor plus a random
    positive semi-definite one (principal axes by numpy, any frame being as good); extra armature; the start pose
    turned by up to 0.1 rad per hinge.
    """
    m2 = copy.deepcopy(m)
    body = mujoco.mjtObj.mjOBJ_BODY
    legs = [b for b in range(1, m.nbody) if _name(m, body, b).split("_")[0] in ("thigh", "shank", "foot", "base",
                                                                                 "counterweight", "sphere")]
    m2.body_mass[1:] *= rng.uniform(0.5, 2.0, m.nbody - 1)
    for b in legs:
        k = rng.uniform(0.7, 1.5)
        m2.body_pos[b] *= k
        m2.jnt_pos[m.jnt_bodyid == b] *= k
        m2.geom_pos[m.geom_bodyid == b] *= k
        m2.geom_size[m.geom_bodyid == b] *= k
        m2.site_pos[m.site_bodyid == b] *= k
        m2.body_ipos[b] += rng.uniform(-0.02, 0.02, 3)
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, m.body_iquat[b])
        r = r.reshape(3, 3)
        full = r @ np.diag(m.body_inertia[b]) @ r.T
        g = rng.normal(size=(3, 3))
        full += 0.3 * np.trace(full) / np.trace(g @ g.T) * g @ g.T
        lam, vec = np.linalg.eigh(full)
        vec[:, 0] *= np.sign(np.linalg.det(vec))
        mujoco.mju_mat2Quat(m2.body_iquat[b], vec.reshape(-1))
        m2.body_inertia[b] = lam
    m2.dof_armature[:] += rng.uniform(0.0, 0.05, m.nv)
    m2.tendon_armature[:] += rng.uniform(0.0, 0.05, m.ntendon)
    hinge = m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
    m2.qpos0[m.jnt_qposadr[hinge]] += rng.uniform(-0.1, 0.1, hinge.sum())
    mujoco.mj_setConst(m2, mujoco.MjData(m2))
    return m2


def test_derived_matches_mj_setconst(body):
    """Three worlds at once (vmap): the model as built and two perturbed copies, each against mj_setConst."""
    name, m, statics, mx, fn = body
    rng = np.random.default_rng(sum(map(ord, name)))
    ref = copy.deepcopy(m)
    mujoco.mj_setConst(ref, mujoco.MjData(ref))  # model.build overwrites some dof_invweight0 (motor_invweight)
    worlds = [ref] + [perturbed(m, rng) for _ in range(WORLDS - 1)]
    out = fn(statics, mx, _primaries(worlds))
    assert set(out) >= {f for f in SETCONST if getattr(m, f).size}
    for w, mw in enumerate(worlds):
        for f in SETCONST:
            if getattr(m, f).size:
                _close(out[f][w], getattr(mw, f), f"{name} world {w}: {f}")
    # mj_setConst leaves the bounding volumes alone (test_a_recompiled_body_matches_the_compiler checks them)
    _close(out["geom_rbound"][0], m.geom_rbound, f"{name}: geom_rbound of the model as built")
    if name == "welds":  # the perturbation must move what it tests (here, beyond float32 noise)
        assert np.abs(worlds[1].tendon_invweight0 / worlds[0].tendon_invweight0 - 1).max() > 1e-2


def test_mass_matrix_matches_mj_fullM():
    """Dense M at qpos0 with dof and tendon armature (the soft welds' model), two worlds at once."""
    m, _ = model.build(config.resolve(BODIES["welds"]))
    worlds = [perturbed(m, np.random.default_rng(k)) for k in (1, 2)]
    statics, mx = setconst.Statics.of(m), mjx.put_model(m, impl="jax")
    got = jax.jit(jax.vmap(lambda f: setconst.mass_matrix(statics, mx, f)))(_primaries(worlds))
    for w, mw in enumerate(worlds):
        d = mujoco.MjData(mw)
        mujoco.mj_forward(mw, d)
        want = np.zeros((mw.nv, mw.nv))
        mujoco.mj_fullM(mw, d, want)
        scale = np.abs(want).max()
        np.testing.assert_allclose(got[w], want, rtol=RTOL, atol=1e-6 * scale)
        assert np.abs(mw.tendon_armature).max() > 0  # the tendon term is in play


def test_a_recompiled_body_matches_the_compiler(body):
    """Leg multipliers 1, 1.5, 1.9 compiled from their MJCF: every field the compiler derives from the changed
    primaries (inverse weights, bounding volumes, camera and light offsets) comes out of derived()."""
    name, m, statics, mx, fn = body
    cfg = config.resolve(BODIES[name])
    raw = [mujoco.MjModel.from_xml_string(model.mjcf(model.morphology_of(cfg, k), cfg.body, cfg.sim,
                                                     1.0 / cfg.controller.motor_cfm)) for k in (1.0, 1.5, 1.9)]
    out = fn(statics, mx, _primaries(raw))
    derived_here = set(SETCONST) | {"geom_rbound", "geom_aabb"}
    changed = [f for f in model.array_fields(raw[0]) if not np.array_equal(getattr(raw[0], f), getattr(raw[2], f))]
    assert set(changed) <= set(PRIMARY) | {"qpos_spring"} | derived_here, changed
    assert {"geom_rbound", "geom_aabb", "body_invweight0", "actuator_acc0"} <= set(changed)
    for w, mw in enumerate(raw):
        for f in sorted(derived_here):
            if getattr(m, f).size:
                _close(out[f][w], getattr(mw, f), f"{name} x{(1.0, 1.5, 1.9)[w]}: {f}")


# Every geom type derived() bounds, and the joint kinds and options the walkers lack: a ball joint (its dofs
# averaged), a slide-only body (body_simple == 2: 1 / mass, its armature left out), a geared motor, a camera on
# a target body's subtree com and a light tracking a moving body's (set0 fixes both).
MISC_XML = """<mujoco><default><geom contype="0" conaffinity="0"/></default><worldbody>
  <geom type="plane" size="{s0} {s0} 1"/>
  <light pos="0 0 3"/>
  <body name="root" pos="0 0 1"><freejoint/>
    <geom type="sphere" size="{s0}"/><geom type="capsule" size="{s1} {s0}" pos="0.1 0 0"/>
    <light mode="trackcom" pos="0 0 1" dir="0 1 -1"/>
    <body pos="0 0 {s2}"><joint type="ball"/><geom type="cylinder" size="{s0} {s2}" pos="0 0.2 0"/>
      <body pos="0 {s1} 0"><joint name="h" axis="0 1 0" armature="0.01"/>
        <geom type="ellipsoid" size="{s1} {s0} {s2}"/><geom type="box" size="{s2} {s1} {s0}" euler="0.1 0.2 0.3"/></body>
    </body>
  </body>
  <body pos="1 0 {s1}"><joint type="slide" axis="1 0 0" armature="0.1"/><joint type="slide" axis="0 1 0"/>
    <geom type="box" size="{s0} {s1} {s2}"/></body>
  <camera mode="targetbodycom" target="root" pos="0 -2 1"/>
</worldbody><actuator><motor joint="h" gear="2"/></actuator></mujoco>"""


def test_bounds_and_other_joint_kinds_match_the_compiler():
    """geom_rbound and geom_aabb (centre, half sizes) of a plane, sphere, capsule, cylinder, ellipsoid and box,
    and every mj_setConst field, against models compiled at other sizes (masses and inertias from the geoms)."""
    sizes = [(0.1, 0.2, 0.3), (0.37, 0.05, 1.3), (2.0, 0.9, 0.011)]
    ms = [mujoco.MjModel.from_xml_string(MISC_XML.format(s0=a, s1=b, s2=c)) for a, b, c in sizes]
    m = ms[0]
    assert set(m.jnt_type) == {0, 1, 2, 3} and (m.body_simple == 2).any()  # free, ball, slide, hinge
    assert set(m.geom_type) >= {int(getattr(mujoco.mjtGeom, f"mjGEOM_{t}")) for t in
                                ("PLANE", "SPHERE", "CAPSULE", "CYLINDER", "ELLIPSOID", "BOX")}
    statics, mx = setconst.Statics.of(m), mjx.put_model(m, impl="jax")
    out = jax.jit(jax.vmap(setconst.derived, in_axes=(None, None, 0)))(statics, mx, _primaries(ms))
    for w, mw in enumerate(ms):
        assert not np.array_equal(mw.geom_rbound, ms[(w + 1) % 3].geom_rbound)
        _close(out["geom_rbound"][w], mw.geom_rbound, f"world {w}: geom_rbound", rtol=1e-6)
        _close(out["geom_aabb"][w], mw.geom_aabb, f"world {w}: geom_aabb", rtol=1e-6)
        for f in SETCONST:
            if getattr(m, f).size:
                _close(out[f][w], getattr(mw, f), f"world {w}: {f}")


def _tensors(n: int, rng: np.random.Generator) -> np.ndarray:
    """The code's literal tensors, some degenerate ones, and ``n`` random ones (half nearly diagonal, half turned
    at random), each a physical inertia (A + B >= C)."""
    out = [list(v) for v in morph._INERTIA.values()]
    out += [[2, 2, 1, 0, 0, 0], [1, 2, 2, 0, 0, 0], [1, 1.5, 2, 0, 0, 0], [0.3, 0.3, 0.3, 0, 0, 0]]
    for k in range(n):
        while True:
            d = rng.uniform(0.1, 2.0, 3)
            if d.sum() - 2 * d.max() > 0.05:
                break
        if k % 2:
            a = np.diag(d) + 0.02 * rng.normal(size=(3, 3))
            a = (a + a.T) / 2
        else:
            q = rng.normal(size=4)
            r = np.zeros(9)
            mujoco.mju_quat2Mat(r, q / np.linalg.norm(q))
            r = r.reshape(3, 3)
            a = r @ np.diag(d) @ r.T
        out.append([a[0, 0], a[1, 1], a[2, 2], a[0, 1], a[0, 2], a[1, 2]])
    return np.array(out)


@pytest.mark.fast
def test_principal_inertia_is_the_compilers():
    """Moments and frame of <inertial fullinertia=...> as MuJoCo compiles them (its quaternion, sign included),
    and R diag(I) R' gives the tensor back."""
    full = _tensors(60, np.random.default_rng(7))
    xml = ('<mujoco><compiler inertiafromgeom="false"/><worldbody>'
           + "".join(f'<body><freejoint/><inertial pos="0 0 0" mass="1" fullinertia="{" ".join(f"{v:.17g}" for v in t)}"/>'
                     "</body>" for t in full) + "</worldbody></mujoco>")
    mm = mujoco.MjModel.from_xml_string(xml)
    inertia, iquat = jax.jit(setconst.principal_inertia)(jnp.asarray(full, jnp.float32))
    _close(inertia, mm.body_inertia[1:], "body_inertia", rtol=1e-5)
    np.testing.assert_allclose(iquat, mm.body_iquat[1:], atol=3e-4, err_msg="body_iquat")
    back = np.asarray(setconst.full_tensor(inertia, iquat))
    assert (np.abs(back - full) <= 2e-6 * full[:, :3].sum(-1, keepdims=True)).all()  # to 2e-6 of each trace
    assert np.all(np.diff(np.asarray(inertia), axis=-1) <= 0)  # decreasing, as MuJoCo's
    r = np.asarray(jax.vmap(setconst._quat2mat)(iquat))
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-5)  # a right-handed frame


def test_statics_refuse_what_derived_does_not_reproduce():
    connect = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="a"><freejoint/><geom size="0.1"/></body></worldbody>'
        '<equality><connect body1="a" anchor="0 0 0"/></equality></mujoco>')
    with pytest.raises(NotImplementedError, match="connect"):
        setconst.Statics.of(connect)
    with pytest.raises(ValueError, match="static"):  # the tree is the topology's, the same in every world
        setconst.with_fields(mjx.put_model(connect, impl="jax"), {"body_parentid": np.zeros(2, np.int32)})
