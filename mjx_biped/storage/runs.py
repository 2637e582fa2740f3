"""Reading stored experiment directories (no JAX): configs, summaries, curves, winners, populations.

The one reader of what :mod:`mjx_biped.storage.store` writes (the directory layout is in its docstring):
the preloaded conditions, ``render``, ``evaluate``, ``bench-physics``, the analysis and the CLI
all read experiments through here.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import RESUME_SETTABLE, ConfigError, ExperimentConfig, differences, from_dict
from ..genotype import body_layout_of, layout_of

# File names of an experiment directory (mjx_biped.storage.store writes them).
SUMMARY, CONFIG, CHECKPOINT = "summary.json", "config.json", "checkpoint.npz"
# The checkpoint before the last one: a new checkpoint moves the last one here, so a damaged
# checkpoint.npz (a full disk, a flipped bit) costs a few generations, not the run.
CHECKPOINT_PREV = "checkpoint.prev.npz"
CHECKPOINTS = (CHECKPOINT, CHECKPOINT_PREV)  # newest first: the order --resume tries them in
CHECKPOINT_DAMAGED = "checkpoint.damaged.npz"  # a damaged last checkpoint, set aside (kept for a look) on resume
# A checkpoint.npz of another experiment (copied in), set aside on the resume that fell back to checkpoint.prev.npz.
CHECKPOINT_FOREIGN = "checkpoint.foreign.npz"
LOCK = ".lock"  # held (flock) by the one process writing to an experiment directory; holds its pid
# An experiment directory's files that are the writing machine's own, never part of a copy taken in from another
# machine (a lock of a process that ran there; the previous checkpoint, kept only where it was written).
MACHINE_LOCAL = (LOCK, CHECKPOINT_PREV)
CURVE, POPULATION, WINNER = "curve.csv", "population.npz", "winner.json"
FALL_RATE = "fall_rate.json"
CURVE_COLUMNS = ("generation", "best", "mean", "median", "worst", "fell", "nonfinite", "mean_steps")
# [morph] body genes: run_000/body.csv, one row per evaluated generation: each gene's population statistics,
# then how many body genes the GA put back into their ranges before that generation (stored in the checkpoint's
# curves after CURVE_COLUMNS).
BODY_CURVE = "body.csv"
BODY_STATS = ("mean", "sd", "min", "max")


def body_columns(names: tuple[str, ...]) -> tuple[str, ...]:
    """The columns of body.csv after ``generation`` for body genes ``names`` (none without [morph] genes)."""
    return tuple(f"{n}_{s}" for n in names for s in BODY_STATS) + (("repaired",) if names else ())


def as_file(p: str | Path) -> Path:
    """``p``, refused (RunsError naming it) where a directory stands in a file's place: called what it is,
    not "missing" or an errno."""
    p = Path(p)
    if p.is_dir():
        raise RunsError(f"{p}: is a directory (a file is expected there)")
    return p


def in_the_way(exp_dir: str | Path, n_runs: int) -> list[Path]:
    """The files an experiment of ``n_runs`` runs writes in ``exp_dir`` where a directory stands instead, and its
    run directories where a file does: every write of them would fail (after the compute), so an evolve or
    resume is refused before it starts."""
    exp_dir = Path(exp_dir)
    names = [exp_dir / n for n in (SUMMARY, CONFIG, *CHECKPOINTS, LOCK)]
    for r in range(n_runs):
        names += [run_dir(exp_dir, r) / n for n in (CONFIG, CURVE, BODY_CURVE, POPULATION, WINNER)]
    dirs = [run_dir(exp_dir, r) for r in range(n_runs)]
    return [p for p in dirs if p.exists() and not p.is_dir()] + [p for p in names if p.is_dir()]


def run_dir(exp_dir: str | Path, r: int) -> Path:
    """The directory of run ``r`` of an experiment."""
    return Path(exp_dir) / f"run_{r:03d}"


def is_experiment(exp_dir: str | Path) -> bool:
    """Whether ``exp_dir`` is an experiment directory (it has the config it was run with)."""
    return (Path(exp_dir) / CONFIG).is_file()


def holds_experiment(exp_dir: str | Path) -> bool:
    """Whether ``exp_dir`` already holds an experiment (finished or not)."""
    return any((Path(exp_dir) / f).exists() for f in (SUMMARY, *CHECKPOINTS))


def has_checkpoint(exp_dir: str | Path) -> bool:
    """Whether ``exp_dir`` holds a checkpoint to resume from (the last or the one before)."""
    return any((Path(exp_dir) / f).is_file() for f in CHECKPOINTS)


def is_finished_run(d: str | Path) -> bool:
    """Whether ``d`` is a run directory with a winner (and the config that made it)."""
    return (Path(d) / WINNER).is_file() and (Path(d) / CONFIG).is_file()


def finished_runs(path: str | Path) -> list[Path]:
    """The finished run directories of an experiment, or ``[path]`` if it is one itself."""
    path = Path(path)
    if is_finished_run(path):
        return [path]
    return sorted(p for p in path.glob("run_*") if is_finished_run(p))


def read_config(exp_dir: str | Path) -> ExperimentConfig:
    """The resolved config an experiment was run with (its config.json)."""
    p = Path(exp_dir) / CONFIG
    if p.is_dir():
        raise RunsError(f"{p}: is a directory (the experiment's config.json is a file)")
    try:
        return from_dict(json.loads(p.read_text()))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ConfigError) as e:
        why = "not UTF-8 text" if isinstance(e, UnicodeDecodeError) else e
        raise RunsError(f"{p}: missing or unreadable ({why})") from e


def read_run(d: str | Path) -> tuple[ExperimentConfig, dict]:
    """(config, winner record) of a finished run directory, both checked (:func:`read_winner`)."""
    d = Path(d)
    cfg = _run_config(d / CONFIG)
    return cfg, read_winner(d / WINNER, layout_of(cfg).genome_size, body_layout_of(cfg).size)


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def read_winner(p: str | Path, genes: int, body: int = 2) -> dict:
    """A winner record (run, fitness, generation, genome of ``genes`` genes, body genotype of ``body``), checked;
    :class:`RunsError` naming the file for anything a simulation of it would trip over."""
    try:
        w = json.loads(as_file(p).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RunsError(f"{p}: missing or unreadable ({e})") from e
    if not isinstance(w, dict) or not _number(w.get("fitness")) or math.isnan(w["fitness"]):
        raise RunsError(f"{p}: not a winner record (a fitness, genome and body)")
    genome, body, n_body = w.get("genome"), w.get("body"), body
    if not isinstance(genome, list) or not all(_number(v) for v in genome):
        raise RunsError(f"{p}: its genome is not a list of numbers")
    if len(genome) != genes:
        raise RunsError(f"{p}: genome has {len(genome)} genes, expected {genes}")
    bad = next((i for i, v in enumerate(genome) if not math.isfinite(v)), None)
    if bad is not None:
        raise RunsError(f"{p}: gene {bad} of its genome is {genome[bad]} (every gene must be finite)")
    if not (isinstance(body, list) and len(body) == n_body and all(_number(v) and math.isfinite(v) for v in body)):
        raise RunsError(f"{p}: its body is not the body genotype ({n_body} finite numbers)")
    return w


def read_population(p: str | Path, genes: int, n_body: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(genomes, body genes, fitness) of one run's final population (population.npz), checked; :class:`RunsError`
    naming the file for a damaged archive, arrays of the wrong shapes or non-finite genes."""
    try:
        with np.load(as_file(p), allow_pickle=False) as pop:
            genomes, body, fitness = (np.asarray(pop[k]) for k in ("genomes", "body", "fitness"))
    except RunsError:
        raise
    except Exception as e:  # a damaged archive raises what its damage provokes (BadZipFile, zlib.error, ...)
        # Never numpy's hint to unpickle a file that is not an archive (what it says of any such bytes).
        why = "not an .npz archive" if "pickle" in str(e) else f"{type(e).__name__}: {e}"
        raise RunsError(f"{p}: missing or unreadable ({why})") from e
    n = len(genomes)
    if genomes.shape != (n, genes) or body.shape != (n, n_body) or fitness.shape != (n,) or not n:
        raise RunsError(f"{p}: arrays of shapes genomes {genomes.shape}, body {body.shape}, fitness "
                        f"{fitness.shape}; expected (P, {genes}), (P, {n_body}), (P,)")
    if {genomes.dtype.kind, body.dtype.kind} != {"f"} or not (np.isfinite(genomes).all() and np.isfinite(body).all()):
        raise RunsError(f"{p}: non-finite or non-numeric genes")
    return genomes, body, fitness


