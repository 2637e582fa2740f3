"""What the GA loop saves and restores: checkpoints of its state, and the results of its runs.

A checkpoint (``DIR/checkpoint.npz``, :data:`~mjx_biped.storage.store.CHECKPOINT_FORMAT`) holds the config, the
curves so far, the optimiser's state (the paper GA's :class:`~mjx_biped.evolution.ga.GAState`, an evosax
strategy's own state beside it) and the elites' outcomes; :mod:`mjx_biped.storage.store` writes and checks the
archive, this module says what is in it. The results are each run's winner, final population and
config, and the experiment's summary (the file layout: :mod:`mjx_biped.storage.store`).
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .. import config, genotype
from ..config import ConfigError, ExperimentConfig, from_dict
from ..physics import rollout
from ..storage import runs, store
from ..storage.runs import CURVE_COLUMNS, CheckpointError, DamagedCheckpoint
from . import ga, strategies


# GAState fields under their file names (format 1 named the leg genotype "body").
_ON_DISK = {"legs": "body", "winner_legs": "winner_body"}


def _state_arrays(state: ga.GAState) -> dict[str, np.ndarray]:
    record = {f"state.{_ON_DISK.get(k, k)}": np.asarray(getattr(state, k)) for k in ga.GAState.__dataclass_fields__}
    return {**record, **strategies.state_arrays(state)}  # an evosax strategy's own state too


def save_checkpoint(out_dir: Path, cfg: ExperimentConfig, state: ga.GAState, curves: np.ndarray,
                    elapsed: float, elites: rollout.Outcome | None = None) -> None:
    """Write ``out_dir``'s checkpoint, the last one kept as the previous one (runs.CHECKPOINT_PREV).

    ``elites``: the outcomes of the current elites (kept so they need not be simulated again).
    """
    extra = {} if elites is None else {f"elites.{k}": np.asarray(v) for k, v in vars(elites).items()}
    arrays = {"config": np.array(json.dumps(cfg.to_dict())), "curves": np.asarray(curves),
              "elapsed": np.array(elapsed), **_state_arrays(state), **extra}
    store.write_checkpoint(out_dir / runs.CHECKPOINT, arrays, keep=out_dir / runs.CHECKPOINT_PREV)


def _expected_shapes(cfg: ExperimentConfig) -> dict[str, tuple[int, ...]]:
    r, p, g = cfg.runs, cfg.ga.population, genotype.layout_of(cfg).genome_size
    b = genotype.body_layout_of(cfg).size
    shapes = {"genomes": (r, p, g), "legs": (r, p, b), "fitness": (r, p), "generation": (),
              "winner_genome": (r, g), "winner_legs": (r, b), "winner_fitness": (r,), "winner_generation": (r,)}
    return {**{f"state.{_ON_DISK.get(k, k)}": v for k, v in shapes.items()}, **strategies.state_shapes(cfg)}


def load_elites(path: Path) -> rollout.Outcome | None:
    """The elites' outcomes stored with a checkpoint, if any."""
    z = store.read_checkpoint(path)
    if "elites.fitness" not in z:
        return None
    # Checkpoints written before the foot-step count existed lack it (zeros: unknown).
    zero = np.zeros_like(z["elites.steps"])
    return rollout.Outcome(**{k: z.get(f"elites.{k}", zero) for k in rollout.Outcome.__dataclass_fields__})


def load_checkpoint(path: Path, cfg: ExperimentConfig | None = None) -> tuple[ExperimentConfig, ga.GAState, np.ndarray, float]:
    """Read and check a checkpoint; with ``cfg``, it must belong to that config.

    "Belongs": equal but for the fields a resume may change (config.RESUME_SETTABLE; the caller moves
    the run's end, ga.retarget). Raises :class:`DamagedCheckpoint` for a file that is damaged, whatever
    the damage, and :class:`CheckpointError` for one of another config or program.
    """
    z = store.read_checkpoint(path)
    try:
        saved = from_dict(json.loads(str(z["config"])))
        shapes = _expected_shapes(saved)
        missing = [k for k in ("curves", "elapsed", *shapes) if k not in z]
        if missing:
            raise DamagedCheckpoint(f"{path}: damaged (lacks {', '.join(missing)})")
        bad = [f"{k} {z[k].shape} (expected {v})" for k, v in shapes.items() if z[k].shape != v]
        curves, elapsed = z["curves"], float(z["elapsed"])
        gen = int(z["state.generation"]) if not bad else -2
        if not bad and not -1 <= gen <= saved.ga.generations:
            bad.append(f"generation {gen} (expected -1 to {saved.ga.generations})")
        width = len(CURVE_COLUMNS) + len(runs.body_columns(saved.morph.names))
        if not bad and curves.shape != (gen + 1, saved.runs, width):
            bad.append(f"curves {curves.shape} (expected {(gen + 1, saved.runs, width)})")
        n_elites = (saved.runs, strategies.kept_elites(saved.ga))
        bad += [f"{k} {z[k].shape} (expected {n_elites} first)" for k in z
                if k.startswith("elites.") and z[k].shape[:2] != n_elites]
        if bad:
            raise DamagedCheckpoint(f"{path}: damaged or foreign: array shapes do not match its config "
                                    f"(runs={saved.runs}, population={saved.ga.population}): {'; '.join(bad)}")
        fields = ga.GAState.__dataclass_fields__
        state = ga.GAState(**{k: jnp.asarray(z[f"state.{_ON_DISK.get(k, k)}"]) for k in fields})
        state = strategies.restore(saved, state, z)
    except CheckpointError:
        raise
    except (ValueError, KeyError, TypeError, ConfigError) as e:
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint ({store.damage(e)})") from e
    if cfg is not None:
        diff = config.differences(saved, cfg, ignore=config.RESUME_SETTABLE)
        if diff:
            raise CheckpointError(f"{path}: belongs to another config (differs in {', '.join(diff)})")
    return saved, state, curves, elapsed


