"""MuJoCo model of a walker: MJCF generated from a :class:`Morphology`, plus index metadata.

Modelling choices against the ODE original (docs/deviations.md, A16, A24):
- The pelvis (torso + two hip blocks + any attachments) is one rigid group: ODE welds them with
  locked hinges; here they are child bodies without joints.
- Only the floor collides with the walker (the original drops every other pair). Feet and shanks
  have real contacts (with the ODE contact models, at their corners). The fall bodies (torso, hip
  blocks, thighs) take no contacts: their floor contact is detected geometrically (lowest box
  corner below z = 0, exactly when ODE's box-plane collider reports a contact) and ends the
  episode in the same step, so their contact force would never matter. This halves the contact
  slots MJX evaluates every step.
- Contacts (``sim.friction_model``, A16): "coulomb" is MuJoCo's pyramid with mu = 10 and impratio
  200: stiff static friction and ~1 mm sinkage. The ODE models emulate ODE's contact joint row by
  row (:func:`ode_rows`): the normal row is ODE's soft row (ERP, CFM: a spring of ERP/(h CFM) per
  contact point); "ode_slip_implicit" adds ODE's slip friction rows to the same solve (elliptic
  cone, impratio = CFM/slip); "ode_slip" keeps frictionless solver contacts and applies the slip
  force at ODE's box-plane contact points (rollout.slip_friction). With either ODE model a box
  touches the floor at its corners (a tiny sphere at each: ODE's contact set, the same in MJX and
  native MuJoCo).
- Joints (``body.joint_compliance``, A24): "rigid" hinges, or "ode": each leg's translational
  compliance (ODE's soft hip, knee and ankle rows in series) as two sagittal slides at the hip, and
  ODE's soft joint stops.
- Welds (``body.welds``, A24, issue 27): the pelvis group rigid, or "ode": the code's locked hinges
  as ODE rows: the hip blocks pitch against the torso and each other (block R a child of block L,
  so all three welds stay in one tree branch), and the heavy attachment (sq base, bt counterweight)
  hangs on two welds in series (sagittal slides and pitch); the motors' saturation test then sees
  the dampers (:func:`motor_invweight`).
- The legs (``body.leg_geometry``, section 2.4): as the body table says ("clean", the left leg the
  right one mirrored), or as the code builds them ("code": def and sq's raised left foot 7.8 mm up
  its shank, for good; bt's shanks 14 mm further in).
- Joint zeros are the start pose, and each hinge axis is chosen so that MuJoCo qpos/qvel equal
  ODE's hinge angle/rate (section 2.3): hips +y (thigh relative to pelvis), knees and ankles -y
  (parent relative to child).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from .. import genotype
from ..config import BodyConfig, ExperimentConfig, SimConfig
from . import morphology as morph
from . import terrain

JOINTS = ("hip_L", "hip_R", "knee_L", "knee_R", "ankle_L", "ankle_R")
# Lateral body (body.lateral): the actuated roll joint between torso and pelvis, axis +x, so a
# positive angle leans the torso to the right (-y); and the passive roll ankles, axis +x in the foot.
LATERAL_JOINTS = ("hip_roll",)
PASSIVE_JOINTS = ("ankle_roll_L", "ankle_roll_R")
FALL_GEOMS = ("torso", "hip_L", "hip_R", "thigh_L", "thigh_R")
FOOT_GEOMS = ("foot_L", "foot_R")
LEG_SLIDES = ("sag_x", "sag_z")  # body.joint_compliance = "ode": per leg, suffix _L / _R
WELD_PITCH = "weld_pitch"  # body.welds = "ode": hip block L against the torso (_L), R against L (_LR)
# body.welds = "ode_3d" adds the welds' other two rows as hinges of their own, named like the pitch's:
# yaw, a rotational row like pitch, and roll, the locked hinge's own axis (x, [CODE-SQ] l.527-548), held by
# its stops lo = hi = 0, which ODE makes one bilateral row (joint.cpp addLimot: lo = -inf, hi = inf) of the
# same ERP and CFM: all three the same spring-damper.
WELD_ROLL = "weld_roll"
WELD_AXES = {"ode": ((WELD_PITCH, "0 1 0"),),
             "ode_3d": ((WELD_PITCH, "0 1 0"), (WELD_ROLL, "1 0 0"), ("weld_yaw", "0 0 1"))}
SOFT_WELDS = tuple(WELD_AXES)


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
    foot_geoms: np.ndarray    # (2,) the foot boxes
    # (2, K): the geoms whose floor contacts are foot L / R's (the boxes, or their corner points)
    foot_contacts: np.ndarray
    # A foot's floor contact starts this high above the floor (the corner points' radius, or 0 for the boxes).
    foot_level: float
    floor_geom: int
    hip_block_L: np.ndarray   # (3,) left hip-block centre in the root frame (fitness point, A21)
    passive_qpos: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))  # passive lateral ankles
    # (n, 2) the actuated joints' stops (controller.at_stop: ODE drops the motor row at a stop)
    jnt_range: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    # (n,) the actuated joints' ids (their stops per world where a tuck gene moves them: rollout.world_step)
    jnt_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    # The geoms that collide with the floor (with the ODE contact models: the boxes' corner points and
    # the sphere attachments), for the slip force (rollout.slip_friction), and (G, nv) 0/1: the dofs
    # that move each geom's body.
    contact_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    contact_dofs: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    root_body: int = 1        # the walker's root body (its subtree centre of mass is MuJoCo's cdof origin)
    hip_block_body: int = -1  # the left hip block (whose body_pos is hip_block_L; per world with a hip_width gene)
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
    ode_contact = sim.ode_contacts
    # The ODE contact rows are the walker geom's (priority), set after compiling (ode_rows).
    coll = 'contype="1" conaffinity="0"' + (' priority="1"' if ode_contact else "")
    cone = "elliptic" if sim.friction_model == "ode_slip_implicit" else "pyramidal"
    # ODE's friction rows: R = slip/h against the normal row's CFM/h (MuJoCo: impratio = R_normal/R_friction).
    impratio = sim.ode_cfm / sim.slip if sim.friction_model == "ode_slip_implicit" else sim.impratio
    condim = 1 if sim.slip_force else 3
    out = []
    a = out.append
    a(f'<mujoco model="biped_{m.name}">')
    a('  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>')
    integrator = "Euler" if sim.dampers == "solver" else "implicitfast"  # eulerdamp off: explicit dampers
    a(f'  <option timestep="{sim.timestep:.9g}" integrator="{integrator}" solver="Newton" '
      f'iterations="{sim.iterations}" ls_iterations="{sim.ls_iterations}" cone="{cone}" '
      f'impratio="{impratio:.9g}"><flag eulerdamp="disable"/></option>')
    a('  <default>')
    a(f'    <geom contype="0" conaffinity="0" condim="{condim}" friction="{sim.friction:.9g} 0.005 0.0001" '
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
    a(f'        <inertial pos="0 0 0" mass="{m.mass("torso")}" '
      f'fullinertia="{_v(morph.segment_inertia("torso", m.mass("torso"), tsize, inert, m))}"/>')
    a(f'        <geom name="torso" type="box" size="{_v(np.array(tsize) / 2)}" rgba="0.7 0.15 0.15 1"/>')
    a('      </body>')
    soft_welds = body.welds in SOFT_WELDS
    # Soft welds: the three locked hinges of the hip blocks (ODE joint[0], [7], [8]) as pitch springs,
    # with block R a child of block L so that all three act within one branch of the tree (implicitfast
    # keeps only the damping terms inside the mass matrix's sparsity: a tendon across two branches
    # would lose its coupling). Each leg then hangs from its hip block, which its pitch moves.
    hip_indent = "      "
    for s, side in (("L", 1), ("R", -1)):
        block_y = morph.HIP_BLOCK_Y * m.hip_width
        block = morph.hip_block(m)
        pos = side * block_y if not (soft_welds and s == "R") else -2 * block_y
        a(f'{hip_indent}<body name="hipblock_{s}" pos="0 {pos:.9g} 0">')
        if soft_welds:  # the welds' anchor is the pelvis centre, on the blocks' y axis
            for name, axis in WELD_AXES[body.welds]:
                a(f'{hip_indent}  {_weld_hinge(name + ("_L" if s == "L" else "_LR"), axis, sim)}')
        a(f'{hip_indent}  <inertial pos="0 0 0" mass="{m.mass("hip", side)}" '
          f'fullinertia="{_v(morph.segment_inertia("hip_" + s, m.mass("hip", side), block, inert, m))}"/>')
        a(f'{hip_indent}  <geom name="hip_{s}" type="box" size="{_v(np.array(block) / 2)}"/>')
        if soft_welds:
            a(_leg_xml(m, s, side, *leg_anchor(m, side, True), inert, coll, body, sim, indent=hip_indent + "  "))
            if s == "L":
                hip_indent += "  "
                continue
        a(f'{hip_indent}</body>')
    if soft_welds:
        a('      </body>')
    def attachment(att: morph.Attachment, origin: np.ndarray, indent: str) -> None:
        a(f'{indent}<body name="{att.name}" pos="{_v(np.asarray(att.pos) - origin)}">')
        if soft_welds and att.carrier:
            a(f'{indent}  {_weld_joints(att, sim)}')
        a(f'{indent}  <inertial pos="0 0 0" mass="{att.mass:.9g}" diaginertia="{_v(att.inertia)}"/>')
        size = att.size if att.kind == "sphere" else np.array(att.size) / 2
        # Large attachments are drawn translucent (the 20 m bt sphere invisible) so the legs show.
        alpha = 0.0 if max(att.size) > 5 else 0.25
        box_points = ode_contact and att.kind == "box"
        a(f'{indent}  <geom name="{att.name}" type="{att.kind}" size="{_v(size)}" rgba="0.9 0.8 0.5 {alpha}" '
          f'{"" if box_points else coll}/>')
        if box_points:
            out.extend(_corner_points(att.name, size, coll, indent + "  "))
        for rider in m.attachments:
            if soft_welds and rider.rides_on == att.name:
                attachment(rider, np.asarray(att.pos), indent + "  ")
        a(f'{indent}</body>')

    for att in m.attachments:
        if not (soft_welds and att.rides_on):
            attachment(att, np.zeros(3), "      ")
    for s, side in (("L", 1), ("R", -1)):
        if not soft_welds:
            a(_leg_xml(m, s, side, *leg_anchor(m, side, False), inert, coll, body, sim))
    a('    </body>')
    a('  </worldbody>')
    if soft_welds:  # block R's weld to the torso acts on its angle against the torso: L's + L-R's, per axis
        k, b = _row_spring(sim)
        a('  <tendon>' + "".join(f'<fixed name="{n}_R" stiffness="{k:.9g}" damping="{b:.9g}">'
                                 f'<joint joint="{n}_L" coef="1"/><joint joint="{n}_LR" coef="1"/></fixed>'
                                 for n, _ in WELD_AXES[body.welds]) + '</tendon>')
    if rows := compliance_joints(body):  # held at 0 by soft solver rows (ode_rows sets their impedance)
        a('  <equality>' + "".join(f'<joint joint1="{j}"/>' for j in rows) + '</equality>')
    a('  <actuator>')
    for j in JOINTS + (LATERAL_JOINTS if body.lateral else ()):
        a(f'    <velocity name="{j}" joint="{j}" kv="{motor_kv:.9g}"/>')
    a('  </actuator>')
    a('</mujoco>')
    return "\n".join(out)



def terrain_grid(m: morph.Morphology, sim: SimConfig) -> terrain.Grid | None:
    """The rough terrain's grid for this body (heights scale with its leg length), or None."""
    return terrain.grid(sim, m.leg_length) if sim.rough else None