def read_populations(exp_dir: str | Path, top: int) -> tuple[ExperimentConfig, np.ndarray, np.ndarray]:
    """The config, and the ``top`` best genomes and body genes of every run's final population."""
    cfg = read_config(exp_dir)
    genes = layout_of(cfg).genome_size
    g, b = [], []
    for r in range(cfg.runs):
        genomes, body, _ = read_population(run_dir(exp_dir, r) / POPULATION, genes, body_layout_of(cfg).size)
        g.append(genomes[:top])
        b.append(body[:top])
    return cfg, np.concatenate(g), np.concatenate(b)


def read_evaluations(exp_dir: str | Path) -> list[dict]:
    """The records ``evaluate`` stored for the runs of an experiment (``run_*/fall_rate.json``, those it has), each
    checked: a fall rate that is a fraction or None, and each trial's distance a number or None (non-finite)."""
    recs = []
    for f in sorted(Path(exp_dir).glob(f"run_*/{FALL_RATE}")):
        try:
            rec = json.loads(as_file(f).read_text())
            rate, trials = rec["fall_rate"], rec.get("fitness_per_trial")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as e:
            raise RunsError(f"{f}: missing or unreadable ({e!r})") from e
        if rate is not None and not (_number(rate) and 0 <= rate <= 1):
            raise RunsError(f"{f}: fall_rate {rate!r} is not a fraction in [0, 1]")
        if trials is not None and not (isinstance(trials, list) and all(t is None or _number(t) for t in trials)):
            raise RunsError(f"{f}: fitness_per_trial {trials!r} is not a list of distances (or null)")
        recs.append(rec)
    return recs


