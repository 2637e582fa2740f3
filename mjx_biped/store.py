"""The on-disk format of an experiment: every file the GA loop writes, written atomically.

Layout of an experiment directory::

    DIR/summary.json            condition, preset, seed, per run: run, winner_fitness, generations
    DIR/config.json             the resolved config (every field)
    DIR/checkpoint.npz          GA state + curves (+ the elites' outcomes), the resume point
    DIR/run_000/config.json     resolved config, versions and device of this run
    DIR/run_000/curve.csv       one row per evaluated generation from 0 (:data:`CURVE_COLUMNS`)
    DIR/run_000/population.npz  final population (genomes, body genes, fitness)
    DIR/run_000/winner.json     the winner's genotypes and fitness

The reading side, free of JAX, is :mod:`mjx_biped.runs`; file names live there.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import ga, genotype, rollout
from .config import ConfigError, ExperimentConfig, flatten, from_dict
from . import runs
from .runs import CURVE_COLUMNS, CheckpointError  # noqa: F401 (raised here, defined with the reader)

CHECKPOINT_FORMAT = "mjx_biped.checkpoint/1"


def atomic_write(path: Path, data: bytes) -> None:
    if jax.process_index() != 0:  # multi-host: every process computes the same; one writes
        return
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json(path: Path, obj: Any) -> None:
    atomic_write(path, (json.dumps(obj, indent=2, allow_nan=True) + "\n").encode())


def curve_rows(gen: int, out: rollout.Outcome) -> np.ndarray:
    """(R, len(CURVE_COLUMNS)) statistics of one evaluated generation, per run."""
    f = np.asarray(out.fitness, np.float64)
    fin = np.where(np.isfinite(f), f, np.nan)
    with np.errstate(all="ignore"):
        rows = np.stack([
            np.full(f.shape[0], gen, np.float64),
            np.nanmax(fin, axis=1), np.nanmean(fin, axis=1), np.nanmedian(fin, axis=1), np.nanmin(fin, axis=1),
            np.asarray(out.fell).sum(1), np.asarray(out.nonfinite).sum(1), np.asarray(out.steps).mean(1),
        ], axis=1)
    return rows


# GAState fields under their file names (format 1 named the leg genotype "body").
_ON_DISK = {"legs": "body", "winner_legs": "winner_body"}


def _state_arrays(state: ga.GAState) -> dict[str, np.ndarray]:
    return {f"state.{_ON_DISK.get(k, k)}": np.asarray(v) for k, v in vars(state).items()}


def save_checkpoint(path: Path, cfg: ExperimentConfig, state: ga.GAState, curves: np.ndarray,
                    elapsed: float, elites: rollout.Outcome | None = None) -> None:
    """``elites``: the outcomes of the current elites (kept so they need not be simulated again)."""
    buf = io.BytesIO()
    extra = {} if elites is None else {f"elites.{k}": np.asarray(v) for k, v in vars(elites).items()}
    np.savez(buf, format=np.array(CHECKPOINT_FORMAT), config=np.array(json.dumps(cfg.to_dict())),
             curves=curves, elapsed=np.array(elapsed), **_state_arrays(state), **extra)
    atomic_write(path, buf.getvalue())


def load_elites(path: Path) -> rollout.Outcome | None:
    """The elites' outcomes stored with a checkpoint, if any."""
    with np.load(path, allow_pickle=False) as z:
        if "elites.fitness" not in z.files:
            return None
        # Checkpoints written before the foot-step count existed lack it (zeros: unknown).
        zero = np.zeros_like(np.array(z["elites.steps"]))
        return rollout.Outcome(**{k: np.array(z[f"elites.{k}"]) if f"elites.{k}" in z.files else zero
                                  for k in rollout.Outcome.__dataclass_fields__})


