"""The on-disk format of an experiment: every file the GA loop writes, written atomically.

Layout of an experiment directory::

    DIR/summary.json            condition, preset, seed, per run: run, winner_fitness, generations
    DIR/config.json             the resolved config (every field)
    DIR/checkpoint.npz          GA state + curves (+ the elites' outcomes, a sha256), the resume point
    DIR/checkpoint.prev.npz     the checkpoint before it (--resume falls back to it if the last is damaged
                                or another experiment's)
    DIR/checkpoint.damaged.npz  a damaged last checkpoint, set aside by the resume that fell back
    DIR/checkpoint.foreign.npz  a last checkpoint of another experiment (copied in), set aside so too
    DIR/.lock                   flock of the process writing to DIR (its pid)
    DIR/run_000/config.json     resolved config, versions and device of this run
    DIR/run_000/curve.csv       one row per evaluated generation from 0 (:data:`CURVE_COLUMNS`)
    DIR/run_000/population.npz  final population (genomes, body genes, fitness)
    DIR/run_000/winner.json     the winner's genotypes and fitness

The reading side, free of JAX, is :mod:`mjx_biped.storage.runs`; file names live there, and so does the
check that a finished experiment's results are all there and intact (:func:`~mjx_biped.storage.runs.finished`;
a resume rewrites missing or damaged ones from the final checkpoint).
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import io
import json
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import runtime
from . import runs
from .runs import CURVE_COLUMNS, CheckpointError, DamagedCheckpoint  # noqa: F401 (raised here, defined with the reader)

if TYPE_CHECKING:  # the physics imports MJX, which runtime.configure imports first (quietly: no warp-lang lines)
    from ..physics import rollout

# Format 1 gained a "checksum" member (sha256 of the other members); checkpoints without one still load.
CHECKPOINT_FORMAT = "mjx_biped.checkpoint/1"
_ZIP_MAGIC = b"PK\x03\x04"


def make_dir(path: Path) -> None:
    """``mkdir -p``, on process 0 only: in a multi-host run the other processes write nothing."""
    if runtime.process_index() == 0:
        path.mkdir(parents=True, exist_ok=True)


def atomic_write(path: Path, data: bytes, keep: Path | None = None) -> None:
    """Write ``path`` whole or not at all; ``keep``: first move the file it replaces there.

    A crash between the two moves leaves ``keep`` alone (the reader falls back to it).
    Raises :class:`~mjx_biped.storage.runs.StorageError` where the file system refuses (no space left, a
    file-size limit): the last complete file stays (``path``, or ``keep`` after a failed second move).
    """
    if runtime.process_index() != 0:  # multi-host: every process computes the same; one writes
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


def replace_tree(ours: Path, theirs: Path, ignore: tuple[str, ...] = ()) -> None:
    """Replace directory ``ours`` by a copy of ``theirs`` (less the file names ``ignore``), whole or not at all:
    the copy is staged beside ``ours`` first, and a crash between the two renames leaves the old tree whole in
    ``ours.old``."""
    ours, theirs = Path(ours), Path(theirs)
    staged = ours.with_name(ours.name + ".incoming")
    shutil.rmtree(staged, ignore_errors=True)
    shutil.copytree(theirs, staged, ignore=shutil.ignore_patterns(*ignore))
    old = ours.with_name(ours.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if ours.exists():
        ours.rename(old)
    staged.rename(ours)
    shutil.rmtree(old, ignore_errors=True)


def append_lines(path: Path, lines: list[str]) -> None:
    """Append ``lines`` (each without its newline) to the text file ``path`` (a JSON-lines log, say).

    The file is rewritten whole, its lines and then the new ones (:func:`atomic_write`), not appended to in
    place: a full disk, a file-size limit or a kill mid-write never leaves a half line, and a refused write (a
    :class:`~mjx_biped.storage.runs.StorageError` naming the file) keeps the file as it was. A line cut short
    before (by an older version) is ended first, so the new ones stay lines of their own. Two processes
    appending to one file take turns (a lock on its directory), so neither's lines are lost. In a multi-host
    run only process 0 writes (as every result file).
    """
    if runtime.process_index() != 0:
        return
    try:
        with turn(path.parent):
            old = path.read_bytes() if path.exists() else b""
            if old and not old.endswith(b"\n"):
                old += b"\n"
            atomic_write(path, old + "".join(line + "\n" for line in lines).encode())
    except OSError as e:  # the directory or the old file unreadable: refused as a write is
        raise runs.StorageError(f"{path}: cannot be written ({e.strerror or e})") from e


@contextlib.contextmanager
def turn(directory: Path):
    """An exclusive flock on ``directory`` for the block, where the file system has flock (else none)."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # and the lock with it


