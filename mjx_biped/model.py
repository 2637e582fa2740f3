"""MuJoCo model of a walker: MJCF generated from a :class:`Morphology`, plus index metadata.

Modelling choices against the ODE original (reference/original-system.md section 1, A16, A24):
- The pelvis (torso + two hip blocks + any attachments) is one rigid group: ODE welds them with
  locked hinges; here they are child bodies without joints.
- Only the floor collides with the walker (the original drops every other pair). Feet and shanks
  have real contacts. The fall bodies (torso, hip blocks, thighs) take no contacts: their floor
  contact is detected geometrically (lowest box corner below z = 0, exactly when ODE's box-plane
  collider reports a contact) and ends the episode in the same step, so their contact force would
  never matter. This halves the contact slots MJX evaluates every step.
- Friction: ODE's slip-based (viscous) friction is replaced by MuJoCo's Coulomb pyramid with
  mu = 10 and impratio 200 (A16 fallback): stiff static friction and ~1 mm sinkage, close to ODE's
  stiff contact. Feet therefore do not creep as ODE's FDS slip allows; see tests/test_physics.py.
- Joint zeros are the start pose, and each hinge axis is chosen so that MuJoCo qpos/qvel equal
  ODE's hinge angle/rate (section 2.3): hips +y (thigh relative to pelvis), knees and ankles -y
  (parent relative to child).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import morphology as morph
from . import terrain
from .config import BodyConfig, ExperimentConfig, SimConfig

JOINTS = ("hip_L", "hip_R", "knee_L", "knee_R", "ankle_L", "ankle_R")
# Lateral body (body.lateral): the actuated roll joint between torso and pelvis, axis +x, so a
# positive angle leans the torso to the right (-y); and the passive roll ankles, axis +x in the foot.
LATERAL_JOINTS = ("hip_roll",)
PASSIVE_JOINTS = ("ankle_roll_L", "ankle_roll_R")
FALL_GEOMS = ("torso", "hip_L", "hip_R", "thigh_L", "thigh_R")
FOOT_GEOMS = ("foot_L", "foot_R")


@dataclass(frozen=True)
class Indices:
    """Static ids into the compiled model, shared by every individual of one topology."""

    jnt_qpos: np.ndarray      # (6,) qpos address per actuated joint (JOINTS [+ LATERAL_JOINTS]: 7)
    jnt_dof: np.ndarray       # (6,) dof address per actuated joint
    torso_body: int
    thigh_body: np.ndarray    # (2,) L, R
    foot_body: np.ndarray     # (2,) L, R
    knee_site: np.ndarray     # (2,) L, R: knee anchors, fixed in the thighs
    pelvis_site: int
    fall_geoms: np.ndarray    # (5,)
    foot_geoms: np.ndarray    # (2,)
    floor_geom: int
    hip_block_L: np.ndarray   # (3,) left hip-block centre in the root frame (fitness point, A21)
    passive_qpos: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))  # passive lateral ankles
    grid: terrain.Grid | None = None  # the rough terrain's height field, None on flat ground

    @property
    def lateral(self) -> bool:
        return len(self.jnt_qpos) > len(JOINTS)


def _v(x) -> str:
    return " ".join(f"{float(a):.9g}" for a in np.atleast_1d(x))


def _quat_y(theta: float) -> np.ndarray:
    return np.array([np.cos(theta / 2), 0.0, np.sin(theta / 2), 0.0])


def mjcf(m: morph.Morphology, body: BodyConfig, sim: SimConfig, motor_kv: float,
         grid: terrain.Grid | None = None) -> str:
    """MJCF text of one walker in its start pose (qpos = 0 is the start pose).

    ``motor_kv`` is the velocity-servo gain, 1 / ODE motor CFM (section 1). ``grid``: the rough
    terrain's height field (its heights are set after compiling), None for the flat floor.
    """
    z_h = m.hip_height(body.start_height)
    inert = body.inertia
    mass = morph._MASS
    coll = 'contype="1" conaffinity="0"'
    out = []
    a = out.append
    a(f'<mujoco model="biped_{m.name}">')
    a('  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>')
    a(f'  <option timestep="{sim.timestep:.9g}" integrator="implicitfast" solver="Newton" '
      f'iterations="{sim.iterations}" ls_iterations="{sim.ls_iterations}" cone="pyramidal" '
      f'impratio="{sim.impratio:.9g}"><flag eulerdamp="disable"/></option>')
    a('  <default>')
    a(f'    <geom contype="0" conaffinity="0" condim="3" friction="{sim.friction:.9g} 0.005 0.0001" '
      f'solref="{sim.contact_timeconst:.9g} 1"/>')
    a(f'    <joint type="hinge" limited="true" solreflimit="{sim.contact_timeconst:.9g} 1"/>')
    a('  </default>')
    # Visual-only assets (for replays/filmstrips); physics ignores them.
    a('  <visual><global offwidth="1280" offheight="720"/><quality shadowsize="2048"/></visual>')
    a('  <asset><texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" rgb2="0.6 0.6 0.6" '
      'width="256" height="256"/><texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.85 1" '
      'rgb2="1 1 1" width="64" height="64"/><material name="grid" texture="grid" texrepeat="8 8" texuniform="true"/>')
    if grid is not None:
        a(f'    <hfield name="terrain" nrow="{grid.nrow}" ncol="{grid.ncol}" size="{_v(grid.size)}"/>')
    a('  </asset>')
    a('  <worldbody>')
    a('    <light pos="0 -2 4" dir="0 0.4 -1" directional="true"/>')
    # On rough ground the plane is only drawn; the height field (data set by build) is the ground.
    faint = ' rgba="1 1 1 0.3"' if grid is not None else ""
    a(f'    <geom name="floor" type="plane" size="0 0 1" contype="0" conaffinity="{int(grid is None)}" '
      f'material="grid"{faint}/>')
    if grid is not None:
        a(f'    <geom name="terrain" type="hfield" hfield="terrain" pos="{_v(grid.centre)} 0" contype="0" '
          'conaffinity="1" rgba="0.55 0.5 0.42 1"/>')
    a(f'    <body name="pelvis" pos="0 0 {z_h:.9g}">')
    a('      <freejoint name="root"/>')
    a('      <camera name="side" mode="trackcom" pos="0 -1.9 -0.12" xyaxes="1 0 0 0 0.05 1"/>')
    a('      <site name="pelvis" size="0.01"/>')
    tsize = (morph.SIDE, morph.SIDE, morph.TORSO_LENGTH)
    a(f'      <body name="torso" pos="0 0 {morph.TORSO_LENGTH / 2:.9g}">')
    if body.lateral:
        r = np.deg2rad(body.hip_roll_range)
        a(f'        <joint name="hip_roll" pos="0 0 {-morph.TORSO_LENGTH / 2:.9g}" axis="1 0 0" range="{_v((-r, r))}"/>')
    a(f'        <inertial pos="0 0 0" mass="{mass["torso"]}" '
      f'fullinertia="{_v(morph.segment_inertia("torso", mass["torso"], tsize, inert))}"/>')
    a(f'        <geom name="torso" type="box" size="{_v(np.array(tsize) / 2)}" rgba="0.7 0.15 0.15 1"/>')
    a('      </body>')
    for s, side in (("L", 1), ("R", -1)):
        a(f'      <body name="hipblock_{s}" pos="0 {side * morph.HIP_BLOCK_Y:.9g} 0">')
        a(f'        <inertial pos="0 0 0" mass="{mass["hip"]}" '
          f'fullinertia="{_v(morph.segment_inertia("hip_" + s, mass["hip"], morph.HIP_BLOCK, inert))}"/>')
        a(f'        <geom name="hip_{s}" type="box" size="{_v(np.array(morph.HIP_BLOCK) / 2)}"/>')
        a('      </body>')
    for att in m.attachments:
        a(f'      <body name="{att.name}" pos="{_v(att.pos)}">')
        a(f'        <inertial pos="0 0 0" mass="{att.mass:.9g}" diaginertia="{_v(att.inertia)}"/>')
        size = att.size if att.kind == "sphere" else np.array(att.size) / 2
        # Large attachments are drawn translucent (the 20 m bt sphere invisible) so the legs show.
        alpha = 0.0 if max(att.size) > 5 else 0.25
        a(f'        <geom name="{att.name}" type="{att.kind}" size="{_v(size)}" rgba="0.9 0.8 0.5 {alpha}" {coll}/>')
        a('      </body>')
    for s, side in (("L", 1), ("R", -1)):
        a(_leg_xml(m, s, side, np.array([0.0, side * morph.HIP_Y, -m.hip_anchor_dz]), inert, coll, body))
    a('    </body>')
    a('  </worldbody>')
    a('  <actuator>')
    for j in JOINTS + (LATERAL_JOINTS if body.lateral else ()):
        a(f'    <velocity name="{j}" joint="{j}" kv="{motor_kv:.9g}"/>')
    a('  </actuator>')
    a('</mujoco>')
    return "\n".join(out)



def terrain_grid(m: morph.Morphology, sim: SimConfig) -> terrain.Grid | None:
    """The rough terrain's grid for this body (heights scale with its leg length), or None."""
    return terrain.grid(sim, m.leg_length) if sim.terrain == "rough" else None


