"""More lineages for the fidelity reference set (issue 27): runs of the original GA, their best walkers
evaluated by the original program.

    python scripts/evidence/fidelity_lineages.py --body sq --ga GA_DIR --runs 3 4 ... --harness ODE/harness2_sqbase \
        --startz-harness ODE-STARTZ/harness_sqbase [--top 20] [--out tests/data/fidelity/lineages_sq.npz] \
        [--generation 4] [--as-runs 7 8 ...] [--append]

GA_DIR/BODY_R holds run R of the original program's own GA (its main unmodified, population 150,
generation 0 + 4; built and run as scripts/evidence/fidelity_reference.sh does: ``walkers.txt`` = the last
generation's GA fitness and 114 genes per walker, best first; the program's SEED_fitness.csv). Per run,
the TOP best distinct genomes of the last generation are evaluated by the original program (the
harness: 60 s, x per second, foot and sphere shares) and by the same program with its start height
moved up by 1 micrometre (its own chaos floor, per walker). Written: genomes, run, ga_fitness,
fitness, steps, fell, x, foot_share, sphere_share, fitness_startz, and per run the GA's own numbers
(the whole last generation's fitness: best and median; best per generation; seed; start epoch).
Only genomes and the original's outputs are written, never its code.

``--generation G`` reads generation G's walkers (``walkers_gen{G}.txt``, written by the GA drivers of
scripts/evidence/fidelity_def_program.sh, which also builds def's harnesses) instead of ``walkers.txt``, so a
longer run gives its generation-4 lineage too; ``--as-runs`` stores the runs under other numbers, and
``--append`` adds them to the set already in OUT (runs already there are refused).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fidelity_pack import GENES, _harness, _run_meta, _walkers  # noqa: E402


def distinct_best(walkers: np.ndarray, top: int) -> np.ndarray:
    """The first ``top`` rows with distinct genomes (walkers best first; elites repeat)."""
    seen, keep = set(), []
    for i, row in enumerate(walkers):
        key = row[1:].tobytes()
        if key not in seen:
            seen.add(key)
            keep.append(i)
        if len(keep) == top:
            break
    return walkers[keep]


def evaluate(harness: str, genomes: np.ndarray) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        g, out = Path(tmp) / "g.txt", Path(tmp) / "out.txt"
        np.savetxt(g, genomes, fmt="%.17g")
        subprocess.run([harness, str(g), str(out)], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return _harness(out, len(genomes))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--body", required=True, choices=("def", "sq", "bt"))
    p.add_argument("--ga", required=True)
    p.add_argument("--runs", type=int, nargs="+", required=True)
    p.add_argument("--harness", required=True)
    p.add_argument("--startz-harness", required=True)
    p.add_argument("--top", type=int, default=20)
    p.add_argument("--out", default="")
    p.add_argument("--generation", type=int, help="read walkers_gen{G}.txt (default: walkers.txt)")
    p.add_argument("--as-runs", type=int, nargs="+", help="store the runs under these numbers")
    p.add_argument("--append", action="store_true", help="add to the runs already in OUT")
    a = p.parse_args()
    ids = a.as_runs or a.runs
    if len(ids) != len(a.runs):
        raise SystemExit("--as-runs: one number per --runs entry")
    out = Path(a.out or Path(__file__).resolve().parents[2] / "tests" / "data" / "fidelity" / f"lineages_{a.body}.npz")
    rows, run_ids, ga_runs = [], [], {}
    for r, rid in zip(a.runs, ids):
        d = Path(a.ga) / f"{a.body}_{r}"
        w = _walkers(d, a.generation)
        best = distinct_best(w, a.top)
        rows.append(best)
        run_ids += [rid] * len(best)
        meta = _run_meta(d)
        if a.generation is not None:  # every generation's walkers: the best of each up to G
            meta["best_per_generation"] = [float(_walkers(d, g)[0, 0]) for g in range(a.generation + 1)]
            meta["generation"] = a.generation
        ga_runs[str(rid)] = {**meta, "last_generation_best": float(w[0, 0]),
                             "last_generation_median": float(np.median(w[:, 0])), "population": int(len(w))}
    sel = np.concatenate(rows)
    genomes = sel[:, 1:]
    assert genomes.shape[1] == GENES
    ref = evaluate(a.harness, genomes)
    z = evaluate(a.startz_harness, genomes)
    new = dict(genomes=genomes, run=np.array(run_ids, np.int16), ga_fitness=sel[:, 0], fitness_startz=z["fitness"], **ref)
    meta = out.with_suffix(".json")
    made_by = ["scripts/evidence/fidelity_lineages.py " + " ".join(sys.argv[1:])]
    if a.append and out.exists():
        old_meta = json.loads(meta.read_text())
        if clash := sorted(set(ga_runs) & set(old_meta["ga_runs"])):
            raise SystemExit(f"{out}: runs {', '.join(clash)} are there already (--as-runs renumbers)")
        with np.load(out) as old:
            if set(old.files) != set(new):
                raise SystemExit(f"{out}: its arrays {sorted(old.files)} differ from these {sorted(new)}")
            new = {k: np.concatenate([old[k], new[k]]) for k in new}
        ga_runs = {**old_meta["ga_runs"], **ga_runs}
        prev = old_meta["made_by"]
        made_by = (prev if isinstance(prev, list) else [prev]) + made_by
    np.savez_compressed(out, **new)
    meta.write_text(json.dumps({"made_by": made_by if len(made_by) > 1 else made_by[0], "body": a.body,
                                "top_per_run": a.top, "ga_runs": ga_runs}, indent=1) + "\n")
    genomes, ref, z = new["genomes"], {k: new[k] for k in ref}, {"fitness": new["fitness_startz"]}
    keep = z["fitness"] >= 0.75 * ref["fitness"]
    print(f"{out}: {len(genomes)} walkers of runs {sorted(ga_runs, key=int)}; original median {np.median(ref['fitness']):.2f} m, "
          f"1 um floor keeps {keep.sum()} of {len(keep)}")


if __name__ == "__main__":
    main()