@contextlib.contextmanager
def lock(out_dir: Path):
    """Hold ``out_dir``'s lock file for the block: one process writes to an experiment directory.

    Two at once would overwrite each other's files (and race on their temporary files); the second
    is refused naming the first one's pid. The lock ends with the process, however it ends.
    """
    if runtime.process_index() != 0:
        yield
        return
    made = [p for p in (out_dir, *out_dir.parents) if not p.exists()]  # what a refusal takes away again
    path = out_dir / runs.LOCK
    new = not path.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            raise runs.held_by_another(out_dir, f.read().strip() or "unknown") from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        try:
            yield
        except BaseException:
            # A refusal (any end by an exception) where nothing else was written leaves what it found: its
            # lock file goes (still held, so no other process holds that file), and the directories it made.
            if new and [q.name for q in out_dir.iterdir()] == [runs.LOCK]:
                path.unlink(missing_ok=True)
                for d in made:
                    with contextlib.suppress(OSError):
                        d.rmdir()
            raise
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


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    """sha256 of the members (names, dtypes, shapes, bytes): a damaged checkpoint that still unzips."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_checkpoint(path: Path, arrays: dict[str, np.ndarray], keep: Path) -> None:
    """Write a checkpoint archive of ``arrays``, with its format and their sha256, atomically (the file it
    replaces moved to ``keep``). What the arrays hold is the GA loop's (:mod:`mjx_biped.evolution.checkpoint`)."""
    arrays = {"format": np.array(CHECKPOINT_FORMAT), **arrays}
    buf = io.BytesIO()
    np.savez(buf, checksum=np.array(_checksum(arrays)), **arrays)
    atomic_write(path, buf.getvalue(), keep=keep)


def damage(e: BaseException) -> str:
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
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint ({damage(e)})") from e
    if magic != _ZIP_MAGIC:
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
    except Exception as e:  # a damaged archive raises what its damage provokes: BadZipFile, zlib.error, ...
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint ({damage(e)})") from e
    if "format" not in arrays:
        raise DamagedCheckpoint(f"{path}: not a readable mjx_biped checkpoint (no format member)")
    fmt = str(arrays["format"])
    if fmt != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: format {fmt!r}, expected {CHECKPOINT_FORMAT!r}")
    stored = arrays.pop("checksum", None)
    if stored is not None and str(stored) != _checksum(arrays):
        raise DamagedCheckpoint(f"{path}: damaged (its sha256 checksum does not match its contents)")
    return arrays


def body_rows(values: np.ndarray, repaired: np.ndarray | None) -> np.ndarray:
    """(R, len(runs.body_columns(names))) body-gene statistics of one evaluated generation, per run, from its
    (R, P, K) gene values and (R,) repairs (None: none asked, generation 0 or a re-scored population)."""
    v = np.asarray(values, np.float64)
    stats = np.stack([v.mean(1), v.std(1), v.min(1), v.max(1)], axis=-1).reshape(v.shape[0], -1)
    rep = np.zeros(v.shape[0]) if repaired is None else np.asarray(repaired, np.float64)
    return np.concatenate([stats, rep[:, None]], axis=1)


def write_curves(out_dir: Path, curves: np.ndarray, body_names: tuple[str, ...] = ()) -> None:
    """Each run's curve.csv, and with body genes its body.csv (the columns after CURVE_COLUMNS)."""
    n = len(CURVE_COLUMNS)
    for r in range(curves.shape[1]):
        run_dir = runs.run_dir(out_dir, r)
        make_dir(run_dir)
        s = io.StringIO()
        w = csv.writer(s, lineterminator="\n")
        w.writerow(CURVE_COLUMNS)
        for row in curves[:, r]:
            w.writerow([int(row[0])] + [f"{x:.6g}" for x in row[1:5]] + [int(row[5]), int(row[6]), f"{row[7]:.1f}"])
        atomic_write(run_dir / runs.CURVE, s.getvalue().encode())
        if body_names:
            s = io.StringIO()
            w = csv.writer(s, lineterminator="\n")
            w.writerow(("generation",) + runs.body_columns(body_names))
            for row in curves[:, r]:
                w.writerow([int(row[0])] + [f"{x:.6g}" for x in row[n:-1]] + [int(row[-1])])
            atomic_write(run_dir / runs.BODY_CURVE, s.getvalue().encode())