def _leg_xml(m: morph.Morphology, s: str, side: int, anchor: np.ndarray, inert: str, coll: str,
             body: BodyConfig) -> str:
    """Nested thigh -> shank -> foot bodies, each framed at its box centre with the pose's pitch."""
    p = morph.leg_points(m, side, anchor)
    pose = m.pose[0 if side > 0 else 1]
    i = 0 if side > 0 else 1
    segs = [
        ("thigh", p["thigh"], pose[0], p["hip"], (0.0, 1.0, 0.0), m.hip_range[i], (morph.SIDE, morph.SIDE, m.thigh), "hip"),
        ("shank", p["shank"], pose[1], p["knee"], (0.0, -1.0, 0.0), m.knee_range[i], (morph.SIDE, morph.SIDE, m.shank), "knee"),
        ("foot", p["foot"], pose[2], p["ankle"], (0.0, -1.0, 0.0), m.ankle_range[i], (m.foot, morph.FOOT_WIDTH, morph.FOOT_HEIGHT), "ankle"),
    ]
    lines: list[str] = []
    parent_pos, parent_pitch = np.zeros(3), 0.0
    indent = "      "
    for k, (seg, centre, pitch, jpos, axis, rng, size, jname) in enumerate(segs):
        r_parent = morph._rot_y(parent_pitch)
        local = r_parent.T @ (centre - parent_pos)
        rel = pitch - parent_pitch
        r_self = morph._rot_y(pitch)
        jlocal = r_self.T @ (jpos - centre)
        lines.append(f'{indent}<body name="{seg}_{s}" pos="{_v(local)}" quat="{_v(_quat_y(rel))}">')
        lines.append(f'{indent}  <joint name="{jname}_{s}" pos="{_v(jlocal)}" axis="{_v(axis)}" range="{_v(rng)}"/>')
        if seg == "foot" and body.lateral:
            # Passive lateral ankle: a spring-damper roll hinge at the ankle anchor, unactuated.
            r = np.deg2rad(body.ankle_roll_range)
            lines.append(f'{indent}  <joint name="ankle_roll_{s}" pos="{_v(jlocal)}" axis="1 0 0" range="{_v((-r, r))}" '
                         f'stiffness="{body.ankle_roll_stiffness:.9g}" damping="{body.ankle_roll_damping:.9g}"/>')
        ms = morph._MASS[seg]
        lines.append(f'{indent}  <inertial pos="0 0 0" mass="{ms}" '
                     f'fullinertia="{_v(morph.segment_inertia(f"{seg}_{s}", ms, size, inert))}"/>')
        gcoll = coll if seg in ("shank", "foot") else ""
        rgba = {"thigh": "0.2 0.35 0.8 1", "shank": "0.15 0.6 0.25 1", "foot": "0.95 0.55 0.1 1"}[seg]
        lines.append(f'{indent}  <geom name="{seg}_{s}" type="box" size="{_v(np.array(size) / 2)}" rgba="{rgba}" {gcoll}/>')
        if seg == "thigh":
            lines.append(f'{indent}  <site name="knee_{s}" pos="{_v(r_self.T @ (p["knee"] - centre))}" size="0.01"/>')
        parent_pos, parent_pitch = centre, pitch
        indent += "  "
    for k in range(len(segs)):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    return "\n".join(lines)


