"""Body tables of the walkers and their placement in the initial pose.

All numbers come from the authors' ODE code (its body table; docs/deviations.md for the quirks)
(box sizes are full side lengths; masses never scale with the leg multiplier; inertia tensors are
the code's literal values, see A5). Frames: +x forward (the fitness axis), +z up, left = +y.
A pitch angle is a rotation about +y in ODE's sign: positive swings a hanging segment backward.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

DEG = np.pi / 180.0

# (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) in kg m^2, body frame = box axes (section 2.1).
_INERTIA = {
    "torso": (189.7, 193.7, 30.80, -0.2369, 1.429, 2.203),
    "hip_L": (0.3559, 0.128, 0.3369, 0.01475, 0.0311, -0.002626),
    "hip_R": (0.3559, 0.128, 0.3369, 0.01475, -0.0311, 0.002626),
    "thigh_L": (10.38, 9.306, 1.650, 0.002848, 0.3254, 0.0218),
    "thigh_R": (10.38, 9.306, 1.610, -0.001963, -0.1273, 0.02401),
    "shank_L": (2.517, 2.447, 0.110, -0.000409, 0.03656, -0.02394),
    "shank_R": (2.517, 2.447, 0.110, -0.000409, 0.03656, -0.02394),
    "foot_L": (0.08519, 0.4808, 0.5448, 0.000671, -1.18e-5, -0.003328),
    "foot_R": (0.08519, 0.4808, 0.5448, 0.000671, -1.18e-5, -0.003328),
}
MASS = {"torso": 5.81, "hip": 0.219, "thigh": 1.94, "shank": 0.267, "foot": 0.164}

SIDE = 0.04           # square cross-section of torso and leg boxes
TORSO_LENGTH = 0.30
HIP_BLOCK = (0.04, 0.083, 0.04)
HIP_BLOCK_Y = 0.0415  # hip-block centres at y = +-0.0415
HIP_Y = 0.083         # hip anchors and thighs at y = +-0.083
KNEE_DX = 0.0011      # shank offset from the thigh line, forward
KNEE_DY = 0.014       # ... and medially (shank/foot at y = +-0.069)
FOOT_WIDTH, FOOT_HEIGHT = 0.10, 0.014


@dataclass(frozen=True)
class Attachment:
    """A rigid extra geom welded to the pelvis (sphere or box), exempt from the fall rule."""

    name: str
    kind: str                      # "sphere" | "box"
    size: tuple[float, ...]        # sphere (r,), box full sides (x, y, z)
    mass: float
    pos: tuple[float, float, float]  # relative to the pelvis centre (0, 0, z_h)
    inertia: tuple[float, float, float]  # diagonal, kg m^2
    # With soft welds (body.welds = "ode"): the attachment that hangs on the code's two locked hinges
    # in series through the massless sphere (torso - sphere - base / counterweight), and the one that
    # rides rigidly on another attachment ("" = on the torso).
    carrier: bool = False
    rides_on: str = ""


@dataclass(frozen=True)
class Morphology:
    """One body topology with its leg lengths, joint ranges and start pose."""

    name: str
    thigh: float
    shank: float
    foot: float
    hip_height_literal: float
    hip_anchor_dz: float           # hip anchors sit this far below the pelvis centre
    # Per side (L, R), ODE sign, relative to the initial pose (joint zero = start pose).
    hip_range: tuple[tuple[float, float], tuple[float, float]]
    knee_range: tuple[tuple[float, float], tuple[float, float]]
    ankle_range: tuple[tuple[float, float], tuple[float, float]]
    # Absolute segment pitches of the start pose, per side (L, R): thigh, shank, foot.
    pose: tuple[tuple[float, float, float], tuple[float, float, float]]
    attachments: tuple[Attachment, ...] = ()
    leg_multiplier: float = 1.0
    incremental: bool = False      # built by the code's incremental (leg-gene) variant
    # bt keeps the code's 0.33 m even in "flush" mode: its feet then start ~1 cm up and drop.
    flush_start: bool = True
    # The legs as the code builds them, or as the table says (body.leg_geometry: "code" / "clean"), and
    # which construction the code uses: "straight" (def, sq: [CODE-SQ] l.557-680, the raised left
    # leg built apart) or "crouched" (bt: [CODE-BT] l.560-715, both legs).
    leg_geometry: str = "clean"
    code_legs: str = ""
    # Body genes ([morph]; physics.body_genes): scale factors of the table's dimensions and masses by
    # parameter key (PARAMETERS, "_L"/"_R" per side), 1 where absent; how inertia follows them
    # (genotype.INERTIA_LAWS); and the start height's shift that keeps the stance sole where the table body's is.
    scale: tuple[tuple[str, float], ...] = ()
    inertia_law: str = "box"
    height_shift: float = 0.0

    @property
    def leg_length(self) -> float:
        return self.thigh + self.shank

    def scaled(self, key: str) -> float:
        """The scale factor of body parameter ``key`` (1 = the table's value)."""
        return dict(self.scale).get(key, 1.0)

    def length(self, seg: str, side: int) -> float:
        """Length of segment ``seg`` (thigh, shank, foot) of one side (+1 left, -1 right)."""
        return {"thigh": self.thigh, "shank": self.shank, "foot": self.foot}[seg] * self.scaled(f"{seg}_{_side(side)}")

    def width(self, seg: str, side: int) -> float:
        """Cross-section side of a thigh or shank box, or the foot's width (y)."""
        return (FOOT_WIDTH if seg == "foot" else SIDE) * self.scaled(f"{seg}_width_{_side(side)}")

    def mass(self, part: str, side: int = 0) -> float:
        """Mass of ``part`` (torso, or hip, thigh, shank, foot of one side)."""
        return MASS[part] * self.scaled(f"{part}_mass" + (f"_{_side(side)}" if side else ""))

    @property
    def hip_width(self) -> float:
        """Scale of the pelvis width: the hip blocks' length and place and the hip anchors' y."""
        return self.scaled("hip_width")

    def pitches(self, side: int) -> tuple:
        """The start pose's absolute segment pitches (thigh, shank, foot) of one side: the table's
        ``pose`` times the side's tuck (``tuck_L`` / ``tuck_R``, 1 = the table's crouch, 0 = straight legs)."""
        t = self.scaled(f"tuck_{_side(side)}")
        return tuple(p * t for p in self.pose[0 if side > 0 else 1])

    def joint_range(self, joint: str, side: int) -> tuple:
        """The stops (lo, hi) of ``joint`` (hip, knee, ankle) of one side, relative to the start pose (the
        joint's zero). The table's ranges are relative to the table's pose; the stops themselves are the
        body's (anatomical: bt's are hip +-90 deg, knee 0..135 deg, ankle +-70 deg on both sides), so a
        tuck t shifts them by the start angle's change, (1 - t) times the table's start angle."""
        i = 0 if side > 0 else 1
        lo, hi = {"hip": self.hip_range, "knee": self.knee_range, "ankle": self.ankle_range}[joint][i]
        key = f"tuck_{_side(side)}"
        if key not in dict(self.scale):
            return lo, hi
        shift = (1.0 - self.scaled(key)) * start_angle(self.pose[i], joint)
        return lo + shift, hi + shift

    def hip_height(self, start_height: str, xp=np) -> float:
        """Pelvis-centre height: the code's literal value, or with the stance sole flush (A14)."""
        if start_height == "literal" or not self.flush_start:
            if self.incremental:
                # [CODE-SQI l.386]: z_h = 0.02 + m (L_th + L_sh) + 0.014
                return 0.02 + self.leg_length + FOOT_HEIGHT
            return self.hip_height_literal + self.height_shift
        return self.hip_anchor_dz + self.stance_depth(xp)

    def stance_depth(self, xp=np) -> float:
        """Depth of the right (stance) sole below its hip anchor in the start pose (``xp``: numpy, or
        jax.numpy for the body map's traced genes)."""
        p = leg_points(self, side=-1, anchor=np.zeros(3), xp=xp)
        r = rot_y(self.pitches(-1)[2], xp)
        foot = self.length("foot", -1)
        corners = [p["foot"] + r @ xp.array([sx * foot / 2, 0, -FOOT_HEIGHT / 2]) for sx in (-1, 1)]
        return -xp.minimum(corners[0][2], corners[1][2])


def _side(side: int) -> str:
    return "L" if side > 0 else "R"


def rot_y(theta: float, xp=np) -> np.ndarray:
    """Rotation matrix about the y axis (the sagittal pitch of every segment)."""
    c, s = xp.cos(theta), xp.sin(theta)
    return xp.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# A joint's angle in its own sign from the absolute pitches (thigh, shank, foot) of its leg (model.py's
# hinge axes): the hip +y, the thigh against the unpitched pelvis; knee and ankle -y, parent against child.
def start_angle(pitches, joint: str):
    th, sh, ft = pitches
    return {"hip": th, "knee": th - sh, "ankle": sh - ft}[joint]


def leg_points(m: Morphology, side: int, anchor: np.ndarray, xp=np) -> dict[str, np.ndarray]:
    """World positions of one leg's anchors and segment centres in the start pose.

    ``xp`` is the array module: numpy, or jax.numpy inside the body map (physics.body_genes), where the
    lengths and the tuck (:meth:`Morphology.pitches`) are traced genes: one code for both.

    ``side`` is +1 for left, -1 for right; ``anchor`` is the hip anchor. The shank and foot are
    offset from the thigh line by KNEE_DX forward and KNEE_DY medially, rigidly with the pose,
    so the raised left leg is the right leg mirrored and rotated (the code misplaces it by
    ~7 mm along the shank, which we do not copy; section 2.4).
    """
    th, sh, ft = m.pitches(side)
    rt, rs, rf = rot_y(th, xp), rot_y(sh, xp), rot_y(ft, xp)
    thigh, shank = m.length("thigh", side), m.length("shank", side)
    # 0.2 m foot: ankle 4.7 cm from the heel (the same share of a scaled foot); the bt 0.1 m foot is
    # centred under the ankle.
    foot_dx = 0.053 * m.scaled(f"foot_{_side(side)}") if m.foot > 0.15 else 0.0
    medial = xp.array([0.0, -side * KNEE_DY, 0.0])
    if m.leg_geometry == "code" and m.code_legs == "crouched":
        # The code's bt legs: the knee on the thigh line, the shank 14 mm further in than knee and
        # foot and KNEE_DX off its line (+x sin in z, not a rotation), the ankle KNEE_DX back in world
        # x, the foot's centre h/2 along (sin, -cos) of its pitch from the ankle (x mirrored).
        knee = anchor + rt @ xp.array([0.0, 0.0, -thigh]) + medial
        s_, c_ = xp.sin(sh), xp.cos(sh)
        ankle = knee + rs @ xp.array([0.0, 0.0, -shank]) + xp.array([-KNEE_DX, 0.0, 0.0])
        return {
            "hip": anchor,
            "thigh": anchor + rt @ xp.array([0.0, 0.0, -thigh / 2]),
            "knee": knee,
            "shank": knee + xp.array([-shank / 2 * s_ + KNEE_DX * c_, -side * KNEE_DY, -shank / 2 * c_ + KNEE_DX * s_]),
            "ankle": ankle,
            "foot": ankle + xp.array([xp.sin(ft), 0.0, -xp.cos(ft)]) * FOOT_HEIGHT / 2,
        }
    if side > 0 and m.leg_geometry == "code" and m.code_legs == "straight":
        # The code's raised left leg (all three segments at one pitch): the knee on the thigh line,
        # the shank KNEE_DX forward of it, the ankle KNEE_DX forward in world x, and the foot's centre
        # level with the shank's end (no -FOOT_HEIGHT/2): its sole is ~7.8 mm nearer the ankle than
        # the right foot's, for the whole episode (reference A-quirk of section 2.4).
        knee = anchor + rt @ xp.array([0.0, 0.0, -thigh]) + medial
        return {
            "hip": anchor,
            "thigh": anchor + rt @ xp.array([0.0, 0.0, -thigh / 2]),
            "knee": knee,
            "shank": knee + rs @ xp.array([KNEE_DX, 0.0, -shank / 2]),
            "ankle": knee + rs @ xp.array([0.0, 0.0, -shank]) + xp.array([KNEE_DX, 0.0, 0.0]),
            "foot": knee + rs @ xp.array([0.0, 0.0, -shank]) + rf @ xp.array([foot_dx, 0.0, 0.0]),
        }
    knee = anchor + rt @ xp.array([KNEE_DX, 0.0, -thigh]) + medial
    ankle = knee + rs @ xp.array([0.0, 0.0, -shank])
    return {
        "hip": anchor,
        "thigh": anchor + rt @ xp.array([0.0, 0.0, -thigh / 2]),
        "knee": knee,
        "shank": knee + rs @ xp.array([0.0, 0.0, -shank / 2]),
        "ankle": ankle,
        "foot": ankle + rf @ xp.array([foot_dx, 0.0, -FOOT_HEIGHT / 2]),
    }


def box_inertia(mass: float, size: tuple[float, float, float]) -> tuple[float, ...]:
    """Uniform box inertia (A5 ablation), as a fullinertia tuple."""
    x, y, z = size
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12, 0.0, 0.0, 0.0)