def read_fall_rates(exp_dir: str | Path) -> np.ndarray:
    """The fall rates ``evaluate`` stored for the runs of an experiment (those it has; a run whose every
    trial was non-finite has none)."""
    return np.array([r["fall_rate"] for r in read_evaluations(exp_dir) if r["fall_rate"] is not None], float)


class CheckpointError(ValueError):
    """A checkpoint is corrupt, foreign, or belongs to another config."""


class DamagedCheckpoint(CheckpointError):
    """A checkpoint file is truncated or corrupt (not: it belongs to another config); --resume falls back
    to the one before it."""


class RunsError(ValueError):
    """A stored experiment is missing, incomplete or unreadable; the message says which."""


class StorageError(RunsError):
    """A file could not be written (no space left, a file-size limit); the message names it and what was kept.

    ``resumable``: a checkpoint was kept that a resume continues from.
    """

    def __init__(self, message: str, resumable: bool = False):
        super().__init__(message)
        self.resumable = resumable


def held_by_another(exp_dir: Path, pid: str) -> RunsError:
    """The refusal of a directory whose :data:`LOCK` another process holds (storage.store.lock takes it)."""
    return RunsError(f"{exp_dir}: another mjx-biped process is writing to it (pid {pid}; it holds {exp_dir / LOCK})")