def load_checkpoint(path: Path, cfg: ExperimentConfig | None = None) -> tuple[ExperimentConfig, ga.GAState, np.ndarray, float]:
    """Read and check a checkpoint; with ``cfg``, it must belong to that config."""
    try:
        with np.load(path, allow_pickle=False) as z:
            fmt = str(z["format"])
            if fmt != CHECKPOINT_FORMAT:
                raise CheckpointError(f"{path}: format {fmt!r}, expected {CHECKPOINT_FORMAT!r}")
            saved = from_dict(json.loads(str(z["config"])))
            fields = ga.GAState.__dataclass_fields__
            state = ga.GAState(**{k: jnp.asarray(z[f"state.{_ON_DISK.get(k, k)}"]) for k in fields})
            curves, elapsed = np.array(z["curves"]), float(z["elapsed"])
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, EOFError, ConfigError) as e:
        raise CheckpointError(f"{path}: not a readable mjx_biped checkpoint ({e})") from e
    if cfg is not None and saved.to_dict() != cfg.to_dict():
        diff = [k for k, v in flatten(cfg.to_dict()).items() if flatten(saved.to_dict()).get(k) != v]
        raise CheckpointError(f"{path}: belongs to another config (differs in {', '.join(diff)})")
    r, p = saved.runs, saved.ga.population
    if state.genomes.shape != (r, p, genotype.layout_of(saved).genome_size) or curves.ndim != 3 or curves.shape[1] != r:
        raise CheckpointError(f"{path}: array shapes do not match runs={r}, population={p}")
    return saved, state, curves, elapsed


def write_curves(out_dir: Path, curves: np.ndarray) -> None:
    for r in range(curves.shape[1]):
        run_dir = runs.run_dir(out_dir, r)
        run_dir.mkdir(parents=True, exist_ok=True)
        s = io.StringIO()
        w = csv.writer(s, lineterminator="\n")
        w.writerow(CURVE_COLUMNS)
        for row in curves[:, r]:
            w.writerow([int(row[0])] + [f"{x:.6g}" for x in row[1:5]] + [int(row[5]), int(row[6]), f"{row[7]:.1f}"])
        atomic_write(run_dir / runs.CURVE, s.getvalue().encode())


def write_results(out_dir: Path, cfg: ExperimentConfig, state: ga.GAState, curves: np.ndarray,
                   meta: dict[str, Any], final: bool) -> None:
    write_curves(out_dir, curves)
    rows = []
    for r in range(cfg.runs):
        run_dir = runs.run_dir(out_dir, r)
        winner = {
            "run": r,
            "fitness": float(state.winner_fitness[r]),
            "generation": int(state.winner_generation[r]),
            "genome": np.asarray(state.winner_genome[r]).tolist(),
            "body": np.asarray(state.winner_legs[r]).tolist(),  # the leg genotype
        }
        if final:
            write_json(run_dir / runs.WINNER, winner)
            buf = io.BytesIO()
            np.savez(buf, genomes=np.asarray(state.genomes[r]), body=np.asarray(state.legs[r]),
                     fitness=np.asarray(state.fitness[r]))
            atomic_write(run_dir / runs.POPULATION, buf.getvalue())
        write_json(run_dir / runs.CONFIG, {"config": cfg.to_dict(), "run": r, **meta})
        rows.append({"run": r, "winner_fitness": winner["fitness"] if final else None,
                     "winner_generation": winner["generation"] if final else None,
                     **({"winner_leg_multiplier": winner["body"][genotype.LEG_MULTIPLIER] if final else None} if cfg.body.leg_gene else {}),
                     "best_fitness": float(np.nanmax(curves[:, r, 1])),
                     "generations": int(curves[-1, r, 0])})
    write_json(out_dir / runs.SUMMARY, {
        "condition": cfg.condition, "preset": cfg.ga.preset, "seed": cfg.seed, "morphology": cfg.body.morphology,
        "lateral": cfg.body.lateral, "terrain": cfg.sim.terrain, "inputs": cfg.controller.inputs,
        "population": cfg.ga.population, "lifetime": cfg.sim.lifetime, "complete": final,
        "generations_target": cfg.ga.generations, "runs": rows, **meta,
    })
