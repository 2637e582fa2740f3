"""Body genes -> model fields: every world its own body, in one compiled program.

A ``[morph]`` table (config.MorphConfig) makes body dimensions and masses genes: scale factors of the
body table's values (genotype.gene_keys). One body is a Morphology
(:func:`morphology_of`), whose MJCF (:func:`mjcf`) is what ``mjx-biped export-body`` writes and what
the tests compile on their own. In the rollout the same bodies come from :class:`BodyMap`, a pure JAX
function of the genes evaluated inside the jitted generation:

- the model's geometric fields (positions, sizes, joint anchors, sites, the start pose, the contact
  corner points) and the masses are affine in the genes: lengths scale positions along fixed
  directions, the start height follows the stance leg's depth. Each gene's column is the difference
  of two compiles, at scale 1 and 2, taken once on the host;
- inertia follows sizes and masses by the stated law (morphology.segment_inertia): each axis of the
  table's tensor scaled as a uniform box's would be (``morph.inertia = "scaled"``), or the tensors
  kept (``"table"``); principal axes by an eigendecomposition;
- the fields MuJoCo derives from those at compile time (subtree masses, inverse weights, collision
  bounds, ...) by :mod:`mjx_biped.physics.setconst`, then this project's own: the motors' inverse
  weights and ODE's row impedances (model.finish).

Nothing recompiles between generations: the genes are an input of the one program.
"""

from __future__ import annotations

import dataclasses
import itertools
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .. import genotype
from ..config import ConfigError, ExperimentConfig
from . import model, setconst
from . import morphology as morph

# The fields that are affine in the genes (their columns from two compiles); body_mass is too.
AFFINE = ("qpos0", "qpos_spring", "body_pos", "body_ipos", "jnt_pos", "geom_size", "geom_pos", "site_pos",
          "body_mass", "jnt_range")
# The fields a start pose's tuck (bt's ``tuck`` gene) moves, computed in JAX from the legs' kinematics
# (model.leg_frames over jax.numpy) instead of by columns: the pose enters through sines and cosines.
# jnt_range stays affine: the stops shift by (1 - tuck) x the table's start angle (Morphology.joint_range).
POSED = ("body_pos", "body_quat", "jnt_pos", "site_pos", "qpos0", "qpos_spring", "body_ipos")
# Fields of rendering only (cameras, lights): not mapped, the native replay compiles the body itself.
DRAWN = ("cam_poscom0", "cam_pos0", "light_poscom0", "light_pos0")
_BOX, _SPHERE = int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_SPHERE)
# How far (m, kg; also relative) a compile may lie off the affine line through the compiles at 1 and 2 (the
# compiles' own rounding: ~1e-9; the map is float32).
AFFINE_TOL = 1e-7
# Floor clearance tolerance of the start pose (m): a body may not start deeper in the floor than the table's.
FLOOR_TOL = 1e-6
# The least sizes of a body's parts (m), a gene range may not go below them (check_parts): a box's sides
# across (widths, thicknesses) and a sphere's radius; a box's longest side (a segment's length).
MIN_WIDTH = 0.01
MIN_LENGTH = 0.02
LEGS = ("thigh", "shank", "foot")  # the bodies of a leg (name + "_L" / "_R"): the legs may not overlap across


def scale_of(cfg: ExperimentConfig, genes: dict[str, float]) -> dict[str, float]:
    """Body parameter key -> scale factor for gene values by name."""
    body = cfg.body.morphology
    return {k: float(v) for name, v in genes.items() for k in genotype.gene_keys(name, body)}


def morphology_of(cfg: ExperimentConfig, genes: dict[str, float] | None = None) -> morph.Morphology:
    """The Morphology of one individual with body genes ``genes`` (by name; absent genes at 1)."""
    return morph.with_genes(model.morphology_of(cfg), scale_of(cfg, genes or {}), cfg.morph.inertia)


def _mjcf(cfg: ExperimentConfig, m: morph.Morphology) -> str:
    """Standalone MJCF of body ``m`` under ``cfg``; model.finish makes it the project's model."""
    return model.mjcf(m, cfg.body, cfg.sim, 1.0 / cfg.controller.motor_cfm,
                      model.terrain_grid(model.morphology_of(cfg), cfg.sim))


def mjcf(cfg: ExperimentConfig, genes: dict[str, float] | None = None) -> str:
    """Standalone MJCF of the body with genes ``genes`` (by name)."""
    return _mjcf(cfg, morphology_of(cfg, genes))


def build(cfg: ExperimentConfig, genes: dict[str, float] | None = None, run: int = 0
          ) -> tuple[mujoco.MjModel, model.Indices]:
    """One body compiled on its own (the reference the batched map is checked against)."""
    return model.finish(mujoco.MjModel.from_xml_string(mjcf(cfg, genes)), cfg, run)