def refuse_if_held(exp_dir: str | Path) -> None:
    """Refuse ``exp_dir`` now if another process holds its lock, so that a command says so first, before
    anything it would print or read about the directory (the lock itself is taken later, by store.lock)."""
    import fcntl

    from .. import runtime

    path = Path(exp_dir) / LOCK
    if runtime.process_index() != 0 or not path.is_file():  # only process 0 of a multi-host run takes it
        return
    try:
        with open(path) as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise held_by_another(Path(exp_dir), f.read().strip() or "unknown") from None
            fcntl.flock(f, fcntl.LOCK_UN)
    except OSError:
        return  # unreadable: store.lock says what is wrong when the command takes the lock


def read_summary(exp_dir: str | Path) -> dict:
    p = as_file(Path(exp_dir) / SUMMARY)
    if not p.is_file():
        raise RunsError(f"{exp_dir}: no summary.json (not an mjx_biped experiment directory)")
    try:
        s = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RunsError(f"{p}: unreadable ({e})") from e
    if not isinstance(s, dict):
        raise RunsError(f"{p}: unreadable (not a JSON object)")
    rows, target = s.get("runs"), s.get("generations_target")
    if not (isinstance(rows, list) and all(isinstance(r, dict) and _count(r.get("run")) and _count(r.get("generations"))
                                           for r in rows)):
        raise RunsError(f"{p}: lacks the runs (a list of records with run and generations)")
    if not (isinstance(s.get("complete", False), bool) and (target is None or _count(target))):
        raise RunsError(f"{p}: lacks a true/false complete or a generations_target count")
    return s


