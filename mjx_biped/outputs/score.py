"""Score given genomes: ``mjx-biped score GENOMES --body sq|bt|def [--leg L] [--lifetime S] [--engine mjx|native]``.

For walkers that come from elsewhere (the original program, another run, a paper's appendix) and for
the physics-fidelity check (results/fidelity/). GENOMES is a text file with one genome per line
(whitespace-separated numbers: the ODE harness's input format; ``#`` starts a comment), a ``.npy``
array (G genes, or N x G), a ``.json`` list (of genomes, or one genome), or a run's ``winner.json``
(or the run directory holding it). Genes are in the project's layout, which is the original's: 19
weights per controller, the last one its mutation rate. With ``[morph]`` body genes (the run's table,
by ``--set``) a genome is the brain's G genes, then its K body genes' values in name order, and each is
scored on its own body (:func:`genome_size`); a winner's body genes are read by name.
As the GA (and the original program) does before every evaluation, a mutation rate <= 0 is set to
``ga.sigma_floor``. One CSV row per genome: index, fitness, fell, steps, foot_share (the fraction
of steps lived with a foot on the floor).
"""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from .. import genotype
from ..config import ConfigError, ExperimentConfig

ENGINES = ("mjx", "native")


@dataclass(frozen=True)
class Scores:
    """Per-genome results of :func:`score`."""

    fitness: np.ndarray
    fell: np.ndarray
    nonfinite: np.ndarray
    steps: np.ndarray
    foot_share: np.ndarray
    seconds: float  # wall time of the evaluation


def _text_rows(path: Path) -> list[list[float]]:
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            rows.append([float(v) for v in line.replace(",", " ").split()])
        except ValueError as e:
            raise ConfigError(f"GENOMES {str(path)!r} line {n}: not a number ({e})") from None
    return rows


def genome_size(cfg: ExperimentConfig) -> int:
    """The numbers per genome of GENOMES: the brain's genes, then one value per ``[morph]`` body gene."""
    return genotype.layout_of(cfg).genome_size + len(cfg.morph.genes)


def _layout_note(genes: int, body: tuple[str, ...]) -> str:
    """What a genome of ``genes`` numbers holds, for an error message."""
    if body:
        return f" (the brain's {genes - len(body)} genes, then the values of the body genes {', '.join(body)})"
    return (f" (the brain's genes; a genome with body genes, {genes} + K numbers, is scored on its own body with "
            "its run's [morph] table: --set morph.NAME.lo=LO --set morph.NAME.hi=HI for each gene)")


def _winner_rows(p: Path, data: dict, body: tuple[str, ...]) -> list:
    """A run's winner.json as one genome: its brain, then its body genes' values in ``body``'s order."""
    if not isinstance(data.get("genome"), list):
        raise ConfigError(f"GENOMES {str(p)!r}: expected a JSON list of genomes (lists of numbers) or a winner.json")
    named = data.get("body_genes") or {}
    if set(named) != set(body):
        have = f"body genes {', '.join(sorted(named))}" if named else "no body genes"
        want = (f"score it on its own body with its run's [morph] table (--set morph.NAME.lo=LO --set "
                f"morph.NAME.hi=HI for {', '.join(sorted(named))}, as in the run's config.json)" if named else
                "score it without a [morph] table")
        raise ConfigError(f"GENOMES {str(p)!r}: a winner with {have}, the config has "
                          f"{'body genes ' + ', '.join(body) if body else 'none'}: {want}")
    return [list(data["genome"]) + [named[n] for n in body]]