def leg_anchor(m: morph.Morphology, side: int, soft_welds: bool, xp=np):
    """One leg's hip anchor in the pelvis frame, and its parent body's origin there (None: the pelvis; with
    soft welds its hip block). ``xp``: numpy, or jax.numpy where ``m.hip_width`` is a traced gene."""
    anchor = xp.array([0.0, side * morph.HIP_Y * m.hip_width, -m.hip_anchor_dz])
    return anchor, xp.array([0.0, side * (morph.HIP_BLOCK_Y * m.hip_width), 0.0]) if soft_welds else None


def leg_frames(m: morph.Morphology, side: int, anchor, origin=None, xp=np):
    """One leg's body frames in the start pose, as the MJCF nests them (thigh -> shank -> foot, each framed at
    its box centre with its absolute pitch): per segment its position in the parent's frame, its pitch
    against the parent and its joint's anchor in its own frame; and the knee site in the thigh's frame.

    ``anchor`` is the hip anchor in the pelvis frame, ``origin`` the parent body's origin there (None:
    the pelvis). ``xp``: numpy (the MJCF) or jax.numpy (the body map, genes traced), one code for both."""
    p = morph.leg_points(m, side, anchor, xp)
    pose = m.pitches(side)
    out = []
    parent_pos, parent_pitch = (np.zeros(3) if origin is None else (np.asarray(origin, float) if xp is np else origin)), 0.0
    knee_site = None
    for seg, jpos in (("thigh", "hip"), ("shank", "knee"), ("foot", "ankle")):
        centre, pitch = p[seg], pose[("thigh", "shank", "foot").index(seg)]
        r_parent = morph.rot_y(parent_pitch, xp)
        local = r_parent.T @ (centre - parent_pos)
        rel = pitch - parent_pitch
        r_self = morph.rot_y(pitch, xp)
        out.append((local, rel, r_self.T @ (p[jpos] - centre)))
        if seg == "thigh":
            knee_site = r_self.T @ (p["knee"] - centre)
        parent_pos, parent_pitch = centre, pitch
    return out, knee_site


