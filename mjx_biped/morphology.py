"""Body tables of the walkers and their placement in the initial pose.

All numbers come from the authors' ODE code as read in reference/original-system.md section 2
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
_MASS = {"torso": 5.81, "hip": 0.219, "thigh": 1.94, "shank": 0.267, "foot": 0.164}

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

    @property
    def leg_length(self) -> float:
        return self.thigh + self.shank

    def hip_height(self, start_height: str) -> float:
        """Pelvis-centre height: the code's literal value, or with the stance sole flush (A14)."""
        if start_height == "literal":
            if self.leg_multiplier != 1.0:
                # [CODE-SQI l.386]: z_h = 0.02 + m (L_th + L_sh) + 0.014
                return 0.02 + self.leg_length + FOOT_HEIGHT
            return self.hip_height_literal
        return self.hip_anchor_dz + self.stance_depth()

    def stance_depth(self) -> float:
        """Depth of the right (stance) sole below its hip anchor in the start pose."""
        th, sh, ft = self.pose[1]
        p = leg_points(self, side=-1, anchor=np.zeros(3))
        r = _rot_y(ft)
        corners = [p["foot"] + r @ np.array([sx * self.foot / 2, 0, -FOOT_HEIGHT / 2]) for sx in (-1, 1)]
        return -min(c[2] for c in corners)


def _rot_y(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def leg_points(m: Morphology, side: int, anchor: np.ndarray) -> dict[str, np.ndarray]:
    """World positions of one leg's anchors and segment centres in the start pose.

    ``side`` is +1 for left, -1 for right; ``anchor`` is the hip anchor. The shank and foot are
    offset from the thigh line by KNEE_DX forward and KNEE_DY medially, rigidly with the pose,
    so the raised left leg is the right leg mirrored and rotated (the code misplaces it by
    ~7 mm along the shank, which we do not copy; section 2.4).
    """
    th, sh, ft = m.pose[0 if side > 0 else 1]
    rt, rs, rf = _rot_y(th), _rot_y(sh), _rot_y(ft)
    medial = np.array([0.0, -side * KNEE_DY, 0.0])
    knee = anchor + rt @ np.array([KNEE_DX, 0.0, -m.thigh]) + medial
    ankle = knee + rs @ np.array([0.0, 0.0, -m.shank])
    # 0.2 m foot: ankle 4.7 cm from the heel; the bt 0.1 m foot is centred under the ankle.
    foot_dx = 0.053 if m.foot > 0.15 else 0.0
    return {
        "hip": anchor,
        "thigh": anchor + rt @ np.array([0.0, 0.0, -m.thigh / 2]),
        "knee": knee,
        "shank": knee + rs @ np.array([0.0, 0.0, -m.shank / 2]),
        "ankle": ankle,
        "foot": ankle + rf @ np.array([foot_dx, 0.0, -FOOT_HEIGHT / 2]),
    }


def box_inertia(mass: float, size: tuple[float, float, float]) -> tuple[float, ...]:
    """Uniform box inertia (A5 ablation), as a fullinertia tuple."""
    x, y, z = size
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12, 0.0, 0.0, 0.0)


def segment_inertia(name: str, mass: float, size: tuple[float, float, float], mode: str) -> tuple[float, ...]:
    return _INERTIA[name] if mode == "literal" else box_inertia(mass, size)


_HUMAN = dict(
    hip_anchor_dz=0.025,
    hip_range=((-90 * DEG, 90 * DEG), (-90 * DEG, 90 * DEG)),
    knee_range=((-90 * DEG, 0.0), (-90 * DEG, 0.0)),
    ankle_range=((-25 * DEG, 25 * DEG), (-25 * DEG, 25 * DEG)),
    # Stance right leg straight and vertical; left leg straight, raised 0.8 rad forward.
    pose=((-0.8, -0.8, -0.8), (0.0, 0.0, 0.0)),
)

DEFAULT = Morphology(name="def", thigh=0.3155, shank=0.2915, foot=0.20, hip_height_literal=0.641, **_HUMAN)


def get(name: str, leg_multiplier: float = 1.0) -> Morphology:
    """The named morphology with thigh and shank scaled by ``leg_multiplier``."""
    table = {"def": DEFAULT}
    if name not in table:
        raise ValueError(f"body.morphology: {name!r} is not available (have: {', '.join(table)})")
    m = table[name]
    return replace(m, thigh=m.thigh * leg_multiplier, shank=m.shank * leg_multiplier,
                   leg_multiplier=leg_multiplier)