def stored_morphology(cfg: ExperimentConfig, body) -> morph.Morphology:
    """The body of a stored body genotype (winner.json's ``body``, a population row): its ``[morph]``
    genes, the paper's leg gene, or the table's body."""
    if cfg.morph.genes:
        return morphology_of(cfg, genotype.body_layout_of(cfg).named(np.asarray(body, np.float64)))
    return model.morphology_of(cfg, float(body[genotype.LEG_MULTIPLIER]) if cfg.body.leg_gene else None)


def stored_mjcf(cfg: ExperimentConfig, body) -> str:
    """Standalone MJCF of a stored body (``mjx-biped export-body``)."""
    return _mjcf(cfg, stored_morphology(cfg, body))


def stored_model(cfg: ExperimentConfig, body, run: int = 0) -> tuple[mujoco.MjModel, model.Indices]:
    """A stored body compiled on its own as the project simulates it (native replays: render)."""
    return model.finish(mujoco.MjModel.from_xml_string(stored_mjcf(cfg, body)), cfg, run)


def dimensions(cfg: ExperimentConfig, genes: dict[str, float]) -> dict[str, float]:
    """The body's evolved parameters in SI units (m, kg) by parameter key, for winner.json (a tuck, a scale of
    the pose's pitches, as its factor)."""
    m = morphology_of(cfg, genes)
    out: dict[str, float] = {}
    for key in sorted(scale_of(cfg, genes)):
        part, side = (key[:-2], 1 if key[-1] == "L" else -1) if key[-2:] in ("_L", "_R") else (key, 0)
        if part in ("thigh", "shank", "foot"):
            v = m.length(part, side)
        elif part == "tuck":  # a scale of the start pose's pitches, no unit (the pitches: Morphology.pitches)
            v = m.scaled(key)
        elif part.endswith("_width") and part != "hip_width":
            v = m.width(part[:-6], side)
        elif part.endswith("_mass") and part[:-5] in morph.MASS:
            v = m.mass(part[:-5], side)
        elif part == "hip_width":
            v = 2 * morph.HIP_Y * m.hip_width
        else:
            att = {a.name: a for a in m.attachments}
            v = {"sphere_radius": lambda: att["sphere"].size[0], "base_size": lambda: att["base"].size[0],
                 "base_mass": lambda: att["base"].mass, "counterweight": lambda: att["counterweight"].mass}[part]()
        out[key] = float(v)
    return out


def anchors(cfg: ExperimentConfig) -> tuple[tuple[mujoco.MjModel, model.Indices], list[mujoco.MjModel]]:
    """The table body, and one body per gene with that gene at 2 (the rest at 1): the affine columns.

    Each column is checked against a third compile, at :func:`probe` of the gene's range
    (:func:`check_affine`): a refused gene raises ConfigError naming it and the field.
    """
    lay = genotype.body_layout_of(cfg)
    m0 = build(cfg)
    ms = []
    for name, lo, hi in zip(lay.names, lay.lo, lay.hi):
        ms.append(build(cfg, {name: 2.0})[0])
        p = probe(lo, hi)
        check_affine(name, m0[0], ms[-1], build(cfg, {name: p})[0], p,
                     skip=POSED if name.startswith("tuck") else ())  # a tuck's pose: _Posed's kinematics
    return m0, ms


def probe(lo: float, hi: float) -> float:
    """The gene value the affine columns (at 1 and 2) are checked at: the end of the range ``[lo, hi]`` below
    1 or above 2 if it has one, else its midpoint."""
    return lo if lo < 1.0 else hi if hi > 2.0 else 0.5 * (lo + hi)


def _structure(m: mujoco.MjModel) -> list[str]:
    """The integer fields of ``m`` that MJX compiles into the one program (counts, ids, types, flags)."""
    from mujoco import mjx

    return [f for f in mjx.Model.__dataclass_fields__
            if isinstance(getattr(m, f, None), np.ndarray) and getattr(m, f).dtype.kind in "iub"]