def _leg_xml(m: morph.Morphology, s: str, side: int, anchor: np.ndarray, origin: np.ndarray | None, inert: str,
             coll: str, body: BodyConfig, sim: SimConfig, indent: str = "      ") -> str:
    """Nested thigh -> shank -> foot bodies, each framed at its box centre with the pose's pitch.

    ``anchor`` is in the pelvis frame; ``origin`` is the parent body's origin in that frame (the
    pelvis, or a hip block with soft welds)."""
    frames, knee_site = leg_frames(m, side, anchor, origin)
    segs = [
        ("thigh", (0.0, 1.0, 0.0), m.joint_range("hip", side),
         (m.width("thigh", side),) * 2 + (m.length("thigh", side),), "hip"),
        ("shank", (0.0, -1.0, 0.0), m.joint_range("knee", side),
         (m.width("shank", side),) * 2 + (m.length("shank", side),), "knee"),
        ("foot", (0.0, -1.0, 0.0), m.joint_range("ankle", side),
         (m.length("foot", side), m.width("foot", side), morph.FOOT_HEIGHT), "ankle"),
    ]
    lines: list[str] = []
    for k, ((seg, axis, rng, size, jname), (local, rel, jlocal)) in enumerate(zip(segs, frames)):
        lines.append(f'{indent}<body name="{seg}_{s}" pos="{_v(local)}" quat="{_v(_quat_y(rel))}">')
        if seg == "thigh" and body.joint_compliance == "ode":
            lines += [f'{indent}  {j}' for j in _leg_slides(s, sim, body.welds)]
        elif body.joint_compliance == "ode_each":
            lines += [f'{indent}  {j}' for j in _joint_slides(jname, s, sim, body.welds, jlocal)]
        elif body.joint_compliance in ROW_COMPLIANCE:
            lines += [f'{indent}  {j}' for j in _joint_rows(jname, s, sim, body.welds, jlocal,
                                                              springs=body.joint_compliance == "ode_3d")]
        lines.append(f'{indent}  <joint name="{jname}_{s}" pos="{_v(jlocal)}" axis="{_v(axis)}" range="{_v(rng)}"/>')
        if seg == "foot" and body.lateral:
            # Passive lateral ankle: a spring-damper roll hinge at the ankle anchor, unactuated.
            r = np.deg2rad(body.ankle_roll_range)
            lines.append(f'{indent}  <joint name="ankle_roll_{s}" pos="{_v(jlocal)}" axis="1 0 0" range="{_v((-r, r))}" '
                         f'stiffness="{body.ankle_roll_stiffness:.9g}" damping="{body.ankle_roll_damping:.9g}"/>')
        ms = m.mass(seg, side)
        lines.append(f'{indent}  <inertial pos="0 0 0" mass="{ms}" '
                     f'fullinertia="{_v(morph.segment_inertia(f"{seg}_{s}", ms, size, inert, m))}"/>')
        collides = seg in ("shank", "foot")
        points = collides and sim.ode_contacts
        gcoll = coll if collides and not points else ""
        rgba = {"thigh": "0.2 0.35 0.8 1", "shank": "0.15 0.6 0.25 1", "foot": "0.95 0.55 0.1 1"}[seg]
        lines.append(f'{indent}  <geom name="{seg}_{s}" type="box" size="{_v(np.array(size) / 2)}" rgba="{rgba}" {gcoll}/>')
        if points:
            lines += _corner_points(f"{seg}_{s}", np.array(size) / 2, coll, indent + "  ")
        if seg == "thigh":
            lines.append(f'{indent}  <site name="knee_{s}" pos="{_v(knee_site)}" size="0.01"/>')
        indent += "  "
    for k in range(len(segs)):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    return "\n".join(lines)