def _count(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


def progress(exp_dir: str | Path) -> tuple[int, int]:
    """(last generation evaluated, generations target) of an experiment, finished or not."""
    s = read_summary(exp_dir)
    try:
        return max((r["generations"] for r in s["runs"]), default=0), int(s["generations_target"])
    except (KeyError, TypeError, ValueError) as e:
        raise RunsError(f"{exp_dir}: summary.json lacks runs/generations ({e})") from e


def experiments_ahead(ours: str | Path, theirs: str | Path) -> tuple[bool, str]:
    """Whether ``theirs``, a directory of experiments (one per condition, e.g. scripts/morph_study.sh's) run
    elsewhere, continues ``ours``: each of our experiments is in it, the same experiment (its config, less what
    ``resume --set`` may change) at least as far; and one is further, finished or new there. Returns (ahead, the
    reason in words); RunsError where a summary.json or config.json is unreadable."""
    def found(d: Path) -> dict[str, tuple[int, bool]]:
        if not d.is_dir():
            return {}
        return {p.name: (progress(p)[0], bool(read_summary(p).get("complete"))) for p in sorted(d.iterdir())
                if (p / SUMMARY).is_file()}

    ours, theirs = Path(ours), Path(theirs)
    mine, other = found(ours), found(theirs)
    if not other:
        return False, f"{theirs} holds no experiment (no */summary.json)"
    behind = [f"{n} {g} > {other[n][0] if n in other else 'not started'}" for n, (g, _) in mine.items()
              if n not in other or other[n][0] < g]
    if behind:
        return False, f"{theirs} is behind ours in {', '.join(behind)}"
    foreign = [f"{n} ({'; '.join(d)})" for n in mine
               if (d := differences(read_config(ours / n), read_config(theirs / n), ignore=RESUME_SETTABLE))]
    if foreign:
        return False, f"{theirs} holds other experiments under our names: {', '.join(foreign)}"
    if other == mine:
        return False, f"{theirs} is as far as ours"
    gains = [f"{n} {mine.get(n, (0, False))[0]} -> {g}" + (" (finished)" if done else "")
             for n, (g, done) in other.items() if (g, done) != mine.get(n)]
    return True, ", ".join(gains)


def layout(exp_dir: str | Path):
    """The experiment's :class:`~mjx_biped.genotype.Layout`, from its config.json (the paper's if it has none)."""
    from ..genotype import Layout

    return layout_of(read_config(exp_dir)) if is_experiment(exp_dir) else Layout()


def read_winners(exp_dir: str | Path, n_runs: int | None = None) -> list[dict]:
    """Winner records (genome, body, fitness, ...) of a finished experiment, run by run."""
    s = read_summary(exp_dir)
    if not s.get("complete"):
        gen, target = progress(exp_dir)
        raise RunsError(f"{exp_dir}: experiment is not finished (generation {gen} of {target})")
    runs = summary_runs(exp_dir, s)
    if n_runs is not None and len(runs) < n_runs:
        raise RunsError(f"{exp_dir}: has {len(runs)} runs, {n_runs} needed (one winner per run)")
    expected = layout(exp_dir).genome_size
    n_body = body_layout_of(read_config(exp_dir)).size if is_experiment(exp_dir) else 2
    return [read_winner(run_dir(exp_dir, r["run"]) / WINNER, expected, n_body) for r in runs[:n_runs]]


def best_winner(exp_dir: str | Path) -> tuple[Path, dict]:
    """A finished experiment's best winner: its run directory and its winner record (:func:`read_winners`)."""
    rows, winners = summary_runs(exp_dir), read_winners(exp_dir)
    i = max(range(len(winners)), key=lambda k: winners[k]["fitness"])
    return run_dir(exp_dir, rows[i]["run"]), winners[i]


def summary_runs(exp_dir: str | Path, s: dict | None = None) -> list[dict]:
    """The per-run records of an experiment's summary.json, in run order (RunsError if it has none)."""
    s = read_summary(exp_dir) if s is None else s
    try:
        return sorted(s["runs"], key=lambda r: int(r["run"]))
    except (KeyError, TypeError, ValueError) as e:
        raise RunsError(f"{Path(exp_dir) / SUMMARY}: lacks the runs ({e!r})") from e


def read_body_curves(exp_dir: str | Path, names: tuple[str, ...]) -> np.ndarray:
    """(R, G, len(BODY_STATS) * K + 1) every run's body.csv (body genes ``names``), cut to the shortest run;
    RunsError naming the file if one cannot be read."""
    cols = body_columns(names)
    out = []
    for r in summary_runs(exp_dir):
        p = run_dir(exp_dir, r["run"]) / BODY_CURVE
        as_file(p)
        try:
            with open(p) as f:
                out.append(np.array([[float(row[c]) for c in cols] for row in csv.DictReader(f)], float))
        except (OSError, KeyError, TypeError, ValueError, csv.Error) as e:
            raise RunsError(f"{p}: missing or unreadable ({e!r})") from e
    n = min(len(a) for a in out)
    return np.array([a[:n] for a in out])


def read_curve(p: str | Path) -> list[float]:
    """The best-of-generation column of one run's curve.csv (RunsError naming the file if it cannot be read)."""
    as_file(p)
    try:
        with open(p) as f:
            reader = csv.DictReader(f)
            table = list(reader)
            rows = [(int(row["generation"]), float(row["best"])) for row in table]
    except (OSError, KeyError, TypeError, ValueError, csv.Error) as e:
        why = "not UTF-8 text" if isinstance(e, UnicodeDecodeError) else repr(e)
        raise RunsError(f"{p}: missing or unreadable ({why})") from e
    cut = next((n for n, row in enumerate(table, 2) if None in row.values() or None in row), None)
    if cut is not None:  # a line cut short (a kill, a full disk) or run together with another
        raise RunsError(f"{p}: line {cut} does not have the {len(reader.fieldnames)} columns of its header "
                        "(cut short?)")
    if not rows:
        raise RunsError(f"{p}: no generations (empty or header only)")
    if [g for g, _ in rows] != list(range(len(rows))):
        raise RunsError(f"{p}: its generations are not 0, 1, 2, ... in order")
    return [b for _, b in rows]


def read_curves(exp_dir: str | Path) -> np.ndarray:
    """(runs, generations+1) best-of-generation fitness of every run."""
    rows = summary_runs(exp_dir)
    if not rows:
        raise RunsError(f"{Path(exp_dir) / SUMMARY}: lists no runs")
    curves = [read_curve(run_dir(exp_dir, r["run"]) / CURVE) for r in rows]
    for r, c in zip(rows, curves):  # the curves are written before the summary: never shorter than it says
        if len(c) < r["generations"] + 1:
            raise RunsError(f"{run_dir(exp_dir, r['run']) / CURVE}: holds {len(c)} generation(s), {SUMMARY} says "
                            f"run {r['run']} reached generation {r['generations']} (cut short?)")
    n = min(len(c) for c in curves)
    return np.array([c[:n] for c in curves])


def _run_config(p: Path) -> ExperimentConfig:
    """The config recorded in a run's config.json (RunsError naming it)."""
    try:
        rec = json.loads(as_file(p).read_text())
        if not isinstance(rec, dict) or not isinstance(rec.get("config"), dict):
            what = f"a JSON {type(rec).__name__}" if not isinstance(rec, dict) else "no 'config' object"
            raise RunsError(f"{p}: not a readable run config ({what}; a run's config.json holds its 'config')")
        return from_dict(rec["config"])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ConfigError) as e:
        why = "not UTF-8 text" if isinstance(e, UnicodeDecodeError) else e
        raise RunsError(f"{p}: not a readable run config ({why})") from e