def check_affine(name: str, m0: mujoco.MjModel, m2: mujoco.MjModel, mp: mujoco.MjModel, p: float,
                 skip: tuple[str, ...] = ()) -> None:
    """Refuse (ConfigError naming gene ``name`` and the field) a gene whose compiles at 1 (``m0``), 2 (``m2``)
    and ``p`` (``mp``) are not one affine map: an :data:`AFFINE` field off the line through the first two by
    more than :data:`AFFINE_TOL` (absolute and relative), or an integer field (a count, id, type) that changes."""
    for f in _structure(m0):
        for v, mk in ((2.0, m2), (p, mp)):
            if getattr(mk, f).shape != getattr(m0, f).shape or not np.array_equal(getattr(mk, f), getattr(m0, f)):
                raise ConfigError(f"morph.{name}: the model's {f} (an integer field: counts, ids, types) changes "
                                  f"with the gene (at {v:g} against 1); the body map keeps one model structure")
    for f in (f for f in AFFINE if f not in skip):  # skip: fields the map computes otherwise
        a, b, c = (np.asarray(getattr(mk, f), np.float64) for mk in (m0, m2, mp))
        err = np.abs(c - (a + (p - 1.0) * (b - a)))
        tol = AFFINE_TOL * (1.0 + np.maximum(np.abs(a), np.abs(c)))
        if np.any(err > tol):
            i = tuple(int(j) for j in np.unravel_index(int(np.argmax(err - tol)), err.shape))
            raise ConfigError(f"morph.{name}: {f}{list(i)} is not affine in the gene: {c[i]:.9g} at {p:g}, the "
                              f"compiles at 1 and 2 give {a[i] + (p - 1.0) * (b[i] - a[i]):.9g} "
                              f"(tolerance {AFFINE_TOL:g}); the body map cannot represent it")


def check(cfg: ExperimentConfig) -> None:
    """Refuse (ConfigError naming the field) a ``[morph]`` condition the body map cannot run, on the host
    before anything is written or compiles: a range that sinks a body into the floor (:func:`check_floor`), a
    degenerate body (:func:`check_parts`)."""
    anchored = anchors(cfg)  # one set of compiles for both
    check_floor(cfg, anchored)
    check_parts(cfg, anchored)


def _worst(v0: np.ndarray, cols: list[np.ndarray], lay: genotype.BodyLayout) -> tuple[np.ndarray, list[np.ndarray]]:
    """The least value over the gene ranges of affine quantities ``v0 + sum_k (g_k - 1) cols[k]`` (at a corner
    of the ranges, found gene by gene), and each gene's share of it (<= 0)."""
    drop = [np.minimum(c * (lo - 1.0), c * (hi - 1.0)) for c, lo, hi in zip(cols, lay.lo, lay.hi)]
    return v0 + np.sum(drop, axis=0), drop


def _blame(lay: genotype.BodyLayout, cols: list[np.ndarray], drop: list[np.ndarray], i) -> tuple[str, str]:
    """``morph.NAME: range [lo, hi]`` of the gene with the largest share of quantity ``i``'s least value, and
    the end of its range where that is ("low" or "high")."""
    k = int(np.argmin([d[i] for d in drop]))
    end = "low" if cols[k][i] * (lay.lo[k] - 1.0) <= cols[k][i] * (lay.hi[k] - 1.0) else "high"
    return f"morph.{lay.names[k]}: range [{lay.lo[k]}, {lay.hi[k]}]", end


def _geom_name(m: mujoco.MjModel, g: int) -> str:
    return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or str(g)


def check_floor(cfg: ExperimentConfig, anchored=None) -> None:
    """Refuse (ConfigError naming the gene) a gene range in which some body starts deeper in the floor
    than the table body does. The lowest start point of every geom is affine in the genes, so its
    minimum over the ranges lies at a corner of them, found gene by gene. A tuck gene (a pose: not
    affine) is sampled over its range, the other genes' corners found at each sample
    (:func:`check_pose` first refuses a tuck that starts a joint past its stops)."""
    lay = genotype.body_layout_of(cfg)
    if not genotype.tucked(cfg):
        return _check_floor_at(cfg, lay, {}, anchored)
    check_pose(cfg)
    tucks = [k for k, n in enumerate(lay.names) if n.startswith("tuck")]
    n = TUCK_SAMPLES if len(tucks) == 1 else 5
    for point in itertools.product(*[np.linspace(lay.lo[k], lay.hi[k], n) for k in tucks]):
        _check_floor_at(cfg, lay, {lay.names[k]: float(t) for k, t in zip(tucks, point)})


# Samples of a tuck gene's range in check_floor (5 x 5 for sided tucks).
TUCK_SAMPLES = 9