CORNER_RADIUS = 1e-5  # the corner points' spheres: a contact point, not a shape
STOP_MARGIN = 1e-6  # rad: joint stops engage at the stop itself (controller.at_stop = "ode")


def _corner_points(name: str, half: np.ndarray, coll: str, indent: str) -> list[str]:
    """The ODE contact models' contact points of a box: a tiny sphere at each of its 8 corners.

    ODE's box-plane collider (box.cpp) puts one contact point at every corner of the box face turned
    to the floor that is below it; MuJoCo's box-plane colliders keep fewer (MJX only the corners
    within 1 mm of the deepest), which with ODE's soft normal (penetrations of several mm under
    impacts) drops loaded corners, and differs between MJX and native MuJoCo. A sphere-plane
    contact is one point in every engine, so the corners give ODE's contact set (the box itself
    keeps its shape for drawing and the geometric fall and foot tests)."""
    return [f'{indent}<geom name="{name}_c{k}" type="sphere" size="{CORNER_RADIUS:g}" '
            f'pos="{_v(np.array([sx, sy, sz]) * half)}" rgba="0 0 0 0" {coll}/>'
            for k, (sx, sy, sz) in enumerate((a, b, c) for a in (-1, 1) for b in (-1, 1) for c in (-1, 1))]


def _row_spring(sim: SimConfig) -> tuple[float, float]:
    """ODE's soft row as a MuJoCo spring-damper: lambda = -(ERP/(h CFM)) x - v_new/CFM.

    A joint or tendon spring acts on x_t and implicitfast integrates its damping on v_new: the same
    law, stable for any mass for the same reason ODE's step is (ERP of the error is removed per step).
    """
    return sim.ode_erp / (sim.timestep * sim.ode_cfm), 1.0 / sim.ode_cfm


