"""More lineages for the fidelity reference set (issue 27): runs of the original GA, their best walkers
evaluated by the original program.

    python scripts/evidence/fidelity_lineages.py --body sq --ga GA_DIR --runs 3 4 ... --harness ODE/harness2_sqbase \
        --startz-harness ODE-STARTZ/harness_sqbase [--top 20] [--out tests/data/fidelity/lineages_sq.npz]

GA_DIR/BODY_R holds run R of the original program's own GA (its main unmodified, population 150,
generation 0 + 4; built and run as scripts/evidence/fidelity_reference.sh does: ``walkers.txt`` = the last
generation's GA fitness and 114 genes per walker, best first; the program's SEED_fitness.csv). Per run,
the TOP best distinct genomes of the last generation are evaluated by the original program (the
harness: 60 s, x per second, foot and sphere shares) and by the same program with its start height
moved up by 1 micrometre (its own chaos floor, per walker). Written: genomes, run, ga_fitness,
fitness, steps, fell, x, foot_share, sphere_share, fitness_startz, and per run the GA's own numbers
(the whole last generation's fitness: best and median; best per generation; seed; start epoch).
Only genomes and the original's outputs are written, never its code.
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
    p.add_argument("--body", required=True, choices=("sq", "bt"))
    p.add_argument("--ga", required=True)
    p.add_argument("--runs", type=int, nargs="+", required=True)
    p.add_argument("--harness", required=True)
    p.add_argument("--startz-harness", required=True)
    p.add_argument("--top", type=int, default=20)
    p.add_argument("--out", default="")
    a = p.parse_args()
    out = Path(a.out or Path(__file__).resolve().parents[2] / "tests" / "data" / "fidelity" / f"lineages_{a.body}.npz")
    rows, run_ids, ga_runs = [], [], {}
    for r in a.runs:
        w = _walkers(Path(a.ga) / f"{a.body}_{r}")
        best = distinct_best(w, a.top)
        rows.append(best)
        run_ids += [r] * len(best)
        ga_runs[str(r)] = {**_run_meta(Path(a.ga) / f"{a.body}_{r}"), "last_generation_best": float(w[0, 0]),
                           "last_generation_median": float(np.median(w[:, 0])), "population": int(len(w))}
    sel = np.concatenate(rows)
    genomes = sel[:, 1:]
    assert genomes.shape[1] == GENES
    ref = evaluate(a.harness, genomes)
    z = evaluate(a.startz_harness, genomes)
    np.savez_compressed(out, genomes=genomes, run=np.array(run_ids, np.int16), ga_fitness=sel[:, 0],
                        fitness_startz=z["fitness"], **ref)
    meta = out.with_suffix(".json")
    meta.write_text(json.dumps({"made_by": "scripts/evidence/fidelity_lineages.py " + " ".join(sys.argv[1:]),
                                "body": a.body, "top_per_run": a.top, "ga_runs": ga_runs}, indent=1) + "\n")
    keep = z["fitness"] >= 0.75 * ref["fitness"]
    print(f"{out}: {len(genomes)} walkers of runs {a.runs}; original median {np.median(ref['fitness']):.2f} m, "
          f"1 um floor keeps {keep.sum()} of {len(keep)}")


if __name__ == "__main__":
    main()
