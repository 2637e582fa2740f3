"""The on-disk format of an experiment: every file the GA loop writes, written atomically.

Layout of an experiment directory::

    DIR/summary.json            condition, preset, seed, per run: run, winner_fitness, generations
    DIR/config.json             the resolved config (every field)
    DIR/checkpoint.npz          GA state + curves (+ the elites' outcomes, a sha256), the resume point
    DIR/checkpoint.prev.npz     the checkpoint before it (--resume falls back to it if the last is damaged)
    DIR/checkpoint.damaged.npz  a damaged last checkpoint, set aside by the resume that fell back
    DIR/.lock                   flock of the process writing to DIR (its pid)
    DIR/run_000/config.json     resolved config, versions and device of this run
    DIR/run_000/curve.csv       one row per evaluated generation from 0 (:data:`CURVE_COLUMNS`)
    DIR/run_000/population.npz  final population (genomes, body genes, fitness)
    DIR/run_000/winner.json     the winner's genotypes and fitness

The reading side, free of JAX, is :mod:`mjx_biped.runs`; file names live there.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import config, ga, genotype, rollout, runs, strategies
from .config import ConfigError, ExperimentConfig, from_dict
from .runs import CURVE_COLUMNS, CheckpointError, DamagedCheckpoint  # noqa: F401 (raised here, defined with the reader)

# Format 1 gained a "checksum" member (sha256 of the other members); checkpoints without one still load.
CHECKPOINT_FORMAT = "mjx_biped.checkpoint/1"
_ZIP_MAGIC = b"PK\x03\x04"


def make_dir(path: Path) -> None:
    """``mkdir -p``, on process 0 only: in a multi-host run the other processes write nothing."""
    if jax.process_index() == 0:
        path.mkdir(parents=True, exist_ok=True)


def atomic_write(path: Path, data: bytes, keep: Path | None = None) -> None:
    """Write ``path`` whole or not at all; ``keep``: first move the file it replaces there.

    A crash between the two moves leaves ``keep`` alone (the reader falls back to it).
    Raises :class:`~mjx_biped.runs.StorageError` where the file system refuses (no space left, a
    file-size limit): the last complete file stays (``path``, or ``keep`` after a failed second move).
    """
    if jax.process_index() != 0:  # multi-host: every process computes the same; one writes
        return
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if keep is not None and path.exists():
            os.replace(path, keep)
        os.replace(tmp, path)
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise runs.StorageError(f"{path}: cannot be written ({e.strerror or e})") from e


@contextlib.contextmanager
def lock(out_dir: Path):
    """Hold ``out_dir``'s lock file for the block: one process writes to an experiment directory.

    Two at once would overwrite each other's files (and race on their temporary files); the second
    is refused naming the first one's pid. The lock ends with the process, however it ends.
    """
    if jax.process_index() != 0:
        yield
        return
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / runs.LOCK, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            pid = f.read().strip() or "unknown"
            raise runs.RunsError(f"--out {out_dir}: another mjx-biped process is writing to it (pid {pid})") from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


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
    record = {f"state.{_ON_DISK.get(k, k)}": np.asarray(getattr(state, k)) for k in ga.GAState.__dataclass_fields__}
    return {**record, **strategies.state_arrays(state)}  # an evosax strategy's own state too


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    """sha256 of the members (names, dtypes, shapes, bytes): a damaged checkpoint that still unzips."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_checkpoint(out_dir: Path, cfg: ExperimentConfig, state: ga.GAState, curves: np.ndarray,
                    elapsed: float, elites: rollout.Outcome | None = None) -> None:
    """Write ``out_dir``'s checkpoint, the last one kept as the previous one (runs.CHECKPOINT_PREV).

    ``elites``: the outcomes of the current elites (kept so they need not be simulated again).
    """
    extra = {} if elites is None else {f"elites.{k}": np.asarray(v) for k, v in vars(elites).items()}
    arrays = {"format": np.array(CHECKPOINT_FORMAT), "config": np.array(json.dumps(cfg.to_dict())),
              "curves": np.asarray(curves), "elapsed": np.array(elapsed), **_state_arrays(state), **extra}
    buf = io.BytesIO()
    np.savez(buf, checksum=np.array(_checksum(arrays)), **arrays)
    atomic_write(out_dir / runs.CHECKPOINT, buf.getvalue(), keep=out_dir / runs.CHECKPOINT_PREV)