def _check_floor_at(cfg: ExperimentConfig, lay: genotype.BodyLayout, fixed: dict[str, float], anchored=None) -> None:
    """check_floor with the genes ``fixed`` (a tuck sample) at those values, the others over their ranges (their
    columns from compiles at 2 beside ``fixed``; without ``fixed``, :func:`anchors`' own, ``anchored`` where the
    caller has them). A fixed gene has no column: it moves nothing over the ranges."""
    if fixed:
        m0, ma = build(cfg)[0], build(cfg, fixed)[0]
        ms = [ma if name in fixed else build(cfg, {**fixed, name: 2.0})[0] for name in lay.names]
    else:
        (m0, _), ms = anchored or anchors(cfg)
        ma = m0
    z0 = _lowest_points(m0)
    walker = np.isfinite(z0)  # the floor (and a height field) left out
    z0 = np.where(walker, z0, 0.0)
    floor = np.minimum(z0, 0.0) - FLOOR_TOL
    za = np.where(walker, _lowest_points(ma), 0.0)
    pairs = ", ".join(f"{n} = {v:g}" for n, v in fixed.items())
    at = f" at {pairs}" if fixed else ""
    if np.any(za < floor):  # the pose itself, the other genes at 1 (only with ``fixed``: za is z0 otherwise)
        g = int(np.argmin(za - floor))
        k = lay.names.index(max(fixed, key=lambda n: abs(fixed[n] - 1.0)))
        raise ConfigError(f"morph.{lay.names[k]}: range [{lay.lo[k]}, {lay.hi[k]}] lets geom {_geom_name(m0, g)!r} "
                          f"start {floor[g] - za[g] + FLOOR_TOL:.3f} m deeper in the floor than the table body's"
                          f" (at {pairs}: narrow the range)")
    cols = [np.where(walker, _lowest_points(mk), 0.0) - za for mk in ms]
    worst, drop = _worst(za, cols, lay)
    if np.any(worst < floor):
        g = int(np.argmin(worst - floor))
        gene, _ = _blame(lay, cols, drop, g)
        raise ConfigError(f"{gene} lets geom {_geom_name(m0, g)!r} start {floor[g] - worst[g] + FLOOR_TOL:.3f} m deeper "
                          f"in the floor than the table body's{at} (narrow the range, or the ranges of the other genes "
                          "that lower it)")


# A start pose may sit on a stop (bt's straight knee at tuck 0), not past it (rad).
STOP_TOL = 1e-9


def check_pose(cfg: ExperimentConfig) -> None:
    """Refuse (ConfigError naming the gene) a tuck range whose start pose puts a joint past its stops: the
    stops are the body's own (Morphology.joint_range: bt's knee folds 0..135 deg), so a start beyond one
    has a segment folded through its neighbour (a knee past 135 deg: the shank into the thigh; below 0:
    bent the wrong way) or a joint where the body cannot go. The start angles are linear in the tuck, so
    the range's ends decide. The legs cannot overlap each other whatever the tuck: they pitch in their own
    sagittal planes, y-separated (bt's feet 0.019-0.119 m either side of the centre, the counterweight
    within 0.015 m of it)."""
    lay = genotype.body_layout_of(cfg)
    m = model.morphology_of(cfg)
    for k, name in enumerate(lay.names):
        for key in genotype.gene_keys(name, cfg.body.morphology):
            if not key.startswith("tuck_"):
                continue
            side, s = (1 if key[-1] == "L" else -1), key[-1]
            for t in (lay.lo[k], lay.hi[k]):
                g = dataclasses.replace(m, scale=((key, t),))
                for joint in ("hip", "knee", "ankle"):
                    lo, hi = g.joint_range(joint, side)
                    if lo > STOP_TOL or hi < -STOP_TOL:
                        table = morph.start_angle(m.pose[0 if side > 0 else 1], joint)
                        stop = (lo if lo > 0 else hi) + t * table  # the stop, as an angle between the segments
                        raise ConfigError(
                            f"morph.{name}: range [{lay.lo[k]}, {lay.hi[k]}] starts {joint}_{s} at "
                            f"{np.degrees(t * table):.1f} deg ({t:g} x the table's {np.degrees(table):.1f} deg), past its "
                            f"stop at {np.degrees(stop):.1f} deg (segments folded through each other, or a joint "
                            "where the body cannot go): narrow the range")


def _parts(m: mujoco.MjModel) -> np.ndarray:
    """The walker's shape geoms (boxes and spheres of bodies other than the world; the contact corner points
    ``*_cN`` left out)."""
    return np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] > 0 and int(m.geom_type[g]) in (_BOX, _SPHERE)
                     and not re.search(r"_c\d+$", _geom_name(m, g))], int)


def _sizes(m: mujoco.MjModel, parts: np.ndarray) -> np.ndarray:
    """(len(parts), 3) each part's full sides (a box) or radius in the first column (a sphere; the rest +inf)."""
    box = m.geom_type[parts] == _BOX
    return np.where(box[:, None], 2 * m.geom_size[parts], np.where(np.arange(3) == 0, m.geom_size[parts], np.inf))


def check_parts(cfg: ExperimentConfig, anchored=None) -> None:
    """Refuse (ConfigError naming the gene, its range and the limit) gene ranges that give a degenerate body:
    a box thinner than :data:`MIN_WIDTH` across (each side but its longest) or shorter than :data:`MIN_LENGTH`
    (its longest side), a sphere of radius below :data:`MIN_WIDTH`, or the two legs overlapping across (y: their
    geoms would pass through each other as they swing). Where the table body itself is below a limit, the
    limit is the table's value. Sizes and lateral extents are affine in the genes: the least over the ranges
    lies at a corner of them, found gene by gene."""
    lay = genotype.body_layout_of(cfg)
    (m0, _), ms = anchored or anchors(cfg)  # anchored: anchors(cfg), when the caller has them
    parts = _parts(m0)
    _check_overlap(lay, m0, ms, parts)
    _check_sizes(lay, m0, ms, parts)