def morphology_of(cfg: ExperimentConfig, leg_multiplier: float | None = None) -> morph.Morphology:
    b = cfg.body
    return morph.get(b.morphology, b.leg_multiplier if leg_multiplier is None else leg_multiplier,
                     incremental=b.leg_gene, start_height=b.start_height, counterweight=b.counterweight)


def build(cfg: ExperimentConfig, leg_multiplier: float | None = None, run: int = 0) -> tuple[mujoco.MjModel, Indices]:
    """Compile the walker for ``cfg.body`` (optionally at another leg multiplier) with ``cfg.sim``;
    on rough ground, run ``run``'s terrain (seed ``sim.terrain_seed + run``)."""
    return build_morphology(morphology_of(cfg, leg_multiplier), cfg, run)


def terrain_data(cfg: ExperimentConfig, runs: np.ndarray) -> np.ndarray:
    """(len(runs), nhfielddata) height-field data of each run's terrain (rough ground only)."""
    g = terrain_grid(morphology_of(cfg, cfg.body.leg_multiplier), cfg.sim)
    return np.stack([terrain.heights(cfg.sim, g, cfg.sim.terrain_seed + int(r)) for r in np.atleast_1d(runs)])


def build_morphology(m: morph.Morphology, cfg: ExperimentConfig, run: int = 0) -> tuple[mujoco.MjModel, Indices]:
    # The terrain is the configured body's (its heights scale with body.leg_multiplier's leg length),
    # the same ground for every individual of a run whatever its own leg gene.
    ref = morphology_of(cfg, cfg.body.leg_multiplier)
    xml = mjcf(m, cfg.body, cfg.sim, 1.0 / cfg.controller.motor_cfm, terrain_grid(ref, cfg.sim))
    model = mujoco.MjModel.from_xml_string(xml)
    if cfg.sim.terrain == "rough":
        model.hfield_data[:] = terrain_data(cfg, np.array([run]))[0]
    return model, indices(model, terrain_grid(ref, cfg.sim))