def resume_point(out_dir: Path, cfg: ExperimentConfig, log) -> tuple[Path, tuple, rollout.Outcome | None]:
    """The newest good checkpoint of ``out_dir`` for ``cfg``: the last one, else the one before it.

    Returns (its path, :func:`load_checkpoint`'s tuple, the elites' outcomes). A last checkpoint that is damaged,
    or was written by another experiment (its config differs from ``cfg``: copied in from elsewhere), is named
    in ``log`` with the one resumed from, and set aside (runs.CHECKPOINT_DAMAGED, runs.CHECKPOINT_FOREIGN: the
    next checkpoint then keeps the good one as the previous). With no good one left, raises naming the file to
    blame (:func:`_no_match`): :class:`CheckpointError` for damaged or foreign checkpoints, ``ConfigError`` for a
    config.json changed since its checkpoints were written.
    """
    notes, foreign = [], []  # what is wrong with each file passed over; the readable ones of another config
    for name in runs.CHECKPOINTS:
        path = out_dir / name
        if not path.is_file():
            notes.append(f"{path}: missing")
            continue
        try:
            loaded = load_checkpoint(path)
        except DamagedCheckpoint as e:
            notes.append(str(e))
            continue
        if config.differences(loaded[0], cfg, ignore=config.RESUME_SETTABLE):
            foreign.append((path, loaded[0]))
            notes.append(f"{path}: written by another experiment (its config differs from {out_dir / runs.CONFIG}'s: "
                         f"{_fields(loaded[0], path.name, cfg, runs.CONFIG)})")
            continue
        if notes:
            log(f"resume: {'; '.join(notes)}; resuming from {path} at generation {int(loaded[1].generation)}")
            last = out_dir / runs.CHECKPOINT
            if last.exists() and jax.process_index() == 0:
                # Set aside, so that the next checkpoint's rotation keeps this good one as the previous.
                aside = out_dir / (runs.CHECKPOINT_FOREIGN if any(p == last for p, _ in foreign) else runs.CHECKPOINT_DAMAGED)
                os.replace(last, aside)
                log(f"resume: {last} moved to {aside}")
        return path, loaded, load_elites(path)
    if foreign:
        raise _no_match(out_dir, cfg, foreign, notes)
    raise DamagedCheckpoint(f"--resume: no usable checkpoint in {out_dir} ({'; '.join(notes)})")


def _fields(a: ExperimentConfig, a_name: str, b: ExperimentConfig, b_name: str) -> str:
    """``field ga.mutation_scale (config.json: 0.1, checkpoint.npz: 0.05)``: the fields a resume may not change
    in which two configs differ, with both values."""
    fa, fb = config.flatten(a.to_dict()), config.flatten(b.to_dict())
    keys = [k for k in sorted(set(fa) | set(fb)) if k not in config.RESUME_SETTABLE and fa.get(k) != fb.get(k)]
    return ("field " if len(keys) == 1 else "fields ") + ", ".join(
        f"{k} ({a_name}: {fa.get(k)!r}, {b_name}: {fb.get(k)!r})" for k in keys)