def _check_sizes(lay: genotype.BodyLayout, m0: mujoco.MjModel, ms: list[mujoco.MjModel], parts: np.ndarray) -> None:
    """check_parts' sizes: the least width, length, radius of each part over the ranges."""
    s0 = _sizes(m0, parts)
    finite = np.isfinite(s0)
    s0 = np.where(finite, s0, 0.0)
    longest = np.arange(3) == np.argmax(s0, axis=1)[:, None]
    sphere = m0.geom_type[parts] == _SPHERE
    limit = np.where(longest & ~sphere[:, None], MIN_LENGTH, MIN_WIDTH)
    floor = np.where(finite, np.minimum(s0, limit), -np.inf) - FLOOR_TOL
    cols = [np.where(finite, _sizes(mk, parts), 0.0) - s0 for mk in ms]
    worst, drop = _worst(s0, cols, lay)
    if np.any(worst < floor):
        i, j = np.unravel_index(int(np.argmin(worst - floor)), worst.shape)
        gene, end = _blame(lay, cols, drop, (i, j))
        what = "radius" if sphere[i] else "length (its longest side)" if longest[i, j] else "width across"
        which = "MIN_WIDTH" if limit[i, j] == MIN_WIDTH else "MIN_LENGTH"
        raise ConfigError(f"{gene} makes geom {_geom_name(m0, parts[i])!r} {worst[i, j]:.4f} m in {what} at the "
                          f"range's {end} end, below the limit {min(s0[i, j], limit[i, j]):g} m (body_genes.{which}; "
                          "narrow the range, or the ranges of the other genes that shrink it)")


def _check_overlap(lay: genotype.BodyLayout, m0: mujoco.MjModel, ms: list[mujoco.MjModel], parts: np.ndarray) -> None:
    """check_parts' legs: the least lateral gap between the left and the right leg's parts over the ranges."""
    body = [mujoco.mj_id2name(m0, mujoco.mjtObj.mjOBJ_BODY, m0.geom_bodyid[g]) or "" for g in parts]
    side = [parts[np.array([n.startswith(LEGS) and n.endswith(s) for n in body], bool)] for s in ("_L", "_R")]
    if not (side[0].size and side[1].size):
        return

    def gaps(m):  # (left, right) the left leg's geoms' lowest y less the right leg's geoms' highest y
        lo, hi = _extents(m)
        return lo[side[0], 1][:, None] - hi[side[1], 1][None, :]

    g0 = gaps(m0)
    cols = [gaps(mk) - g0 for mk in ms]
    worst, drop = _worst(g0, cols, lay)
    floor = np.minimum(g0, 0.0) - FLOOR_TOL
    if np.any(worst < floor):
        i, j = np.unravel_index(int(np.argmin(worst - floor)), worst.shape)
        gene, end = _blame(lay, cols, drop, (i, j))
        raise ConfigError(f"{gene} lets the legs overlap: geoms {_geom_name(m0, side[0][i])!r} and "
                          f"{_geom_name(m0, side[1][j])!r} intersect by {-worst[i, j]:.4f} m across (y) at the range's "
                          f"{end} end, and would pass through each other as they swing (narrow the range, or the "
                          "ranges of the other genes that widen the legs or narrow the hips)")


