"""How many of Linux's memory maps a loaded XLA:CPU program takes, and whether they come back when it is freed.

The rough-ground body-genes evaluator of tests/test_body_ground.py (2 runs x 8 worlds, 1 s), then one trajectory
of a body compiled alone, then ``runtime.release_programs()``; the process's maps after each (``vm.max_map_count``
is 65,530 on a usual Linux). Run from the repository root, best on a warm cache (``MJX_BIPED_CACHE``):

    python scripts/evidence/program_maps.py
"""

from __future__ import annotations

import numpy as np


def main() -> None:
    from mjx_biped import runtime

    runtime.configure()
    import jax.numpy as jnp
    from mujoco import mjx

    from mjx_biped import config, genotype
    from mjx_biped.evolution import evaluator
    from mjx_biped.physics import body_genes, rollout

    print(f"start: {runtime.memory_maps()} maps (vm.max_map_count {open('/proc/sys/vm/max_map_count').read().strip()})")
    genes = {"thigh": {"lo": 0.8, "hi": 1.25}, "shank": {"lo": 0.8, "hi": 1.25}, "foot_mass": {"lo": 0.6, "hi": 1.6}}
    cfg = config.resolve({"morph": genes}, {"runs": 2, "ga.population": 8, "sim.lifetime": 1.0, "sim.chunk_steps": 50,
                                            "sim.terrain": "rough", "sim.terrain_step": 0.15, "condition": "maps"})
    ev = evaluator.Evaluator([cfg])
    lay = ev.body_map.layout
    rng = np.random.default_rng(4)
    bodies = np.zeros((2, 8, 2 * lay.n_genes), np.float32)
    bodies[..., 0::2], bodies[..., 1::2] = rng.uniform(lay.lo, lay.hi, (2, 8, lay.n_genes)), 0.1
    genomes = genotype.random_genomes(rng, (2, 8), genotype.Layout(), 0.03)
    ev([jnp.asarray(genomes)], [jnp.asarray(bodies)])
    print(f"after the rough-ground evaluator: {runtime.memory_maps()} maps")
    m, idx = body_genes.build(cfg, dict(zip(lay.names, [1.0] * lay.n_genes)), run=0)
    traj = rollout.make_trajectory(cfg, idx, cfg.n_steps)
    traj(mjx.put_model(m), mjx.make_data(m), genotype.weights(jnp.asarray(genomes[0, 0]), genotype.Layout()))
    print(f"after one trajectory of a body compiled alone: {runtime.memory_maps()} maps")
    del ev, traj
    runtime.release_programs()
    print(f"after runtime.release_programs(): {runtime.memory_maps()} maps")


if __name__ == "__main__":
    main()