def _weld_hinge(name: str, axis: str, sim: SimConfig) -> str:
    """A hip block's rotation about ``axis`` against its parent (the torso, or block L) through their locked
    hinge, one ODE row as a spring-damper."""
    k, b = _row_spring(sim)
    return (f'<joint name="{name}" type="hinge" axis="{axis}" pos="0 0 0" limited="false" '
            f'stiffness="{k:.9g}" damping="{b:.9g}"/>')


def _weld_joints(att: morph.Attachment, sim: SimConfig) -> str:
    """A carrier attachment's sagittal compliance against the torso (body.welds = "ode").

    The code welds it to the massless sphere and the sphere to the torso (two locked hinges, [CODE-SQ]
    l.709-721, [CODE-BT] l.730-742): two ODE rows in series per direction, a spring-damper of half a
    row (k/2, b/2: equal k/b, so exact). Slides along x and z, and pitch about the first weld's anchor,
    the pelvis centre."""
    k, b = _row_spring(sim)
    k, b = k / 2.0, b / 2.0
    anchor = -np.asarray(att.pos)
    joints = [f'<joint name="{att.name}_{ax}" type="slide" axis="{v}" limited="false" stiffness="{k:.9g}" '
              f'damping="{b:.9g}"/>' for ax, v in (("x", "1 0 0"), ("z", "0 0 1"))]
    joints.append(f'<joint name="{att.name}_pitch" type="hinge" axis="0 1 0" pos="{_v(anchor)}" limited="false" '
                  f'stiffness="{k:.9g}" damping="{b:.9g}"/>')
    return " ".join(joints)


# With soft welds a hip block's translational rows are in series with the leg: its weld to the torso
# in parallel with the path through the other block (two welds), 1 / (1 + 1/2) of a row.
HIP_BLOCK_ROWS = 1.0 / 1.5


def _sagittal_slides(names: tuple[str, str], rows: float, sim: SimConfig, pos: np.ndarray | None = None) -> list[str]:
    """Slides along x and z named ``names``: ``rows`` ODE rows in series (k and b of one row / rows)."""
    k, b = _row_spring(sim)
    at = f' pos="{_v(pos)}"' if pos is not None else ""
    return [f'<joint name="{n}" type="slide" axis="{v}"{at} limited="false" stiffness="{k / rows:.9g}" '
            f'damping="{b / rows:.9g}"/>' for n, v in zip(names, ("1 0 0", "0 0 1"))]


def _joint_slides(jname: str, s: str, sim: SimConfig, welds: str, pos: np.ndarray) -> list[str]:
    """body.joint_compliance = "ode_each": one hinge's two sagittal translational rows as slides of the
    child before its hinge (at the hip the hip block's rows in series too, with soft welds), so that
    each segment moves on its own joint's compliance (a light foot on its ankle rows) as in ODE."""
    rows = 1.0 + (HIP_BLOCK_ROWS if jname == "hip" and welds in SOFT_WELDS else 0.0)
    return _sagittal_slides((f"{jname}_sx_{s}", f"{jname}_sz_{s}"), rows, sim, pos)


ROW_COMPLIANCE = ("ode_3d", "ode_rows")  # body.joint_compliance with every hinge's five locked rows
ROW_AXES = (("sx", "slide", "1 0 0"), ("sy", "slide", "0 1 0"), ("sz", "slide", "0 0 1"),
            ("rx", "hinge", "1 0 0"), ("rz", "hinge", "0 0 1"))


def compliance_joints(body: BodyConfig) -> list[str]:
    """The joints of ``body.joint_compliance = "ode_rows"``, each held at 0 by an ODE row in the solver."""
    if body.joint_compliance != "ode_rows":
        return []
    return [f"{j}_{a}_{s}" for s in ("L", "R") for j in ("hip", "knee", "ankle") for a, _, _ in ROW_AXES]


