"""Body genes where the ground or the fitness point depends on them: each world's distance at its own hip block,
and mapped worlds on their runs' rough ground against each body compiled alone."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from conftest import TINY, put_alone, random_genomes
from mjx_biped import config, genotype
from mjx_biped.evolution import evaluator
from mjx_biped.physics import backend, body_genes, model, rollout
from test_body_genes import R

@pytest.mark.slow
def test_fitness_is_measured_at_each_worlds_own_hip_block():
    """The fitness point (the left hip block's centre, A21) moves with a hip_width gene: each world's distance
    is its own hip block's. Started turned 90 degrees (the hip block's y offset then lies along x) for one step,
    every world's fitness is its own body's hip block, not the table body's (0.0042-0.0166 m apart here)."""
    cfg = config.resolve({"morph": {"hip_width": {"lo": 0.9, "hi": 1.4}}},
                         {**TINY, "runs": 1, "ga.population": 8, "sim.lifetime": 0.005})
    ev = evaluator.Evaluator([cfg])
    lay = ev.body_map.layout
    hip = np.where(np.arange(8) % 2, 1.4, 0.9).astype(np.float32)
    bodies = np.stack([hip, np.full(8, 0.1, np.float32)], -1)[None]
    offset = np.zeros((8, ev.m.nq), np.float32)
    offset[:, 3], offset[:, 6] = np.cos(np.pi / 4) - 1.0, np.sin(np.pi / 4)  # root quaternion (1,0,0,0) -> yaw 90
    g = random_genomes(np.random.default_rng(2), (1, 8))
    fit = np.asarray(ev([jnp.asarray(g)], [jnp.asarray(bodies)], qpos_offset=offset)[0].fitness).ravel()
    for i, h in enumerate(hip):
        own = body_genes.build(cfg, {lay.names[0]: float(h)})[1].hip_block_L
        assert fit[i] == pytest.approx(ev.m.qpos0[0] - own[1], abs=1e-3)  # x of R_z(90) @ (0, y, 0) is -y
        assert abs(fit[i] - (ev.m.qpos0[0] - ev.idx.hip_block_L[1])) > 3e-3 or h == 1.0


@pytest.mark.slow
def test_mapped_bodies_walk_their_runs_rough_ground_as_each_body_compiled_alone():
    """Body genes on rough ground: the Evaluator's mapped worlds, each on its run's terrain, against each body
    compiled alone with that run's terrain (model.finish) over 1 s: the same fitness, steps and fall (the chaos
    floor: most worlds to 1e-4 m, as on flat ground), and not the flat-ground outcome (a height field's contacts
    are not a plane's); every world's height field is its run's."""
    genes = {"thigh": {"lo": 0.8, "hi": 1.25}, "shank": {"lo": 0.8, "hi": 1.25}, "foot_mass": R}
    cfg = config.resolve({"morph": genes}, {**TINY, "runs": 2, "ga.population": 8, "sim.terrain": "rough",
                                            "sim.terrain_step": 0.15})
    ev = evaluator.Evaluator([cfg])
    lay = ev.body_map.layout
    rng = np.random.default_rng(4)
    values = rng.uniform(lay.lo, lay.hi, (2, 8, lay.n_genes)).astype(np.float32)
    bodies = np.zeros((2, 8, 2 * lay.n_genes), np.float32)
    bodies[..., 0::2], bodies[..., 1::2] = values, 0.1
    g = random_genomes(np.random.default_rng(6), (2, 8))
    g[..., ::3] *= 20.0  # strong reflexes: the walkers stride onto the rough patch within the second
    out = ev([jnp.asarray(g)], [jnp.asarray(bodies)])[0]
    flat = evaluator.Evaluator([config.resolve({"morph": genes}, {**TINY, "runs": 2, "ga.population": 8})])
    out_flat = flat([jnp.asarray(g)], [jnp.asarray(bodies)])[0]
    traj = None
    same = []
    for r in range(2):
        for p in range(8):
            m, idx = body_genes.build(cfg, dict(zip(lay.names, values[r, p].tolist())), run=r)
            traj = traj or rollout.make_trajectory(cfg, idx, cfg.n_steps)
            q, fallen = (np.asarray(a) for a in traj(put_alone(m, ev.mx), mjx.make_data(m),
                                                     genotype.weights(jnp.asarray(g[r, p]), genotype.Layout())))
            k = int(np.argmax(fallen)) + 1 if fallen.any() else cfg.n_steps
            x = float(rollout.hip_block_x(jnp.asarray(q[k]), idx))
            same.append(abs(x - float(out.fitness[r, p])) < 1e-4 and k == int(out.steps[r, p])
                        and fallen.any() == bool(out.fell[r, p]))
    assert np.mean(same) >= 0.75, same
    assert np.mean(np.abs(np.asarray(out.fitness) - np.asarray(out_flat.fitness)) > 1e-3) >= 0.5  # the ground matters
    # Each world walks its own run's terrain (which differ past the flat start patch the walkers stay on here).
    placed = np.asarray(ev.model_for([jnp.asarray(bodies)]).hfield_data).reshape(2, 8, -1)
    ground = model.terrain_data(cfg, np.arange(2))
    assert (placed == ground[:, None]).all() and not np.array_equal(ground[0], ground[1])