def indices(model: mujoco.MjModel, grid: terrain.Grid | None = None) -> Indices:
    def jid(n):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)

    def bid(n):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)

    def gid(n):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)

    def sid(n):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n)

    lateral = jid(LATERAL_JOINTS[0]) >= 0
    j = np.array([jid(n) for n in JOINTS + (LATERAL_JOINTS if lateral else ())])
    passive = np.array([jid(n) for n in PASSIVE_JOINTS]) if lateral else np.zeros(0, int)
    hipL = model.body_pos[bid("hipblock_L")].copy()
    return Indices(
        jnt_qpos=model.jnt_qposadr[j].astype(np.int32),
        jnt_dof=model.jnt_dofadr[j].astype(np.int32),
        torso_body=bid("torso"),
        thigh_body=np.array([bid("thigh_L"), bid("thigh_R")]),
        foot_body=np.array([bid("foot_L"), bid("foot_R")]),
        knee_site=np.array([sid("knee_L"), sid("knee_R")]),
        pelvis_site=sid("pelvis"),
        fall_geoms=np.array([gid(n) for n in FALL_GEOMS]),
        foot_geoms=np.array([gid(n) for n in FOOT_GEOMS]),
        floor_geom=gid("floor"),
        hip_block_L=hipL,
        passive_qpos=model.jnt_qposadr[passive].astype(np.int32),
        grid=grid,
    )