def load_genomes(path: str | Path, genes: int, body: tuple[str, ...] = ()) -> np.ndarray:
    """(N, genes) float32 genomes from a text, ``.npy`` or ``.json`` file, a winner.json or a run directory
    holding one (``body``: the config's body gene names, whose values end each genome: :func:`genome_size`);
    every problem is a :class:`ConfigError` naming the file (and line or row) before anything is computed."""
    p = Path(path)
    if p.is_dir() and (p / "winner.json").is_file():
        p = p / "winner.json"
    if not p.is_file():
        raise ConfigError(f"GENOMES {str(p)!r}: " + ("is a directory (a file is needed)" if p.is_dir() else "file not found"))
    try:
        if p.suffix == ".npy":
            a = np.load(p, allow_pickle=False)
            if a.dtype.kind not in "fiu":
                raise ConfigError(f"GENOMES {str(p)!r}: expected a numeric array, got dtype {a.dtype}")
            rows = np.atleast_2d(a)
            if rows.ndim != 2:
                raise ConfigError(f"GENOMES {str(p)!r}: expected a 1-D or 2-D array, got shape {a.shape}")
        elif p.suffix == ".json":
            data = json.loads(p.read_text())
            if isinstance(data, dict):
                data = _winner_rows(p, data, body)
            if isinstance(data, list) and data and all(isinstance(v, (int, float)) for v in data):
                data = [data]
            if not isinstance(data, list) or not all(isinstance(r, list) for r in data):
                raise ConfigError(f"GENOMES {str(p)!r}: expected a JSON list of genomes (lists of numbers)")
            for i, r in enumerate(data):
                if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r):
                    raise ConfigError(f"GENOMES {str(p)!r} genome {i}: not a list of numbers")
            rows = data
        else:
            rows = _text_rows(p)
    except (ValueError, UnicodeDecodeError, OSError, EOFError) as e:  # never numpy's hint to unpickle a file
        why = "not a .npy array" if "pickle" in str(e) else (str(e) or type(e).__name__)
        raise (e if isinstance(e, ConfigError) else ConfigError(f"GENOMES {str(p)!r}: cannot read it ({why})")) from None
    if len(rows) == 0:
        raise ConfigError(f"GENOMES {str(p)!r}: no genomes in the file")
    for i, r in enumerate(rows):
        if len(r) != genes:
            where = f"line {_line_of(p, i)}" if p.suffix not in (".npy", ".json") else f"genome {i}"
            raise ConfigError(f"GENOMES {str(p)!r} {where}: {len(r)} numbers, expected {genes} per genome"
                              + _layout_note(genes, body))
    g = np.asarray(rows, np.float64)
    bad = np.flatnonzero(~np.all(np.isfinite(g), axis=1))
    if bad.size:
        raise ConfigError(f"GENOMES {str(p)!r} genome {int(bad[0])}: non-finite gene")
    return g.astype(np.float32)


def _line_of(path: Path, row: int) -> int:
    """The 1-based line number of the row-th genome of a text file."""
    k = -1
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.split("#", 1)[0].strip():
            k += 1
            if k == row:
                return n
    return row + 1


def _repaired(genomes: np.ndarray, cfg: ExperimentConfig) -> np.ndarray:
    """Mutation rates <= 0 set to the floor, as before every evaluation in the GA (:func:`~mjx_biped.evolution.ga.repair`)."""
    import jax.numpy as jnp

    from ..evolution import ga

    legs = jnp.ones(genomes.shape[:-1] + (2,), jnp.float32)  # the body is fixed here: only the genomes count
    return np.asarray(ga.repair(jnp.asarray(genomes), legs, cfg.ga, genotype.layout_of(cfg))[0])


def check(cfg: ExperimentConfig, genomes: np.ndarray) -> None:
    """Refuse (ConfigError) genomes ``cfg`` cannot score, before anything is computed: a width other than
    :func:`genome_size`, a body gene's value outside its range, a ``[morph]`` table the body map refuses."""
    genes = genome_size(cfg)
    if np.shape(genomes)[-1] != genes:
        raise ConfigError(f"GENOMES: {np.shape(genomes)[-1]} numbers, expected {genes} per genome"
                          + _layout_note(genes, cfg.morph.names))
    if cfg.morph.genes:
        from ..physics import body_genes

        values = np.asarray(genomes)[:, genes - len(cfg.morph.genes):]
        for k, gene in enumerate(cfg.morph.genes):
            bad = np.flatnonzero((values[:, k] < gene.lo) | (values[:, k] > gene.hi))
            if bad.size:
                raise ConfigError(f"GENOMES genome {int(bad[0])}: body gene {gene.name} = {values[bad[0], k]:g} is out "
                                  f"of range [{gene.lo}, {gene.hi}] (morph.{gene.name})")
        body_genes.check(cfg)


