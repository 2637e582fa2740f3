"""Fall rate of a stored winner under perturbed starts: the statistic Solomon et al. report
(12 % of trials on flat ground, 17 % on rough terrain).

Each trial starts from the winner's start pose with every hinge angle perturbed by N(0, noise) rad
(clipped to the joint's range); trial 0 is the unperturbed start. On rough ground (the run's own,
or ``terrain="rough"`` for a walker evolved on flat ground) trial i walks on the terrain of seed
``terrain_seed + i``: by default seeds from 10 000 on, which no evolution run walked on. All trials
run as one batch.

Each result file is written whole or not at all (:func:`~mjx_biped.storage.store.atomic_write`): where the
file system refuses, a :class:`~mjx_biped.storage.runs.StorageError` names the file and the one there stays.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .. import config, runtime
from ..storage import runs, store
from ..evolution import evaluator
from ..physics import backend, rollout


HELD_OUT_TERRAIN_SEED = 10_000


def fall_rate(run_dir: str | Path, trials: int, noise: float = 0.05, seed: int = 0,
              lifetime: float | None = None, start_offset: np.ndarray | None = None, out: str | Path | None = None,
              log=print, terrain: str | None = None, terrain_seed: int = HELD_OUT_TERRAIN_SEED,
              impl: str | None = None) -> dict:
    """Evaluate a run's winner ``trials`` times; write and return the fall statistics.

    ``run_dir`` is one run directory, or a condition directory: then every run's winner is
    evaluated in the same batch, on the same perturbations and terrains, each run's result is
    written to its own directory and the condition's to ``DIR/fall_rates.json``.
    ``start_offset`` (nq,) is added to every trial's start configuration (for tests and scripted
    perturbations, e.g. lowering the pelvis). ``impl`` evaluates on another ``sim.impl`` than the run's own
    (a GPU's MJX-Warp winners on a CPU's MJX-JAX, say); each record names the one used.
    """
    path = Path(run_dir)
    run_dirs = runs.finished_runs(path)
    if not run_dirs:
        raise FileNotFoundError(f"evaluate: {path} holds no finished run (winner.json)")
    cfg, _ = runs.read_run(run_dirs[0])
    winners = [runs.read_run(r)[1] for r in run_dirs]
    over = {}
    if lifetime is not None:
        over["sim.lifetime"] = lifetime
    if terrain is not None:
        over["sim.terrain"] = terrain
    if impl is not None:
        over["sim.impl"] = impl
    cfg = backend.concrete(config.resolve(cfg.to_dict(), over).physics)  # the evaluator needs no GA settings
    ev = evaluator.Evaluator([cfg], per_world_fields=True)
    idx, m = ev.idx, ev.m
    rng = np.random.default_rng(seed)
    offset = np.zeros((trials, m.nq))
    jnt = np.array([mj for mj in idx.jnt_qpos])
    lo, hi = m.jnt_range[[m.jnt_qposadr.tolist().index(a) for a in jnt]].T
    offset[1:, jnt] = np.clip(rng.normal(0.0, noise, (trials - 1, len(jnt))), lo, hi)
    if start_offset is not None:
        offset += np.asarray(start_offset)[None]
    # One world per (run, trial), each its own "run" of one walker, so each trial has its own terrain.
    genomes = jnp.asarray(np.repeat(np.array([w["genome"] for w in winners], np.float32), trials, axis=0)[:, None])
    body = np.repeat(np.array([w["body"] for w in winners], np.float32), trials, axis=0)[:, None]
    rough = cfg.sim.rough
    seeds = terrain_seed + np.arange(trials)
    log(runtime.compiling(f"the rollout for {len(run_dirs) * trials} worlds", rollout.compile_cost(cfg)))
    o = ev([genomes], [body], qpos_offset=np.tile(offset, (len(run_dirs), 1)),
           terrain_seeds=[np.tile(seeds, len(run_dirs))] if rough else None)[0]
    fell = np.asarray(o.fell).reshape(len(run_dirs), trials)
    fit = np.asarray(o.fitness).reshape(len(run_dirs), trials)
    steps = np.asarray(o.steps).reshape(len(run_dirs), trials)
    nonfinite = np.asarray(o.nonfinite).reshape(len(run_dirs), trials)
    results = []
    finite_or_none = lambda x: float(x) if np.isfinite(x) else None  # JSON has no infinities
    for k, (run, w) in enumerate(zip(run_dirs, winners)):
        f, ok = fit[k], ~nonfinite[k]
        n_ok, n_fell = int(ok.sum()), int(fell[k][ok].sum())
        res = {"run_dir": str(run), "trials": trials, "noise_rad": noise, "seed": seed, "lifetime": cfg.sim.lifetime,
               "impl": cfg.sim.impl,
               "terrain": cfg.sim.terrain, "terrain_seeds": [int(seeds[0]), int(seeds[-1])] if rough else None,
               "fell": n_fell, "fall_rate": n_fell / n_ok if n_ok else None, "nonfinite": trials - n_ok,
               "fitness_mean": float(np.mean(f[np.isfinite(f)])) if np.isfinite(f).any() else None,
               "fitness_unperturbed": finite_or_none(f[0]), "stored_fitness": finite_or_none(w["fitness"]),
               "fitness_per_trial": [finite_or_none(x) for x in f],
               "fell_per_trial": (fell[k] & ok).astype(int).tolist(), "nonfinite_per_trial": (~ok).astype(int).tolist(),
               "steps_per_trial": steps[k].tolist()}
        suffix = "" if terrain is None else f"_{terrain}"  # on other ground: kept beside the run's own
        dest = Path(out) if out and len(run_dirs) == 1 else run / f"fall_rate{suffix}.json"
        store.atomic_write(dest, _json(res))
        results.append(res)
        rate = (f"fall rate {n_fell}/{n_ok} = {100 * res['fall_rate']:.1f} %" if n_ok else "no fall rate")
        bad = f" ({trials - n_ok} of {trials} trials non-finite, not counted)" if n_ok < trials else ""
        log(f"{run.name}: {rate}{bad} within {cfg.sim.lifetime:g} s on {cfg.sim.terrain} ground "
            f"(joint noise {noise} rad); mean fitness {_metres(res['fitness_mean'])}; wrote {dest}")
    if run_dirs == [path]:
        return results[0]
    rates = np.array([r["fall_rate"] for r in results if r["fall_rate"] is not None])
    summary = {"condition_dir": str(path), "runs": len(run_dirs), "trials": trials, "terrain": cfg.sim.terrain,
               "noise_rad": noise, "lifetime": cfg.sim.lifetime,
               "fall_rate_mean": float(rates.mean()) if rates.size else None,
               "fall_rate_median": float(np.median(rates)) if rates.size else None,
               "fall_rate_per_run": [r["fall_rate"] for r in results],
               "nonfinite": sum(r["nonfinite"] for r in results)}
    dest = Path(out) if out else path / f"fall_rates{suffix}.json"
    store.atomic_write(dest, _json(summary))
    bad = f"; {summary['nonfinite']} trial(s) non-finite, not counted" if summary["nonfinite"] else ""
    mean = f"mean fall rate {100 * summary['fall_rate_mean']:.1f} %" if rates.size else "no fall rate"
    log(f"{path}: {mean} over {len(run_dirs)} runs x {trials} trials{bad}; wrote {dest}")
    return summary


def _json(obj) -> bytes:
    return (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode()  # strict JSON: non-finite values are None above


def _metres(v: float | None) -> str:
    """A fitness as the other lines print one (None: no finite trial)."""
    return "none (no finite trial)" if v is None else f"{v:.3f} m"