def test_height_field_patches_cover_the_largest_body():
    """MJX-JAX tests a geom against a patch of height-field cells sized from a static copy of the model's
    bounding radii (mjx collision_driver), one for every world. With per-world bodies on rough ground and box
    contacts (sim.friction_model = coulomb) the patch is the largest body's of the gene ranges, the body map's
    and the leg gene's alike, so that a larger foot meets every cell it reaches, as it does compiled alone
    (the table body's patch, 4x4 cells, is smaller than a 1.6x foot's, 5x5)."""
    from mujoco.mjx._src import collision_driver

    def patches(mx):
        return sorted(k.subgrid_size for k in collision_driver._geom_groups(mx) if k.subgrid_size)

    rough = {**TINY, "runs": 1, "ga.population": 8, "sim.terrain": "rough", "sim.friction_model": "coulomb",
             "sim.impl": "jax"}
    cfg = config.resolve({"morph": {"foot": {"lo": 0.8, "hi": 1.6}, "shank": {"lo": 0.9, "hi": 1.1}}}, rough)
    ev = evaluator.Evaluator([cfg])
    big, _ = body_genes.build(cfg, {"foot": 1.6, "shank": 1.1})
    assert np.all(ev.mx._impl.geom_rbound_hfield >= big.geom_rbound - 1e-6)
    assert patches(ev.mx) == patches(mjx.put_model(big)) != patches(mjx.put_model(ev.m))
    leg = config.resolve(overrides={**rough, "body.morphology": "sq", "body.leg_gene": True})
    ev = evaluator.Evaluator([leg])
    assert patches(ev.mx) == patches(mjx.put_model(model.build(leg, 2.0)[0])) != patches(mjx.put_model(ev.m))
    from mjx_biped.outputs import benchmark  # the bench's episode is the runs' (the same patch)

    put, seen = backend.put_model, []

    def keep(*a, **k):
        seen.append(put(*a, **k))
        return seen[-1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(backend, "put_model", keep)
        benchmark.rollout_program(cfg, 2, 3)  # builds the program; nothing compiles until it is called
    assert patches(seen[0]) == patches(mjx.put_model(big))
    flat = evaluator.Evaluator([config.resolve({"morph": {"foot": {"lo": 0.8, "hi": 1.6}}},
                                               {**rough, "sim.terrain": "flat"})])
    assert np.array_equal(flat.mx._impl.geom_rbound_hfield, mjx.put_model(flat.m)._impl.geom_rbound_hfield)