_FIELDS = ("fitness", "fell", "nonfinite", "steps", "foot_steps")


def score(cfg: ExperimentConfig, genomes: np.ndarray, engine: str = "mjx") -> Scores:
    """Episodes of ``genomes`` (N, :func:`genome_size`) on ``cfg``'s body and physics, in one batch of N
    worlds; with ``[morph]`` genes each on its own body (its last K numbers)."""
    if engine not in ENGINES:
        raise ConfigError(f"--engine: {engine!r} is not one of {', '.join(ENGINES)}")
    genomes = np.asarray(genomes, np.float32)
    check(cfg, genomes)
    n_brain = genotype.layout_of(cfg).genome_size
    g, values = _repaired(genomes[:, :n_brain], cfg), genomes[:, n_brain:]
    lay = genotype.body_layout_of(cfg)
    t0 = time.perf_counter()
    if engine == "mjx":
        import jax.numpy as jnp

        from ..evolution import evaluator

        body = None
        if cfg.morph.genes:  # body genotypes [g_0, sigma_0, ...]: the sigmas are not read here
            body = np.zeros((1, len(g), lay.size), np.float32)
            body[..., 0::2] = values
        out = evaluator.make_evaluator(cfg)([jnp.asarray(g[None])], [body])[0]
        res = {k: np.asarray(getattr(out, k))[0] for k in _FIELDS}
    else:
        from ..physics import body_genes, model, native

        if cfg.morph.genes:  # one compile per body
            eps = [native.evaluate(*body_genes.build(cfg, dict(zip(lay.names, v.tolist()))), cfg, g[i:i + 1])[0]
                   for i, v in enumerate(values.astype(np.float64))]
            res = {k: np.concatenate([np.asarray(getattr(ep, k)) for ep in eps]) for k in _FIELDS}
        else:
            m, idx = model.build(cfg)
            ep, _ = native.evaluate(m, idx, cfg, g)
            res = {k: np.asarray(getattr(ep, k)) for k in _FIELDS}
    steps = res["steps"].astype(np.int64)
    return Scores(res["fitness"].astype(np.float64), res["fell"].astype(bool), res["nonfinite"].astype(bool),
                  steps, res["foot_steps"] / np.maximum(steps, 1), time.perf_counter() - t0)


def write_csv(out: str | Path | IO[str], s: Scores) -> None:
    """One row per genome (index, fitness, fell, steps, foot_share) to a path or an open text file.

    A path is written whole or not at all (:func:`~mjx_biped.storage.store.atomic_write`): where the file
    system refuses, a :class:`~mjx_biped.storage.runs.StorageError` names the file and the one there stays.
    """
    if isinstance(out, (str, Path)):
        from ..storage import store

        buf = io.StringIO(newline="")
        write_csv(buf, s)
        store.atomic_write(Path(out), buf.getvalue().encode())
        return
    w = csv.writer(out)
    w.writerow(["index", "fitness", "fell", "steps", "foot_share"])
    for i in range(len(s.fitness)):
        w.writerow([i, f"{s.fitness[i]:.9g}", int(s.fell[i]), int(s.steps[i]), f"{s.foot_share[i]:.6f}"])


def summary(s: Scores, cfg: ExperimentConfig, engine: str) -> str:
    f = s.fitness[np.isfinite(s.fitness)]
    stats = (f"median {np.median(f):.3f} m, mean {np.mean(f):.3f} m, best {np.max(f):.3f} m" if f.size
             else "no finite fitness")
    bodies = (f"own bodies: body genes {', '.join(cfg.morph.names)}" if cfg.morph.genes
              else f"legs x{cfg.body.leg_multiplier:g}")
    return (f"{len(s.fitness)} genomes on {cfg.body.morphology} ({bodies}), "
            f"{cfg.sim.lifetime:g} s, {engine} ({cfg.sim.friction_model}, joints {cfg.body.joint_compliance}): "
            f"{stats}; fell {int(s.fell.sum())}, non-finite {int(s.nonfinite.sum())}, "
            f"foot on the floor {100 * float(np.mean(s.foot_share)):.1f} % of steps; {s.seconds:.1f} s")
