"""Per step, the largest |qpos| difference of 8 mapped worlds (one program, tests/test_warp.py WARP_BODIES) to each
body compiled alone, on IMPL (jax or warp; Warp on its CPU backend): python scripts/evidence/body_map_floor.py BODY IMPL
(run from the repository root). Columns: steps 1, 2, 5, 20, 50, 100, 150, 200."""
import sys

sys.path.insert(0, "tests")
import numpy as np
import jax
import jax.numpy as jnp
from functools import partial
import test_warp as t
from conftest import TINY, random_genomes
from mjx_biped import config, genotype
from mjx_biped.physics import backend, body_genes, model, rollout, controller as ctl
body, impl = sys.argv[1], sys.argv[2]
n_worlds = 8
table, over = t.WARP_BODIES[body]
cfg = config.resolve(table, {**TINY, "sim.impl": impl, "runs": 1, "ga.population": n_worlds, **over})
bm = body_genes.BodyMap(cfg)
lay = bm.layout
rng = np.random.default_rng(5)
values = rng.uniform(lay.lo, lay.hi, (n_worlds, lay.n_genes)).astype(np.float32)
g = random_genomes(np.random.default_rng(9), (1, n_worlds))
g[..., ::3] *= 20.0
w = genotype.weights(jnp.asarray(g[0]), genotype.Layout())
m0, idx = bm.m0, bm.idx
mx = backend.put_model(m0, impl)
axes = model.batch_model(mx, {f: np.zeros((1,) + getattr(m0, f).shape) for f in bm.fields})[1]
step = jax.vmap(partial(rollout.world_step, idx=idx, cfg=cfg), in_axes=(axes, 0, 0, 0))
bd = backend.of(cfg).data_batcher(m0)
@jax.jit
def run(mx, d0, w, genes):
    m = bm.apply(mx, genes)
    d = bd(d0, n_worlds).replace(qpos=m.qpos0)
    cs = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_worlds,) + x.shape), ctl.initial_state(nv=d0.qvel.shape[0]))
    def body(c, _):
        d, cs = c
        d, cs, f = step(m, d, cs, w)
        return (d, cs), d.qpos
    return jax.lax.scan(body, (d, cs), None, length=cfg.n_steps)[1]
qb = np.asarray(run(mx, backend.make_data(m0), w, jnp.asarray(values)))  # (T, N, nq)
traj = None
for i in range(n_worlds):
    m, idx1 = body_genes.build(cfg, dict(zip(lay.names, values[i].tolist())))
    traj = traj or rollout.make_trajectory(cfg, idx1, cfg.n_steps, mj_model=m)
    q, _ = (np.asarray(a) for a in traj(backend.put_model(m, impl), backend.make_data(m), w[i]))
    e = np.abs(qb[:, i] - q[1:]).max(axis=1)
    print(impl, i, " ".join(f"{e[k]:.1e}" for k in (0, 1, 4, 19, 49, 99, 149, 199)))
