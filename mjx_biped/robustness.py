"""Fall rate of a stored winner under perturbed starts: the statistic Solomon et al. report
(12 % of trials on flat ground, 17 % on rough terrain).

Each trial starts from the winner's start pose with every hinge angle perturbed by N(0, noise) rad
(clipped to the joint's range); trial 0 is the unperturbed start. All trials run as one batch.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from . import config, experiment
from .render import load_run


def fall_rate(run_dir: str | Path, trials: int, noise: float = 0.05, seed: int = 0,
              lifetime: float | None = None, start_offset: np.ndarray | None = None, out: str | Path | None = None,
              log=print) -> dict:
    """Evaluate the run's winner ``trials`` times; write and return the fall statistics.

    ``start_offset`` (nq,) is added to every trial's start configuration (for tests and scripted
    perturbations, e.g. lowering the pelvis).
    """
    run = Path(run_dir)
    cfg, winner = load_run(run)
    # One "population" of trials; the GA fields only need to stay valid for it.
    over = {"runs": 1, "ga.population": trials, "ga.parent_fraction": 1.0, "ga.elite_fraction": 0.0, "preload": ""}
    if lifetime is not None:
        over["sim.lifetime"] = lifetime
    cfg = config.resolve(cfg.to_dict(), over)
    ev = experiment.Evaluator([cfg], per_world_fields=True)
    idx = ev.legs[0].idx
    m = ev.legs[0].m1
    rng = np.random.default_rng(seed)
    offset = np.zeros((trials, m.nq))
    jnt = np.array([mj for mj in idx.jnt_qpos])
    lo, hi = m.jnt_range[[m.jnt_qposadr.tolist().index(a) for a in jnt]].T
    offset[1:, jnt] = np.clip(rng.normal(0.0, noise, (trials - 1, len(jnt))), lo, hi)
    if start_offset is not None:
        offset += np.asarray(start_offset)[None]
    genomes = jnp.broadcast_to(jnp.asarray(winner["genome"], jnp.float32), (1, trials, len(winner["genome"])))
    body = np.broadcast_to(np.asarray(winner["body"], np.float32), (1, trials, 2))
    o = ev([genomes], [body], qpos_offset=offset)[0]
    fell = np.asarray(o.fell)[0]
    fit = np.asarray(o.fitness)[0]
    res = {"run_dir": str(run), "trials": trials, "noise_rad": noise, "seed": seed, "lifetime": cfg.sim.lifetime,
           "fell": int(fell.sum()), "fall_rate": float(fell.mean()),
           "nonfinite": int(np.asarray(o.nonfinite).sum()),
           "fitness_mean": float(np.mean(fit[np.isfinite(fit)])) if np.isfinite(fit).any() else None,
           "fitness_unperturbed": float(fit[0]), "stored_fitness": float(winner["fitness"]),
           "fell_per_trial": fell.astype(int).tolist(), "steps_per_trial": np.asarray(o.steps)[0].tolist()}
    dest = Path(out) if out else run / "fall_rate.json"
    dest.write_text(json.dumps(res, indent=2) + "\n")
    log(f"fall rate {res['fell']}/{trials} = {100 * res['fall_rate']:.1f} % within {cfg.sim.lifetime:g} s "
        f"(joint noise {noise} rad); mean fitness {res['fitness_mean']}; wrote {dest}")
    return res