def _no_match(out_dir: Path, cfg: ExperimentConfig, foreign: list, notes: list[str]) -> ValueError:
    """The error for a directory none of whose readable checkpoints belongs to ``cfg``, blaming the file that
    changed. ``cfg`` not the directory's own config.json (a caller's other config): the checkpoint belongs to
    another config. Else the runs' own records (run_NNN/config.json) arbitrate: where they agree with the
    checkpoint, config.json was edited; where they agree with config.json, the checkpoint came from elsewhere."""
    path, saved = foreign[0]
    cfg_path = out_dir / runs.CONFIG
    same = lambda a, b: not config.differences(a, b, ignore=config.RESUME_SETTABLE)
    try:
        own = same(runs.read_config(out_dir), cfg)
    except runs.RunsError:
        own = False
    if not own:
        diff = config.differences(saved, cfg, ignore=config.RESUME_SETTABLE)
        return CheckpointError(f"{path}: belongs to another config (differs in {', '.join(diff)})")
    recorded = runs.recorded_configs(out_dir)
    with_ckpt = [p for p, c in recorded if same(c, saved)]
    with_cfg = [p for p, c in recorded if same(c, cfg)]
    if with_ckpt and not with_cfg:
        fields = _fields(cfg, runs.CONFIG, saved, path.name)
        return ConfigError(
            f"{cfg_path} differs from the config the checkpoint was written with: {fields} (the runs recorded the "
            f"checkpoint's: {with_ckpt[0].relative_to(out_dir)}); put the checkpoint's "
            f"{'value' if fields.startswith('field ') else 'values'} back (a resume may change only "
            f"{', '.join(config.RESUME_SETTABLE)}: mjx-biped resume {out_dir} --set KEY=VALUE), or evolve the "
            "changed config into a new directory")
    if with_cfg and not with_ckpt:
        mine = notes[[n.startswith(f"{path}: ") for n in notes].index(True)]
        others = "; ".join(n for n in notes if n is not mine)
        return CheckpointError(
            f"{mine}, and no checkpoint of this experiment is left in {out_dir} to resume from ({others}); copy this "
            f"experiment's own checkpoint back, or evolve it again into a new directory: mjx-biped evolve {cfg_path} "
            "--out NEW_DIR")
    return CheckpointError(
        f"{cfg_path} and {path} disagree in {_fields(cfg, runs.CONFIG, saved, path.name)}, and no run record "
        f"says which is this experiment's: restore {runs.CONFIG} if it was edited, or the experiment's own "
        f"checkpoint if {path.name} was copied from another one")


def write_results(out_dir: Path, cfg: ExperimentConfig, state: ga.GAState, curves: np.ndarray,
                   meta: dict[str, Any], final: bool) -> None:
    store.write_curves(out_dir, curves, cfg.morph.names)
    body_layout = genotype.body_layout_of(cfg)
    rows = []
    for r in range(cfg.runs):
        run_dir = runs.run_dir(out_dir, r)
        winner = {
            "run": r,
            "fitness": float(state.winner_fitness[r]),
            "generation": int(state.winner_generation[r]),
            "genome": np.asarray(state.winner_genome[r]).tolist(),
            "body": np.asarray(state.winner_legs[r]).tolist(),  # the body genotype (genotype.BodyLayout)
        }
        if cfg.morph.genes:  # the [morph] genes by name, and the body they make (physics.body_genes)
            from ..physics import body_genes

            winner["body_genes"] = body_layout.named(np.asarray(state.winner_legs[r]))
            winner["body_dimensions"] = body_genes.dimensions(cfg, winner["body_genes"])
        if final:
            store.write_json(run_dir / runs.WINNER, winner)
            buf = io.BytesIO()
            np.savez(buf, genomes=np.asarray(state.genomes[r]), body=np.asarray(state.legs[r]),
                     fitness=np.asarray(state.fitness[r]))
            store.atomic_write(run_dir / runs.POPULATION, buf.getvalue())
        store.write_json(run_dir / runs.CONFIG, {"config": cfg.to_dict(), "run": r, **meta})
        rows.append({"run": r, "winner_fitness": winner["fitness"] if final else None,
                     "winner_generation": winner["generation"] if final else None,
                     **({"winner_leg_multiplier": winner["body"][genotype.LEG_MULTIPLIER] if final else None}
                        if cfg.body.leg_gene else {}),
                     "best_fitness": float(np.nanmax(curves[:, r, 1])),
                     "generations": int(curves[-1, r, 0])})
    store.write_json(out_dir / runs.SUMMARY, {
        "condition": cfg.condition, "preset": cfg.ga.preset, "seed": cfg.seed, "morphology": cfg.body.morphology,
        "lateral": cfg.body.lateral, "terrain": cfg.sim.terrain, "inputs": cfg.controller.inputs,
        "population": cfg.ga.population, "lifetime": cfg.sim.lifetime, "complete": final,
        "generations_target": cfg.ga.generations, "runs": rows, **meta,
    })