def _damage(e: BaseException) -> str:
    """What is wrong with a damaged archive, in words (never numpy's hint to unpickle a file)."""
    text = str(e)
    if "pickle" in text:
        return "an array header is damaged"
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def read_checkpoint(path: Path) -> dict[str, np.ndarray]:
    """Every member of a checkpoint, read and checked whole; raises :class:`DamagedCheckpoint`."""
    try:
        with open(path, "rb") as f:
            magic = f.read(len(_ZIP_MAGIC))
    except OSError as e:
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint ({_damage(e)})") from e
    if magic != _ZIP_MAGIC:
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
    except Exception as e:  # a damaged archive raises what its damage provokes: BadZipFile, zlib.error, ...
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint ({_damage(e)})") from e
    if "format" not in arrays:
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint (no format member)")
    fmt = str(arrays["format"])
    if fmt != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: format {fmt!r}, expected {CHECKPOINT_FORMAT!r}")
    stored = arrays.pop("checksum", None)
    if stored is not None and str(stored) != _checksum(arrays):
        raise DamagedCheckpoint(f"{path}: damaged (its sha256 checksum does not match its contents)")
    return arrays


def _expected_shapes(cfg: ExperimentConfig) -> dict[str, tuple[int, ...]]:
    r, p, g = cfg.runs, cfg.ga.population, genotype.layout_of(cfg).genome_size
    shapes = {"genomes": (r, p, g), "legs": (r, p, 2), "fitness": (r, p), "generation": (),
              "winner_genome": (r, g), "winner_legs": (r, 2), "winner_fitness": (r,), "winner_generation": (r,)}
    return {**{f"state.{_ON_DISK.get(k, k)}": v for k, v in shapes.items()}, **strategies.state_shapes(cfg)}


def load_elites(path: Path) -> rollout.Outcome | None:
    """The elites' outcomes stored with a checkpoint, if any."""
    z = read_checkpoint(path)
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
    z = read_checkpoint(path)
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
        if not bad and curves.shape != (gen + 1, saved.runs, len(CURVE_COLUMNS)):
            bad.append(f"curves {curves.shape} (expected {(gen + 1, saved.runs, len(CURVE_COLUMNS))})")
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
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint ({_damage(e)})") from e
    if cfg is not None:
        diff = config.differences(saved, cfg, ignore=config.RESUME_SETTABLE)
        if diff:
            raise CheckpointError(f"{path}: belongs to another config (differs in {', '.join(diff)})")
    return saved, state, curves, elapsed


def resume_point(out_dir: Path, cfg: ExperimentConfig, log) -> tuple[Path, tuple, rollout.Outcome | None]:
    """The newest good checkpoint of ``out_dir`` for ``cfg``: the last one, else the one before it.

    Returns (its path, :func:`load_checkpoint`'s tuple, the elites' outcomes). A damaged last checkpoint
    is named in ``log`` with the one resumed from, and set aside (runs.CHECKPOINT_DAMAGED: the next
    checkpoint then keeps the good one as the previous); with no good one left, raises :class:`CheckpointError`
    naming each file and what is wrong with it. A checkpoint of another config is refused, not skipped.
    """
    problems = []
    for name in runs.CHECKPOINTS:
        path = out_dir / name
        if not path.is_file():
            problems.append(f"{path}: missing")
            continue
        try:
            loaded = load_checkpoint(path, cfg)
        except DamagedCheckpoint as e:
            problems.append(str(e))
            continue
        if problems:
            log(f"resume: {'; '.join(problems)}; resuming from {path} at generation {int(loaded[1].generation)}")
            last = out_dir / runs.CHECKPOINT
            if last.exists() and jax.process_index() == 0:
                # Set aside, so that the next checkpoint's rotation keeps this good one as the previous.
                os.replace(last, out_dir / runs.CHECKPOINT_DAMAGED)
                log(f"resume: {last} moved to {out_dir / runs.CHECKPOINT_DAMAGED}")
        return path, loaded, load_elites(path)
    raise DamagedCheckpoint(f"--resume: no usable checkpoint in {out_dir} ({'; '.join(problems)})")


def write_curves(out_dir: Path, curves: np.ndarray) -> None:
    for r in range(curves.shape[1]):
        run_dir = runs.run_dir(out_dir, r)
        make_dir(run_dir)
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
                     **({"winner_leg_multiplier": winner["body"][genotype.LEG_MULTIPLIER] if final else None}
                        if cfg.body.leg_gene else {}),
                     "best_fitness": float(np.nanmax(curves[:, r, 1])),
                     "generations": int(curves[-1, r, 0])})
    write_json(out_dir / runs.SUMMARY, {
        "condition": cfg.condition, "preset": cfg.ga.preset, "seed": cfg.seed, "morphology": cfg.body.morphology,
        "lateral": cfg.body.lateral, "terrain": cfg.sim.terrain, "inputs": cfg.controller.inputs,
        "population": cfg.ga.population, "lifetime": cfg.sim.lifetime, "complete": final,
        "generations_target": cfg.ga.generations, "runs": rows, **meta,
    })