def inertia_ratio(mass: float, size, mass0: float, size0) -> float:
    """How much a uniform box's inertia grows from (mass0, size0) to (mass, size): the ratio of its traces
    (mass x the sum of squared sides). The scaled law multiplies a table tensor by it: a uniform scale keeps
    the tensor's principal axes and its physical validity (A + B >= C), whatever its origin (A5)."""
    return mass * float(np.sum(np.square(size))) / (mass0 * float(np.sum(np.square(size0))))


def _table_box(m: Morphology, name: str) -> tuple[float, tuple[float, float, float]]:
    """Mass and box size of part ``name`` (torso, hip_L, thigh_R, ...) in the body table (no genes)."""
    t = replace(m, scale=())
    part, _, s = name.partition("_")
    side = 1 if s == "L" else -1
    if part == "torso":
        return t.mass("torso"), (SIDE, SIDE, TORSO_LENGTH)
    if part == "hip":
        return t.mass("hip", side), HIP_BLOCK
    if part == "foot":
        return t.mass("foot", side), (t.length("foot", side), t.width("foot", side), FOOT_HEIGHT)
    return t.mass(part, side), (t.width(part, side),) * 2 + (t.length(part, side),)


def segment_inertia(name: str, mass: float, size: tuple[float, float, float], mode: str,
                    m: Morphology | None = None) -> tuple[float, ...]:
    """Inertia tensor of a segment box: the code's literal table value (A5) or a uniform box's.

    With body genes (``m.scale``) and ``m.inertia_law == "scaled"`` the literal tensor is scaled as a
    uniform box's inertia scales from the table's mass and size to ``mass`` and ``size``
    (:func:`inertia_ratio`); ``"table"`` keeps it (the paper's leg gene: tensors never change, A5)."""
    if mode != "literal":
        return box_inertia(mass, size)
    if m is None or not m.scale or m.inertia_law == "table":
        return _INERTIA[name]
    mass0, size0 = _table_box(m, name)
    ratio = inertia_ratio(mass, size, mass0, size0)
    return tuple(x * ratio for x in _INERTIA[name])


