"""Rough terrain: a seeded MuJoCo height field, and the ground height under any point.

Beyond the paper (Solomon et al. evolve and test on rough ground; the paper names it as a reason
its walkers did worse). ``sim.terrain = "rough"`` replaces the floor plane by a height field over
x in [-2, terrain_length], y in [-2, 2]: heights drawn uniformly in [0, H] at every
``terrain_cell`` grid point (H = ``terrain_step`` x the leg length), zero on the start patch
(x < 0.5 m) and ramped in over the next metre, so every walker starts flush as on flat ground.
MuJoCo triangulates each cell into two triangles; :func:`height` evaluates that same surface,
which the geometric fall test needs (a fall body below the local ground has touched it).
Outside the field there is no ground: leaving it counts as a fall.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from ..config import SimConfig

X_START, HALF_WIDTH, BASE = -2.0, 2.0, 0.05
FLAT_UNTIL, RAMP = 0.5, 1.0


@dataclass(frozen=True)
class Grid:
    """Placement of the height field: MuJoCo's ``hfield size`` and the geom position."""

    nrow: int               # samples along y
    ncol: int               # samples along x
    size: tuple[float, float, float, float]  # (x half-extent, y half-extent, max height, base depth)
    centre: tuple[float, float]               # (x, y) of the geom


def grid(sim: SimConfig, leg_length: float) -> Grid:
    """The height field's shape and placement for ``sim`` and a leg of ``leg_length`` m."""
    length = sim.terrain_length - X_START
    ncol = int(round(length / sim.terrain_cell)) + 1
    nrow = int(round(2 * HALF_WIDTH / sim.terrain_cell)) + 1
    top = sim.terrain_step * leg_length
    return Grid(nrow, ncol, (length / 2, HALF_WIDTH, top, BASE), (X_START + length / 2, 0.0))


def heights(sim: SimConfig, g: Grid, seed: int) -> np.ndarray:
    """(nrow * ncol,) normalised heights in [0, 1] (MuJoCo's ``hfield_data``, row = y, col = x)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x7E44A1]))
    z = rng.uniform(0.0, 1.0, (g.nrow, g.ncol))
    x = np.linspace(g.centre[0] - g.size[0], g.centre[0] + g.size[0], g.ncol)
    z *= np.clip((x - FLAT_UNTIL) / RAMP, 0.0, 1.0)[None, :]
    return z.reshape(-1).astype(np.float32)  # MuJoCo stores hfield_data in float32


def height(data: jnp.ndarray, g: Grid, x: jnp.ndarray, y: jnp.ndarray) -> jnp.ndarray:
    """Ground height at world (x, y) on MuJoCo's triangulated surface; +inf off the field (so a
    walker that leaves the field has fallen).

    ``data`` is the flat ``hfield_data`` of this world. Each cell (c, r) is split along its
    diagonal from (c, r) to (c+1, r+1), as in MuJoCo's (and MJX's) height-field prisms.
    """
    sx, sy, top, _ = g.size
    dx, dy = 2 * sx / (g.ncol - 1), 2 * sy / (g.nrow - 1)
    fx = (x - (g.centre[0] - sx)) / dx
    fy = (y - (g.centre[1] - sy)) / dy
    inside = (fx >= 0) & (fx <= g.ncol - 1) & (fy >= 0) & (fy <= g.nrow - 1)
    c = jnp.clip(jnp.floor(fx), 0, g.ncol - 2).astype(jnp.int32)
    r = jnp.clip(jnp.floor(fy), 0, g.nrow - 2).astype(jnp.int32)
    u, v = fx - c, fy - r
    z = lambda rr, cc: data[rr * g.ncol + cc] * top
    z00, z10, z01, z11 = z(r, c), z(r, c + 1), z(r + 1, c), z(r + 1, c + 1)
    upper = z00 + u * (z11 - z01) + v * (z01 - z00)   # triangle (0,0) (1,1) (0,1)
    lower = z00 + u * (z10 - z00) + v * (z11 - z10)   # triangle (0,0) (1,0) (1,1)
    return jnp.where(inside, jnp.where(v > u, upper, lower), jnp.inf)