def _shape_geoms(m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Per body its first box or sphere geom (the shape whose size sets its inertia; -1 if none), and
    whether it is a sphere."""
    shape = np.full(m.nbody, -1)
    sphere = np.zeros(m.nbody, bool)
    for g in range(m.ngeom):
        b = m.geom_bodyid[g]
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        kind = int(m.geom_type[g])
        if b > 0 and shape[b] < 0 and not re.search(r"_c\d+$", name) and kind in (_BOX, _SPHERE):
            shape[b] = g
            sphere[b] = kind == _SPHERE
    return shape, sphere


class BodyMap:
    """The map from body genes to per-world model fields of one condition, as a pure JAX function.

    Built once on the host (a compile of the table body and two per gene: :func:`anchors`);
    :meth:`fields_of` maps one world's (K,) gene values to its fields (the names in ``fields``),
    :meth:`apply` a batch of them into an ``mjx.Model`` with a leading world axis.
    """

    def __init__(self, cfg: ExperimentConfig):
        self.cfg = cfg
        self.layout = genotype.body_layout_of(cfg)
        (self.m0, self.idx), self._anchors = anchors(cfg)
        self.columns = [{f: getattr(mk, f) - getattr(self.m0, f) for f in AFFINE} for mk in self._anchors]
        self._posed = _Posed(cfg, self.m0) if genotype.tucked(cfg) else None
        if self._posed is not None:
            self._posed.take_columns(self.layout.names, self.columns)
        # Which fields any gene changes: the union over the anchors, every derived field included; and qpos0
        # always, so that start poses can be perturbed per world (robustness.fall_rate) as without body genes.
        self.fields = tuple(sorted({"qpos0"} | {f for f in model.array_fields(self.m0) if f not in DRAWN and any(
            not np.array_equal(getattr(self.m0, f), getattr(mk, f)) for mk in self._anchors)}))
        self.affine = tuple(f for f in AFFINE if any(np.any(c[f]) for c in self.columns))
        m0 = self.m0
        self._shape, self._sphere = _shape_geoms(m0)
        names = [mujoco.mj_id2name(m0, mujoco.mjtObj.mjOBJ_BODY, i) or "" for i in range(m0.nbody)]
        self._segment = np.array([n.split("_")[0] in ("torso", "hipblock", "thigh", "shank", "foot") for n in names])
        touched = np.zeros(m0.nbody, bool)
        for c in self.columns:
            touched |= c["body_mass"] != 0
            touched |= np.array([g >= 0 and np.any(c["geom_size"][g] != 0) for g in self._shape])
        self._touched = touched
        self._inertia_fixed = cfg.morph.inertia == "table" and cfg.body.inertia == "literal"
        self.statics = setconst.Statics.of(m0)
        from mujoco import mjx

        self._mx = mjx.put_model(m0, impl="jax")  # MJX-JAX: the kinematics the derived fields are computed with
        derived = jax.eval_shape(lambda f: setconst.derived(self.statics, self._mx, f),  # its keys: nothing compiles
                                 {f: jnp.asarray(getattr(m0, f), jnp.float32) for f in self.affine})
        covered = set(self.affine) | {"qpos0", "body_inertia", "body_iquat"} | set(derived) | set(model.ROW_FIELDS)
        if self._posed is not None:
            covered |= set(POSED)
        missing = set(self.fields) - covered
        if missing:  # a field the genes change that the map would leave stale
            raise ConfigError(f"morph: the body map does not cover {', '.join(sorted(missing))} of this model")

    def fields_of(self, values: jax.Array) -> dict[str, jax.Array]:
        """One world's mapped fields (MjModel shapes, float32) for its (K,) gene values."""
        m0 = self.m0
        a = jnp.asarray(values, jnp.float32) - 1.0
        out = {f: jnp.asarray(getattr(m0, f), jnp.float32)
               + sum(a[k] * jnp.asarray(c[f], jnp.float32) for k, c in enumerate(self.columns))
               for f in self.affine}
        if self._posed is not None:
            out.update(self._posed(self.layout.names, values, out, self.fields))
        prim = dict(out)
        if not self._inertia_fixed and self._touched.any():
            prim.update(self._inertia(prim))
        fields = {**prim, **setconst.derived(self.statics, self._mx, prim)}
        fields.update(self._project_rows(prim, fields))
        return {f: fields[f] if f in fields else jnp.asarray(getattr(m0, f), jnp.float32) for f in self.fields}

    def _inertia(self, prim: dict[str, jax.Array]) -> dict[str, jax.Array]:
        """Inertia of the bodies the genes touch, by morphology.segment_inertia's laws: a table tensor times
        :func:`~mjx_biped.physics.morphology.inertia_ratio` (principal axes kept), or with
        ``body.inertia = "box"`` a segment's uniform box itself."""
        m0 = self.m0
        b = np.flatnonzero(self._touched)
        g = self._shape[b]
        mass0 = jnp.asarray(m0.body_mass[b], jnp.float32)
        mass = prim.get("body_mass", jnp.asarray(m0.body_mass, jnp.float32))[b]
        size0 = 2 * jnp.asarray(m0.geom_size[np.maximum(g, 0)], jnp.float32)
        size = 2 * prim.get("geom_size", jnp.asarray(m0.geom_size, jnp.float32))[np.maximum(g, 0)]
        sq = lambda s: jnp.where(self._sphere[b], s[:, 0] ** 2, jnp.sum(s * s, -1))  # a sphere's size: 2 r
        ratio = jnp.where(g >= 0, mass * sq(size) / (mass0 * sq(size0)), mass / mass0)
        inertia = jnp.asarray(m0.body_inertia[b], jnp.float32) * ratio[:, None]
        iquat = jnp.asarray(m0.body_iquat[b], jnp.float32)
        seg = self._segment[b]
        if self.cfg.body.inertia == "box" and seg.any():
            x, y, z = size[:, 0], size[:, 1], size[:, 2]
            box = mass[:, None] * jnp.stack([y * y + z * z, x * x + z * z, x * x + y * y], -1) / 12
            bi, bq = setconst.principal_inertia(jnp.concatenate([box, jnp.zeros_like(box)], -1))
            inertia = jnp.where(seg[:, None], bi, inertia)
            iquat = jnp.where(seg[:, None], bq, iquat)
        return {"body_inertia": jnp.asarray(m0.body_inertia, jnp.float32).at[b].set(inertia),
                "body_iquat": jnp.asarray(m0.body_iquat, jnp.float32).at[b].set(iquat)}

    def _project_rows(self, prim: dict, fields: dict) -> dict[str, jax.Array]:
        """model.finish's own fields from the derived ones: motor inverse weights, ODE row impedances."""
        cfg, m0 = self.cfg, self.m0
        out = {}
        dof_iw = fields["dof_invweight0"]
        if cfg.body.welds in model.SOFT_WELDS or cfg.sim.dampers == "solver":
            mm = setconst.mass_matrix(self.statics, self._mx, prim)
            h = cfg.sim.timestep
            if cfg.sim.dampers != "solver":
                mm = mm + h * jnp.diag(jnp.asarray(m0.dof_damping, jnp.float32))
                if m0.ntendon:
                    jt = jnp.asarray(self.statics.ten_J, jnp.float32)  # fixed tendons: constant
                    mm = mm + h * jt.T @ jnp.diag(jnp.asarray(m0.tendon_damping, jnp.float32)) @ jt
            diag = jnp.diag(setconst.spd_inverse(mm))  # no LAPACK: its batched CPU call can deadlock (cpu_linalg)
            dofs = m0.jnt_dofadr[[mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_JOINT, j) for j in model.JOINTS]]
            dof_iw = dof_iw.at[dofs].set(diag[dofs])
            out["dof_invweight0"] = dof_iw
        out.update(model.ode_row_fields(m0, cfg, fields["body_invweight0"], dof_iw, jnp))
        return out

    def largest_rbound(self) -> np.ndarray:
        """(ngeom,) the largest bounding radius each geom takes over the genes' ranges
        (backend.put_model's ``rbound``). A geom's sizes are affine in the genes, so each size's largest
        magnitude lies at a corner of the ranges, taken per size; every radius grows with the sizes'
        magnitudes, so the radius of those sizes bounds it from above."""
        lay, size0 = self.layout, np.asarray(self.m0.geom_size, np.float64)
        lo, hi = np.asarray(lay.lo, np.float64) - 1.0, np.asarray(lay.hi, np.float64) - 1.0
        top, bottom = size0.copy(), size0.copy()
        for k, c in enumerate(self.columns):
            col = np.asarray(c["geom_size"], np.float64)
            top += np.maximum(lo[k] * col, hi[k] * col)
            bottom += np.minimum(lo[k] * col, hi[k] * col)
        size = np.maximum(np.abs(top), np.abs(bottom))
        return np.asarray(setconst.bounds(self.statics, self._mx, jnp.asarray(size, jnp.float32))[0], np.float64)

    def apply(self, mx, genes: jax.Array):
        """``mx`` with the mapped fields of every world: ``genes`` (N, K) gene values -> per-world fields
        with a leading world axis (in_axes as model.batch_model gives them)."""
        fields = jax.vmap(self.fields_of)(genes)
        return model.batch_model(mx, fields)[0]