def hip_block(m: Morphology) -> tuple[float, float, float]:
    """Full sides of a hip block: its length (y) scales with the pelvis width."""
    return (HIP_BLOCK[0], HIP_BLOCK[1] * m.hip_width, HIP_BLOCK[2])


_HUMAN = dict(
    hip_anchor_dz=0.025,
    hip_range=((-90 * DEG, 90 * DEG), (-90 * DEG, 90 * DEG)),
    knee_range=((-90 * DEG, 0.0), (-90 * DEG, 0.0)),
    ankle_range=((-25 * DEG, 25 * DEG), (-25 * DEG, 25 * DEG)),
    # Stance right leg straight and vertical; left leg straight, raised 0.8 rad forward.
    pose=((-0.8, -0.8, -0.8), (0.0, 0.0, 0.0)),
)

DEFAULT = Morphology(name="def", thigh=0.3155, shank=0.2915, foot=0.20, hip_height_literal=0.641, code_legs="straight",
                     **_HUMAN)

# Square base: half-length legs, an r = 0.4 m sphere around the torso and a 0.3 x 0.3 x 0.05 m base
# whose bottom is flush with the sphere's ([CODE-SQ l.700-721]). The base inertia is the code's
# (x and z swapped against a true box; tiny effect).
# With soft welds the massless sphere rides on the base: both touch the floor at the same level, so
# both floor contacts load the welds (the sphere's own weld to the torso is the one left out).
_SPHERE_SQ = Attachment("sphere", "sphere", (0.40,), 0.001, (0.0, 0.0, 0.15), (0.4 * 0.001 * 0.16,) * 3,
                        rides_on="base")