# Fields a leg-multiplier change touches that are affine in the multiplier (every length scales with
# it and the start height is affine in it). Every other field that differs between multipliers is
# derived from these by MuJoCo's mj_setConst (inverse weights, bounding volumes, camera and light
# offsets, ...). Masses and inertia tensors never scale (section 2.1).
LEG_LINEAR_FIELDS = ("qpos0", "qpos_spring", "body_pos", "body_ipos", "jnt_pos", "geom_size", "geom_pos", "site_pos")


def _array_fields(m: mujoco.MjModel) -> list[str]:
    import mujoco.mjx as _mjx

    names = _mjx.Model.__dataclass_fields__
    return [f for f in names if isinstance(getattr(m, f, None), np.ndarray) and getattr(m, f).dtype.kind == "f"]


class LegFields:
    """Per-individual model fields for any leg multipliers in [1, 2], without recompiling.

    Two anchor models (multiplier 1 and 2) are compiled once per body; an individual's affine
    fields are interpolated between them and MuJoCo's own ``mj_setConst`` recomputes the derived
    ones (inverse weights, bounding volumes, ...) on a scratch copy: ~50 us per individual on the
    host, one XLA program for every multiplier. tests/test_morphology.py checks the result field
    by field, and over a trajectory, against models compiled one by one.
    """

    def __init__(self, cfg: ExperimentConfig):
        import copy

        self.m1, self.idx = build(cfg, 1.0)
        self.m2, _ = build(cfg, 2.0)
        self.fields = tuple(f for f in _array_fields(self.m1)
                            if not np.array_equal(getattr(self.m1, f), getattr(self.m2, f)))
        self._scratch = copy.deepcopy(self.m1)
        self._data = mujoco.MjData(self._scratch)

    def __call__(self, multipliers: np.ndarray, fields: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Stacked ``fields`` (default: those the multiplier changes), each (N, ...), for N
        multipliers clamped to [1, 2]."""
        mult = np.clip(np.asarray(multipliers, np.float64).reshape(-1), 1.0, 2.0)
        fields = self.fields if fields is None else fields
        out = {f: np.empty((mult.size,) + getattr(self.m1, f).shape) for f in fields}
        s = self._scratch
        for i, k in enumerate(mult):
            a = k - 1.0
            for f in LEG_LINEAR_FIELDS:
                lo, hi = getattr(self.m1, f), getattr(self.m2, f)
                getattr(s, f)[:] = lo + a * (hi - lo)
            mujoco.mj_setConst(s, self._data)
            for f in fields:
                out[f][i] = getattr(s, f)
        return out


def batch_model(mx, fields: dict[str, np.ndarray]):
    """An ``mjx.Model`` whose ``fields`` carry a leading world axis, and its vmap in_axes tree.

    ``fields`` hold MjModel-shaped rows; each is reshaped to the ``mjx.Model``'s own layout of the
    field (MJX-Warp stores ``geom_aabb`` as (ngeom, 2, 3), MuJoCo as (ngeom, 6): centre, half sizes).
    """
    import jax
    import jax.numpy as jnp

    def rows(f, v):
        ref = getattr(mx, f)
        return jnp.asarray(v, ref.dtype).reshape((np.shape(v)[0],) + ref.shape)

    mb = mx.tree_replace({f: rows(f, v) for f, v in fields.items()})
    axes = jax.tree.map(lambda _: None, mx).tree_replace({f: 0 for f in fields})
    return mb, axes