def _joint_rows(jname: str, s: str, sim: SimConfig, welds: str, pos: np.ndarray, springs: bool = True) -> list[str]:
    """The joints of all five locked rows of one hinge: slides along x, y and z and hinges about x and z, the
    axes across the hinge's own (y). ``springs`` (body.joint_compliance = "ode_3d"): each its own ODE
    spring-damper (with soft welds at the hip the hip block's rows in series, as in :func:`_joint_slides`);
    without ("ode_rows") they are free, held by the joint equalities of :func:`compliance_joints`. The original's
    def walkers need them: its program with these rows stiff (world CFM 1e-7) keeps 42 % of them
    (results/fidelity/ode-variants.md)."""
    rows = 1.0 + (HIP_BLOCK_ROWS if jname == "hip" and welds in SOFT_WELDS else 0.0)
    k, b = _row_spring(sim)
    at = _v(pos)
    out = []
    for a, kind, v in ROW_AXES:
        n = rows if kind == "slide" else 1.0
        spring = f' stiffness="{k / n:.9g}" damping="{b / n:.9g}"' if springs else ""
        out.append(f'<joint name="{jname}_{a}_{s}" type="{kind}" axis="{v}" pos="{at}" limited="false"{spring}/>')
    return out


def _leg_slides(s: str, sim: SimConfig, welds: str = "rigid") -> list[str]:
    """ODE's translational joint compliance of one leg, lumped at the hip (body.joint_compliance = "ode").

    Each ODE hinge row is a soft constraint, lambda = -(ERP/(h CFM)) x - v_new/CFM: a spring of
    ERP/(h CFM) (32 000 N/m) and, integrated implicitly, a damper of 1/CFM (200 N s/m) on the
    end-of-step velocity. A MuJoCo joint spring (explicit, on x_t) with implicitfast's implicit joint
    damping (on v_new) is the same law. The hip, knee and ankle rows act in series: one third of
    each per leg, along x and z of the thigh (before its hinge, so the hip anchor moves with it); with
    soft welds the hip block's rows too (HIP_BLOCK_ROWS).
    """
    rows = 3.0 + (HIP_BLOCK_ROWS if welds in SOFT_WELDS else 0.0)
    return _sagittal_slides(tuple(f"{n}_{s}" for n in LEG_SLIDES), rows, sim)


def motor_invweight(model: mujoco.MjModel, h: float, add_dampers: bool = True) -> None:
    """The actuated hinges' ``dof_invweight0`` as one step sees them, in place (soft welds, or the
    dampers as armature: then M holds h D already, ``add_dampers=False``).

    The motor emulation (controller.motor) takes ODE's saturation test with the joint's inverse
    inertia. ODE's motor row meets the welds' soft rows in one LCP, where a row of CFM acts on
    the step like a damper of 1/CFM: the inertia the motor drives is (M + h D)'s (D: the dof and
    tendon dampers), not M's, in which a light hip block on a weld hinge would be free. Only the
    saturation test and the joint stops' impedance read this field, and the stops' rows (ode_rows)
    come out the same for any value.
    """
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    m = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, m)
    if add_dampers:
        m += h * np.diag(model.dof_damping)
        if model.ntendon:
            jt = np.zeros((model.ntendon, model.nv))
            mujoco.mju_sparse2dense(jt, d.ten_J, model.ten_J_rownnz, model.ten_J_rowadr, model.ten_J_colind)
            m += h * jt.T @ np.diag(model.tendon_damping) @ jt
    diag = np.diag(np.linalg.inv(m))
    dofs = model.jnt_dofadr[[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in JOINTS]]
    model.dof_invweight0[dofs] = diag[dofs]


ROW_FIELDS = ("geom_solimp", "geom_solref", "jnt_solimp", "jnt_solref", "eq_solimp", "eq_solref")


def _ode_row(iw, sim: SimConfig, xp=np):
    """ODE's soft row as MuJoCo's (solimp, solref) at inverse weight ``iw`` (see :func:`ode_rows`)."""
    h = sim.timestep
    d = iw / (iw + sim.ode_cfm / h)
    imp = xp.stack([d, d, xp.full_like(d, 1e-3), xp.full_like(d, 0.5), xp.full_like(d, 2.0)], -1)
    return imp, xp.stack([-d * sim.ode_erp / h ** 2, -d / h], -1)