_BASE_SQ = Attachment("base", "box", (0.3, 0.3, 0.05), 5.0, (0.0, 0.0, 0.15 - 0.375), (0.0747, 0.0384, 0.0384),
                      carrier=True)
SQUARE_BASE = Morphology(name="sq", thigh=0.1575, shank=0.1457, foot=0.20, hip_height_literal=0.33,
                         attachments=(_SPHERE_SQ, _BASE_SQ), code_legs="straight", **_HUMAN)

# Big-tucked: a 20 m sphere whose bottom is 0.1 m above the floor, a 10 kg counterweight between
# the legs, inverted knees, 0.1 m feet and a crouched start pose ([CODE-BT l.49-56, 587-742]).
BIG_TUCKED = Morphology(
    name="bt", thigh=0.1575, shank=0.2457, foot=0.10, hip_height_literal=0.33, hip_anchor_dz=0.02,
    hip_range=((-105 * DEG, 75 * DEG), (-135 * DEG, 45 * DEG)),
    knee_range=((-75 * DEG, 60 * DEG), (-90 * DEG, 45 * DEG)),
    ankle_range=((-20 * DEG, 120 * DEG), (-25 * DEG, 115 * DEG)),
    pose=((15 * DEG, -60 * DEG, -10 * DEG), (45 * DEG, -45 * DEG, 0.0)),
    flush_start=False,
    code_legs="crouched",
)

