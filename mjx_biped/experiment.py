"""Run one condition: R independent GA runs evolved together, checkpointed, resumable.

Layout of an experiment directory::

    DIR/summary.json            condition, preset, seed, per run: run, winner_fitness, generations
    DIR/config.json             the resolved config (every field)
    DIR/checkpoint.npz          GA state + curves, written atomically every few generations
    DIR/run_000/config.json     resolved config, versions and device of this run
    DIR/run_000/curve.csv       one row per evaluated generation from 0
    DIR/run_000/population.npz  final population (genomes, body genes, fitness)
    DIR/run_000/winner.json     the winner's genotypes and fitness
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from . import ga, model, rollout, runtime
from .config import ConfigError, ExperimentConfig, from_dict

CHECKPOINT_FORMAT = "mjx_biped.checkpoint/1"
CURVE_COLUMNS = ("generation", "best", "mean", "median", "worst", "fell", "nonfinite", "mean_steps")


class CheckpointError(ValueError):
    """A checkpoint is corrupt, foreign, or belongs to another config."""


@dataclass(frozen=True)
class Evaluator:
    """Everything needed to score genotypes of one body topology."""

    mx: mjx.Model
    data0: mjx.Data
    fn: Callable

    def __call__(self, genomes: jax.Array, body: jax.Array) -> rollout.Outcome:
        # Commit the batch to the device so every generation hits the same compiled program.
        flat = jax.device_put(genomes.reshape((-1, genomes.shape[-1])), jax.devices()[0])
        out = self.fn(self.mx, self.data0, rollout.genome_weights(flat))
        return jax.tree.map(lambda x: x.reshape(genomes.shape[:2]), out)


def make_evaluator(cfg: ExperimentConfig) -> Evaluator:
    m, idx = model.build(cfg)
    mx = mjx.put_model(m)
    return Evaluator(mx=mx, data0=mjx.make_data(mx), fn=rollout.make_evaluate(cfg, idx))


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_json(path: Path, obj: Any) -> None:
    _atomic_write(path, (json.dumps(obj, indent=2, allow_nan=True) + "\n").encode())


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


def _state_arrays(state: ga.GAState) -> dict[str, np.ndarray]:
    return {f"state.{k}": np.asarray(v) for k, v in vars(state).items()}


def save_checkpoint(path: Path, cfg: ExperimentConfig, state: ga.GAState, curves: np.ndarray,
                    elapsed: float) -> None:
    buf = io.BytesIO()
    np.savez(buf, format=np.array(CHECKPOINT_FORMAT), config=np.array(json.dumps(cfg.to_dict())),
             curves=curves, elapsed=np.array(elapsed), **_state_arrays(state))
    _atomic_write(path, buf.getvalue())


def load_checkpoint(path: Path, cfg: ExperimentConfig | None = None) -> tuple[ExperimentConfig, ga.GAState, np.ndarray, float]:
    """Read and check a checkpoint; with ``cfg``, it must belong to that config."""
    try:
        with np.load(path, allow_pickle=False) as z:
            fmt = str(z["format"])
            if fmt != CHECKPOINT_FORMAT:
                raise CheckpointError(f"{path}: format {fmt!r}, expected {CHECKPOINT_FORMAT!r}")
            saved = from_dict(json.loads(str(z["config"])))
            fields = ga.GAState.__dataclass_fields__
            state = ga.GAState(**{k: jnp.asarray(z[f"state.{k}"]) for k in fields})
            curves, elapsed = np.array(z["curves"]), float(z["elapsed"])
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, EOFError, ConfigError) as e:
        raise CheckpointError(f"{path}: not a readable mjx_biped checkpoint ({e})") from e
    if cfg is not None and saved.to_dict() != cfg.to_dict():
        diff = [k for k, v in _flat(cfg.to_dict()).items() if _flat(saved.to_dict()).get(k) != v]
        raise CheckpointError(f"{path}: belongs to another config (differs in {', '.join(diff)})")
    r, p = saved.runs, saved.ga.population
    if state.genomes.shape != (r, p, ga.G) or curves.ndim != 3 or curves.shape[1] != r:
        raise CheckpointError(f"{path}: array shapes do not match runs={r}, population={p}")
    return saved, state, curves, elapsed


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def _write_curves(out_dir: Path, curves: np.ndarray) -> None:
    for r in range(curves.shape[1]):
        run_dir = out_dir / f"run_{r:03d}"
        run_dir.mkdir(parents=True, exist_ok=True)
        s = io.StringIO()
        w = csv.writer(s, lineterminator="\n")
        w.writerow(CURVE_COLUMNS)
        for row in curves[:, r]:
            w.writerow([int(row[0])] + [f"{x:.6g}" for x in row[1:5]] + [int(row[5]), int(row[6]), f"{row[7]:.1f}"])
        _atomic_write(run_dir / "curve.csv", s.getvalue().encode())


def _write_results(out_dir: Path, cfg: ExperimentConfig, state: ga.GAState, curves: np.ndarray,
                   meta: dict[str, Any], final: bool) -> None:
    _write_curves(out_dir, curves)
    runs = []
    for r in range(cfg.runs):
        run_dir = out_dir / f"run_{r:03d}"
        winner = {
            "run": r,
            "fitness": float(state.winner_fitness[r]),
            "generation": int(state.winner_generation[r]),
            "genome": np.asarray(state.winner_genome[r]).tolist(),
            "body": np.asarray(state.winner_body[r]).tolist(),
        }
        if final:
            _write_json(run_dir / "winner.json", winner)
            buf = io.BytesIO()
            np.savez(buf, genomes=np.asarray(state.genomes[r]), body=np.asarray(state.body[r]),
                     fitness=np.asarray(state.fitness[r]))
            _atomic_write(run_dir / "population.npz", buf.getvalue())
        _write_json(run_dir / "config.json", {"config": cfg.to_dict(), "run": r, **meta})
        runs.append({"run": r, "winner_fitness": winner["fitness"] if final else None,
                     "winner_generation": winner["generation"] if final else None,
                     "best_fitness": float(np.nanmax(curves[:, r, 1])),
                     "generations": int(curves[-1, r, 0])})
    _write_json(out_dir / "summary.json", {
        "condition": cfg.condition, "preset": cfg.ga.preset, "seed": cfg.seed, "morphology": cfg.body.morphology,
        "population": cfg.ga.population, "lifetime": cfg.sim.lifetime, "complete": final,
        "generations_target": cfg.ga.generations, "runs": runs, **meta,
    })


def _fmt_eta(s: float) -> str:
    s = int(max(0, s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def evolve(cfg: ExperimentConfig, out_dir: str | os.PathLike, resume: bool = False,
           log: Callable[[str], None] | None = None, stop_after: int | None = None) -> ga.GAState:
    """Evolve ``cfg.runs`` runs of one condition into ``out_dir``.

    ``resume`` continues from ``out_dir/checkpoint.npz``. ``stop_after`` stops (with a
    checkpoint) after that generation index, as a kill would; used to test resumption.
    """
    log = log or (lambda s: print(s, flush=True))
    out = Path(out_dir)
    ckpt = out / "checkpoint.npz"
    if resume:
        if not ckpt.is_file():
            raise CheckpointError(f"--resume: no checkpoint at {ckpt}")
        _, state, curves, elapsed = load_checkpoint(ckpt, cfg)
        curves = list(curves)
    else:
        if (out / "summary.json").exists() or ckpt.exists():
            raise FileExistsError(f"--out {out}: already holds an experiment; use --resume or another directory")
        state, curves, elapsed = None, [], 0.0
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "config.json", cfg.to_dict())
    meta = {"versions": runtime.versions()}

    t0 = time.perf_counter()
    ev = make_evaluator(cfg)
    key = jax.random.PRNGKey(cfg.seed)
    k_init, k_ask = jax.random.split(key)
    log(f"[{cfg.condition}] {cfg.runs} run(s) x {cfg.ga.population} walkers, {cfg.ga.generations} generations, "
        f"{cfg.sim.lifetime:g} s lifetime, preset {cfg.ga.preset}, on {meta['versions']['device']}")
    if state is None:
        state = ga.init(k_init, cfg.ga, cfg.runs)
    state = jax.device_put(state, jax.devices()[0])
    gen = int(state.generation) + 1
    t_setup = time.perf_counter() - t0
    gen_times: list[float] = []
    while gen <= cfg.ga.generations:
        tg = time.perf_counter()
        if gen == 0:
            genomes, body = state.genomes, state.body
        else:
            genomes, body = ga.ask(jax.random.fold_in(k_ask, gen), state, cfg.ga)
        outc = ev(genomes, body)
        state = ga.tell(state, genomes, body, outc.fitness, cfg.ga)
        rows = curve_rows(gen, outc)
        curves.append(rows)
        dt = time.perf_counter() - tg
        gen_times.append(dt)
        elapsed += dt
        recent = gen_times[1:][-5:] or gen_times
        eta = np.mean(recent) * (cfg.ga.generations - gen)
        nf = int(rows[:, 6].sum())
        log(f"gen {gen:4d}/{cfg.ga.generations}  best {np.nanmax(rows[:, 1]):8.3f}  mean {np.nanmean(rows[:, 2]):8.3f}"
            f"  fell {int(rows[:, 5].sum()):4d}/{cfg.runs * cfg.ga.population}"
            + (f"  non-finite {nf}" if nf else "")
            + f"  {dt:7.2f} s/gen  ETA {_fmt_eta(eta)}")
        done = gen == cfg.ga.generations
        stopping = stop_after is not None and gen >= stop_after
        if done or stopping or gen % cfg.checkpoint_every == 0:
            save_checkpoint(ckpt, cfg, state, np.stack(curves), elapsed)
            if not done:
                _write_results(out, cfg, state, np.stack(curves), meta, final=False)
        if stopping and not done:
            log(f"stopped after generation {gen}; continue with --resume")
            return state
        gen += 1
    log(f"done: winners {', '.join(f'{float(f):.3f}' for f in np.asarray(state.winner_fitness))}"
        f"  (setup {t_setup:.1f} s, evolution {elapsed:.1f} s) -> {out}")
    _write_results(out, cfg, state, np.stack(curves), meta, final=True)
    return state