def ode_row_fields(model: mujoco.MjModel, cfg: ExperimentConfig, body_invweight0, dof_invweight0,
                   xp=np) -> dict:
    """The fields :func:`ode_rows` sets, from the given inverse weights: numpy on a compiled model, or
    ``xp = jax.numpy`` on one world's own (physics.body_genes)."""
    s = cfg.sim

    def put(f, rows, v):
        a = xp.asarray(getattr(model, f), dtype=v.dtype)
        if xp is np:
            a = a.copy()
            a[rows] = v
            return a
        return a.at[rows].set(v)

    out = {}
    if s.ode_contacts:
        g = np.flatnonzero(model.geom_contype > 0)
        imp, ref = _ode_row(body_invweight0[model.geom_bodyid[g], 0], s, xp)
        out["geom_solimp"], out["geom_solref"] = put("geom_solimp", g, imp), put("geom_solref", g, ref)
    j = np.flatnonzero((model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE) & (model.jnt_limited > 0))
    if cfg.body.joint_compliance != "rigid":
        imp, ref = _ode_row(dof_invweight0[model.jnt_dofadr[j]], s, xp)
        out["jnt_solimp"], out["jnt_solref"] = put("jnt_solimp", j, imp), put("jnt_solref", j, ref)
    if model.neq:  # ode_rows: each locked row of a hinge, at its own dof's inverse weight
        e = np.arange(model.neq)
        imp, ref = _ode_row(dof_invweight0[model.jnt_dofadr[model.eq_obj1id]], s, xp)
        out["eq_solimp"], out["eq_solref"] = put("eq_solimp", e, imp), put("eq_solref", e, ref)
    return out


def ode_rows(model: mujoco.MjModel, cfg: ExperimentConfig) -> None:
    """ODE's soft constraint rows on a compiled model, in place (the ODE contact and joint models).

    ODE solves (A + CFM/h) lambda = (c - J v)/h - a0 with c = ERP depth / h; MuJoCo solves
    (A + R) f = a_ref - a0 with a_ref = -b J v - k d pos and R = invweight (1 - d)/d. So an ODE row
    is a MuJoCo row with fixed impedance d = invweight / (invweight + CFM/h) (R = CFM/h), b = 1/h
    and k d = ERP/h^2 (direct "negative" solref). Contacts (any ODE friction model) take the walker
    geom's body invweight; joint stops (body.joint_compliance = "ode") their dof's. ODE's slip rows
    follow from the same normal rows with impratio = CFM/slip (mjcf). Recomputed for each leg
    multiplier (LegFields), since the invweights depend on it.
    """
    for f, v in ode_row_fields(model, cfg, model.body_invweight0, model.dof_invweight0).items():
        getattr(model, f)[:] = v
    if cfg.controller.at_stop == "ode":
        j = np.flatnonzero((model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE) & (model.jnt_limited > 0))
        # ODE's stop row is on from angle == stop (hinge.cpp: angle <= lo or >= hi), MuJoCo's from
        # beyond it: a margin of STOP_MARGIN turns it on at the stop (its error shifts by as much).
        model.jnt_margin[j] = STOP_MARGIN


def morphology_of(cfg: ExperimentConfig, leg_multiplier: float | None = None) -> morph.Morphology:
    b = cfg.body
    return morph.get(b.morphology, b.leg_multiplier if leg_multiplier is None else leg_multiplier,
                     incremental=b.leg_gene, start_height=b.start_height, counterweight=b.counterweight,
                     leg_geometry=b.leg_geometry)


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
    return finish(mujoco.MjModel.from_xml_string(xml), cfg, run)