SPHERE_BT_RADIUS, SPHERE_BT_MASS = 20.0, 1e-5
COUNTERWEIGHT_RADIUS, COUNTERWEIGHT_MASS = 0.015, 10.0


def _bt_attachments(z_h: float, incremental: bool, counterweight: str) -> tuple[Attachment, ...]:
    """bt sphere and counterweight, relative to the pelvis centre at height ``z_h`` (A18).

    bt: sphere centre at z = 20.1, counterweight at z = 0.15 (world). The incremental code puts the
    sphere at 20 + (0.1/0.33) z_h and the counterweight 0.05 above the sphere centre (~20 m up);
    ``counterweight="relative"`` instead keeps it at (0.15/0.33) z_h, between the legs.
    """
    sphere_z = 20.0 + (0.1 / 0.33) * z_h if incremental else 20.1
    if counterweight == "relative":
        cw_z = (0.15 / 0.33) * z_h
    else:
        cw_z = sphere_z + 0.05 if incremental else 0.15
    si = 0.4 * SPHERE_BT_MASS * SPHERE_BT_RADIUS ** 2
    ci = 0.4 * COUNTERWEIGHT_MASS * COUNTERWEIGHT_RADIUS ** 2
    return (Attachment("sphere", "sphere", (SPHERE_BT_RADIUS,), SPHERE_BT_MASS, (0.0, 0.0, sphere_z - z_h), (si,) * 3),
            Attachment("counterweight", "sphere", (COUNTERWEIGHT_RADIUS,), COUNTERWEIGHT_MASS,
                       (0.0, 0.0, cw_z - z_h), (ci,) * 3, carrier=True))