def recorded_configs(exp_dir: str | Path) -> list[tuple[Path, ExperimentConfig]]:
    """(file, config) of each readable run config.json of an experiment: the config its runs were made with."""
    found = []
    for p in sorted(Path(exp_dir).glob(f"run_*/{CONFIG}")):
        try:
            found.append((p, _run_config(p)))
        except RunsError:
            pass
    return found


def recorded_meta(exp_dir: str | Path, cfg: ExperimentConfig) -> dict | None:
    """The versions and implementation the experiment's results were computed with (``{"versions": ..., "impl":
    ...}``), from the first intact record of ``cfg`` among its run config.json files and its summary.json; None
    where none is left. Results rebuilt on another machine keep them (and so their bytes)."""
    exp_dir = Path(exp_dir)
    for p in [*sorted(exp_dir.glob(f"run_*/{CONFIG}")), exp_dir / SUMMARY]:
        try:
            rec = json.loads(p.read_text())
            if p.name == CONFIG and differences(from_dict(rec["config"]), cfg, ignore=RESUME_SETTABLE):
                continue
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ConfigError):
            continue
        if isinstance(rec, dict) and isinstance(rec.get("versions"), dict) and isinstance(rec.get("impl"), str):
            return {"versions": rec["versions"], "impl": rec["impl"]}
    return None