class _Posed:
    """The fields a tuck gene moves (POSED), as a JAX function of every gene of the world: the legs' body
    frames (model.leg_frames: positions and pitches against the parent, joint anchors, the knee sites) and
    the pelvis's start height that keeps the stance sole where the table body's is, all from the
    morphology's own kinematics over jax.numpy, the other genes' lengths and widths included. The affine
    columns of these fields cannot compose with a pose (a longer shank moves its foot along the pose's
    direction), so for a tucked body these entries are computed here entirely; every other entry keeps
    its columns."""

    def __init__(self, cfg: ExperimentConfig, m0: mujoco.MjModel):
        self.cfg, self.m0 = cfg, m0
        self.soft = cfg.body.welds in model.SOFT_WELDS

        def bid(n):
            return mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_BODY, n)

        self.pelvis = bid("pelvis")
        self.massless_pelvis = bool(np.array_equal(m0.body_ipos[self.pelvis], m0.body_pos[self.pelvis]))
        self.root_z = int(m0.jnt_qposadr[mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_JOINT, "root")]) + 2
        self.segments = {s: [bid(f"{seg}_{s}") for seg in ("thigh", "shank", "foot")] for s in "LR"}
        # A segment's joints at its hinge's anchor (the hinge, and the compliance rows or the lateral ankle
        # there); the leg's hip slides sit at the thigh's origin, which no pose moves.
        self.joints = {}
        for s in "LR":
            for k, (b, j) in enumerate(zip(self.segments[s], ("hip", "knee", "ankle"))):
                h = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_JOINT, f"{j}_{s}")
                self.joints[s, k] = [i for i in np.flatnonzero(m0.jnt_bodyid == b)
                                     if np.array_equal(m0.jnt_pos[i], m0.jnt_pos[h])]
        self.knee = {s: mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, f"knee_{s}") for s in "LR"}

    def entries(self) -> dict[str, np.ndarray]:
        """Per posed field, the rows (or qpos addresses) this map sets."""
        seg = np.array(self.segments["L"] + self.segments["R"])
        return {"body_pos": np.concatenate([[self.pelvis], seg]), "body_quat": seg,
                "jnt_pos": np.array([i for v in self.joints.values() for i in v], int),
                "site_pos": np.array([self.knee["L"], self.knee["R"]]),
                "qpos0": np.array([self.root_z]), "qpos_spring": np.array([self.root_z]),
                # MuJoCo frames a massless body without <inertial> (the pelvis) at its own position
                "body_ipos": np.array([self.pelvis] if self.massless_pelvis else [], int)}

    def take_columns(self, names, columns: list[dict]) -> None:
        """Zero the tuck genes' columns of the posed fields (this map computes them), after checking that
        they move no entry it does not set."""
        ent = self.entries()
        for n, c in zip(names, columns):
            if not n.startswith("tuck"):
                continue
            for f in set(POSED) & set(c):
                moved = np.flatnonzero(np.any(np.abs(c[f].reshape(len(c[f]), -1)) > 0, axis=-1))
                if not set(moved) <= set(ent[f].tolist()):
                    raise ConfigError(f"morph.{n}: moves {f} rows {sorted(set(moved) - set(ent[f].tolist()))} that "
                                      "the body map's kinematics do not cover")
                c[f] = np.zeros_like(c[f])

    def morphology(self, names, values, xp=jnp) -> morph.Morphology:
        """The legs' morphology of one world (its scale factors traced with ``xp = jnp``)."""
        cfg = self.cfg
        body = cfg.body.morphology
        scale = {k: values[i] for i, n in enumerate(names) for k in genotype.gene_keys(n, body)}
        return morph.scaled_legs(model.morphology_of(cfg), scale, cfg.morph.inertia, xp)

    def __call__(self, names, values, out: dict, fields) -> dict[str, jax.Array]:
        m0 = self.m0
        with jax.default_matmul_precision("highest"):  # no TF32 in the legs' rotations on GPUs
            g = self.morphology(names, jnp.asarray(values, jnp.float32))
            z = g.hip_height(self.cfg.body.start_height, jnp)
            res = {f: out[f] if f in out else jnp.asarray(getattr(m0, f), jnp.float32) for f in POSED}
            res["body_pos"] = res["body_pos"].at[self.pelvis, 2].set(z)
            if self.massless_pelvis:
                res["body_ipos"] = res["body_ipos"].at[self.pelvis, 2].set(z)
            res["qpos0"] = res["qpos0"].at[self.root_z].set(z)
            res["qpos_spring"] = res["qpos_spring"].at[self.root_z].set(z)
            for s, side in (("L", 1), ("R", -1)):
                frames, knee = model.leg_frames(g, side, *model.leg_anchor(g, side, self.soft, jnp), xp=jnp)
                for k, (b, (local, rel, jlocal)) in enumerate(zip(self.segments[s], frames)):
                    res["body_pos"] = res["body_pos"].at[b].set(local)
                    res["body_quat"] = res["body_quat"].at[b].set(
                        jnp.stack([jnp.cos(rel / 2), 0.0 * rel, jnp.sin(rel / 2), 0.0 * rel]))
                    for j in self.joints[s, k]:
                        res["jnt_pos"] = res["jnt_pos"].at[j].set(jlocal)
                res["site_pos"] = res["site_pos"].at[self.knee[s]].set(knee)
        return {f: v for f, v in res.items() if f in fields}


def _lowest_points(m: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) the lowest z of each walker geom in the start pose (the floor and height field at +inf)."""
    return _extents(m)[0][:, 2]


def _extents(m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(ngeom, 3) the least and greatest x, y, z of each walker geom in the start pose (boxes by their corners,
    spheres by their radius; the floor and height field at +inf and -inf)."""
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    lo, hi = np.full((m.ngeom, 3), np.inf), np.full((m.ngeom, 3), -np.inf)
    for g in range(m.ngeom):
        if m.geom_bodyid[g] == 0:
            continue
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            half = np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]
        else:
            half = np.full(3, m.geom_size[g, 0])
        lo[g], hi[g] = d.geom_xpos[g] - half, d.geom_xpos[g] + half
    return lo, hi