TABLE = {"def": DEFAULT, "sq": SQUARE_BASE, "bt": BIG_TUCKED}


def get(name: str, leg_multiplier: float = 1.0, incremental: bool = False, start_height: str = "flush",
        counterweight: str = "literal", leg_geometry: str = "clean") -> Morphology:
    """The named morphology with thigh and shank scaled by ``leg_multiplier`` (1 = the table's length).

    ``incremental`` selects the code's leg-gene variant (its start-height formula and, for bt, its
    attachment placement).
    """
    if name not in TABLE:
        raise ValueError(f"body.morphology: {name!r} is not one of {', '.join(TABLE)}")
    base = TABLE[name]
    m = replace(base, thigh=base.thigh * leg_multiplier, shank=base.shank * leg_multiplier,
                leg_multiplier=leg_multiplier, incremental=incremental, leg_geometry=leg_geometry)
    if name == "bt":
        m = replace(m, attachments=_bt_attachments(m.hip_height(start_height), incremental, counterweight))
    return m


# --- Body genes ([morph]; genotype.gene_keys names them, physics.body_genes maps them to model fields) ----
def scaled_legs(m: Morphology, scale: dict, inertia_law: str = "scaled", xp=np) -> Morphology:
    """``m`` with the scale factors ``scale`` and the start height's shift that keeps the stance sole where
    the table body's is: what the legs and the pelvis height need of :func:`with_genes` (the attachments
    are its own). With ``xp`` = jax.numpy the factors may be traced values (the body map's kinematics)."""
    g = replace(m, scale=tuple(sorted(scale.items())), inertia_law=inertia_law)
    return replace(g, height_shift=g.stance_depth(xp) - m.stance_depth())


def with_genes(m: Morphology, scale: dict[str, float], inertia_law: str = "scaled") -> Morphology:
    """``m`` with its parameters scaled by ``scale`` (key -> factor, keys of :func:`~mjx_biped.genotype.gene_keys`).

    The start height keeps the stance sole where the table body's is: flush starts follow from the
    geometry; the code's literal heights (and bt's) shift by the change of the stance leg's depth. The sq
    sphere's bottom stays flush with its base's, the counterweight's inertia that of its sphere. The
    table body itself (``scale`` empty) is ``m`` unchanged."""
    if not scale:
        return m
    g = scaled_legs(m, scale, inertia_law)
    atts, scaled = [], inertia_law == "scaled"
    for a in g.attachments:
        if m.name == "sq" and a.name == "sphere":
            r = a.size[0] * g.scaled("sphere_radius")
            a = replace(a, size=(r,), inertia=(0.4 * a.mass * r * r,) * 3 if scaled else a.inertia)
        elif m.name == "sq" and a.name == "base":
            b, r = g.scaled("base_size"), _SPHERE_SQ.size[0] * g.scaled("sphere_radius")
            size, mass = (a.size[0] * b, a.size[1] * b, a.size[2]), a.mass * g.scaled("base_mass")
            ratio = inertia_ratio(mass, size, a.mass, a.size)
            z = a.pos[2] if "sphere_radius" not in scale else _SPHERE_SQ.pos[2] - r + a.size[2] / 2
            a = replace(a, size=size, mass=mass, pos=(a.pos[0], a.pos[1], z),
                        inertia=tuple(x * ratio for x in a.inertia) if scaled else a.inertia)
        elif m.name == "bt" and a.name == "counterweight":
            mass = COUNTERWEIGHT_MASS * g.scaled("counterweight")
            a = replace(a, mass=mass, inertia=(0.4 * mass * COUNTERWEIGHT_RADIUS ** 2,) * 3 if scaled else a.inertia)
        atts.append(a)
    return replace(g, attachments=tuple(atts))