def result_problems(exp_dir: str | Path) -> dict[Path, str]:
    """What is missing or damaged among the final results of a finished experiment, file by file: summary.json,
    and each run's winner.json, population.npz, curve.csv and config.json, checked by the readers above against
    the experiment's config.json (its runs, population, genome size and generations; a config.json that differs
    from the one every run recorded is named itself). Empty where every one is intact. Raises :class:`RunsError`
    where config.json itself cannot be read."""
    exp_dir = Path(exp_dir)
    cfg = read_config(exp_dir)
    genes, n_gen, pop = layout_of(cfg).genome_size, cfg.ga.generations, cfg.ga.population
    problems: dict[Path, str] = {}

    def check(p: Path, read: Callable[[Path], str | None]) -> None:
        """Record what is wrong with ``p``: missing, a reader's refusal, or ``read``'s own finding."""
        if not p.is_file():
            problems[p] = "missing"
            return
        try:
            why = read(p)
        except RunsError as e:
            why = str(e).removeprefix(f"{p}: ")
        if why:
            problems[p] = why

    def summary(p: Path) -> str | None:
        s = read_summary(exp_dir)
        rows = summary_runs(exp_dir, s)
        if s.get("complete") is not True or s.get("generations_target") != n_gen:
            return (f"not the summary of the finished experiment (complete: {s.get('complete')}, generations_target: "
                    f"{s.get('generations_target')}; config.json's ga.generations: {n_gen})")
        if [r["run"] for r in rows] != list(range(cfg.runs)) or any(
                r["generations"] != n_gen or not _number(r.get("winner_fitness")) for r in rows):
            return f"lacks the records of runs 0 to {cfg.runs - 1} at generation {n_gen} with their winners"
        return None

    def winner(p: Path) -> None:
        read_winner(p, genes, body_layout_of(cfg).size)

    def population(p: Path) -> str | None:
        n = len(read_population(p, genes, body_layout_of(cfg).size)[0])
        return None if n == pop else f"holds {n} individuals, expected ga.population = {pop}"

    def curve(p: Path) -> str | None:
        n = len(read_curve(p))
        return None if n == n_gen + 1 else f"holds {n} generations, expected {n_gen + 1} (0 to {n_gen})"

    recorded: dict[int, ExperimentConfig] = {}

    def run_config(p: Path) -> None:
        recorded[int(p.parent.name.removeprefix("run_"))] = _run_config(p)

    check(exp_dir / SUMMARY, summary)
    for r in range(cfg.runs):
        d = run_dir(exp_dir, r)
        for name, read in ((WINNER, winner), (POPULATION, population), (CURVE, curve), (CONFIG, run_config)):
            check(d / name, read)
    differ = {r: differences(c, cfg, ignore=RESUME_SETTABLE) for r, c in recorded.items()}
    if len(recorded) == cfg.runs and all(differ.values()) and len({tuple(v) for v in differ.values()}) == 1:
        # Every run recorded the same other config: config.json is the file that changed.
        problems[exp_dir / CONFIG] = (f"differs from the config its runs were made with ({run_dir(exp_dir, 0) / CONFIG}):"
                                      f" {', '.join(differ[0])}")
    else:
        for r, diff in differ.items():
            if diff:
                problems[run_dir(exp_dir, r) / CONFIG] = f"differs from {exp_dir / CONFIG} in {', '.join(diff)}"
    return problems


def missing_results(exp_dir: str | Path) -> list[Path]:
    """The final result files of a finished experiment that are missing or damaged (:func:`result_problems`)."""
    return list(result_problems(exp_dir))


def describe_problems(exp_dir: str | Path, problems: dict[Path, str]) -> str:
    """``run_000/winner.json (missing), summary.json (...)``: the files, relative to ``exp_dir``, and what is wrong."""
    def name(p: Path) -> str:
        try:
            return str(p.relative_to(exp_dir))
        except ValueError:
            return str(p)

    return ", ".join(f"{name(p)} ({why})" for p, why in problems.items())


def unrebuildable(exp_dir: str | Path, problems: dict[Path, str], why: str) -> RunsError:
    """The one-line refusal for a finished experiment whose missing or damaged results no checkpoint can rebuild
    (``why``: what is wrong with the checkpoints)."""
    exp_dir = Path(exp_dir)
    return RunsError(f"{exp_dir}: finished, but results are missing or damaged: {describe_problems(exp_dir, problems)}; "
                     f"they cannot be rebuilt ({why}); restore them from a copy, or evolve the experiment again into "
                     f"a new directory: mjx-biped evolve {exp_dir / CONFIG} --out NEW_DIR")


def finished(exp_dir: str | Path, generations: int) -> bool:
    """Whether ``exp_dir`` holds the finished results of a run to ``generations``, every final file intact
    (:func:`result_problems`): then a resume has nothing to do. False where it is unfinished, or finished with
    results missing or damaged that a checkpoint is there to rebuild (a resume rewrites them from it); raises
    :class:`RunsError` naming them where no checkpoint is left to do so."""
    exp_dir = Path(exp_dir)
    try:
        s = read_summary(exp_dir)
        if not (s.get("complete") and s.get("generations_target") == generations):
            return False
        problems = result_problems(exp_dir)
    except RunsError:
        return False  # no readable summary (or config): the checkpoint says how far it got; resume rewrites it
    if problems and not has_checkpoint(exp_dir):
        raise unrebuildable(exp_dir, problems, f"no {CHECKPOINT} or {CHECKPOINT_PREV} is left to rebuild them from")
    return not problems