def finish(model: mujoco.MjModel, cfg: ExperimentConfig, run: int = 0) -> tuple[mujoco.MjModel, Indices]:
    """A compiled walker's model as the project simulates it, in place: the dampers as armature
    (sim.dampers = "solver"), the motors' inverse weights, ODE's row impedances (:func:`ode_rows`) and
    run ``run``'s terrain; with its index metadata. Every model passes through here, so that a body
    exported as MJCF (mjx-biped export-body) compiles to the same model."""
    ref = morphology_of(cfg, cfg.body.leg_multiplier)
    h = cfg.sim.timestep
    if cfg.sim.dampers == "solver":  # the dampers as armature (their forces stay explicit: Euler)
        model.dof_armature[:] += h * model.dof_damping
        model.tendon_armature[:] += h * model.tendon_damping
    if cfg.body.welds in SOFT_WELDS or cfg.sim.dampers == "solver":
        motor_invweight(model, h, add_dampers=cfg.sim.dampers != "solver")
    ode_rows(model, cfg)
    if cfg.sim.rough:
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
    contact = np.flatnonzero(model.geom_contype > 0).astype(np.int32)
    # The geoms whose floor contacts are a foot's: the box itself, or its corner points.
    foot_contacts = np.array([[g for g in range(model.ngeom) if g == gid(n) and model.geom_contype[g] > 0
                               or (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith(n + "_c")]
                              for n in FOOT_GEOMS])
    return Indices(
        jnt_qpos=model.jnt_qposadr[j].astype(np.int32),
        jnt_dof=model.jnt_dofadr[j].astype(np.int32),
        jnt_range=model.jnt_range[j].astype(np.float64),
        jnt_id=j.astype(np.int32),
        torso_body=bid("torso"),
        thigh_body=np.array([bid("thigh_L"), bid("thigh_R")]),
        foot_body=np.array([bid("foot_L"), bid("foot_R")]),
        knee_site=np.array([sid("knee_L"), sid("knee_R")]),
        pelvis_site=sid("pelvis"),
        fall_geoms=np.array([gid(n) for n in FALL_GEOMS]),
        foot_geoms=np.array([gid(n) for n in FOOT_GEOMS]),
        foot_contacts=foot_contacts,
        foot_level=CORNER_RADIUS if np.shape(foot_contacts)[1] > 1 else 0.0,  # corner points, or the box
        floor_geom=gid("floor"),
        hip_block_L=hipL,
        passive_qpos=model.jnt_qposadr[passive].astype(np.int32),
        grid=grid,
        contact_geoms=contact,
        contact_dofs=np.stack([_moving_dofs(model, b) for b in model.geom_bodyid[contact]]).astype(np.float32)
        if contact.size else np.zeros((0, model.nv), np.float32),
        root_body=int(model.body_rootid[bid("pelvis")]),
        hip_block_body=bid("hipblock_L"),
    )


def _moving_dofs(model: mujoco.MjModel, body: int) -> np.ndarray:
    """(nv,) bool: the dofs of ``body`` and of its ancestors (those that move it)."""
    chain = set()
    while body > 0:
        chain.add(body)
        body = model.body_parentid[body]
    return np.isin(model.dof_bodyid, list(chain))


# Fields a leg-multiplier change touches that are affine in the multiplier (every length scales with
# it and the start height is affine in it). Every other field that differs between multipliers is
# derived from these by MuJoCo's mj_setConst (inverse weights, bounding volumes, camera and light
# offsets, ...). Masses and inertia tensors never scale (section 2.1).
LEG_LINEAR_FIELDS = ("qpos0", "qpos_spring", "body_pos", "body_ipos", "jnt_pos", "geom_size", "geom_pos", "site_pos")


def array_fields(m: mujoco.MjModel) -> list[str]:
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

        self.cfg = cfg
        self.m1, self.idx = build(cfg, 1.0)
        self.m2, _ = build(cfg, 2.0)
        self.fields = tuple(f for f in array_fields(self.m1)
                            if not np.array_equal(getattr(self.m1, f), getattr(self.m2, f)))
        self._scratch = copy.deepcopy(self.m1)
        self._data = mujoco.MjData(self._scratch)

    def __call__(self, multipliers: np.ndarray, fields: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Stacked ``fields`` (default: those the multiplier changes), each (N, ...), for N
        multipliers clamped to [1, 2]."""
        mult = np.clip(np.asarray(multipliers, np.float64).reshape(-1), genotype.LEG_MIN, genotype.LEG_MAX)
        fields = self.fields if fields is None else fields
        out = {f: np.empty((mult.size,) + getattr(self.m1, f).shape) for f in fields}
        s = self._scratch
        for i, k in enumerate(mult):
            a = k - 1.0
            for f in LEG_LINEAR_FIELDS:
                lo, hi = getattr(self.m1, f), getattr(self.m2, f)
                getattr(s, f)[:] = lo + a * (hi - lo)
            mujoco.mj_setConst(s, self._data)
            ode_rows(s, self.cfg)
            for f in fields:
                out[f][i] = getattr(s, f)
        return out


def batch_axes(mx, fields):
    """The vmap in_axes tree of ``mx`` with ``fields`` (names) per world: 0 for them, None elsewhere. A field the
    implementation keeps once for all worlds is refused (backend.check_per_world)."""
    import jax

    from . import backend

    backend.check_per_world(mx, fields)
    return jax.tree.map(lambda _: None, mx).tree_replace({f: 0 for f in fields})


def batch_model(mx, fields: dict[str, np.ndarray]):
    """An ``mjx.Model`` whose ``fields`` carry a leading world axis, and its vmap in_axes tree (:func:`batch_axes`).

    ``fields`` hold MjModel-shaped rows; each is reshaped to the ``mjx.Model``'s own layout of the
    field (MJX-Warp stores ``geom_aabb`` as (ngeom, 2, 3), MuJoCo as (ngeom, 6): centre, half sizes).
    """
    import jax
    import jax.numpy as jnp

    axes = batch_axes(mx, fields)

    def rows(f, v):
        ref = getattr(mx, f)  # MJX keeps some fields as NumPy float64: JAX's own dtype for it (float32 without x64)
        return jnp.asarray(v, jax.dtypes.canonicalize_dtype(ref.dtype)).reshape((np.shape(v)[0],) + ref.shape)

    return mx.tree_replace({f: rows(f, v) for f, v in fields.items()}), axes
