"""Every run of the original program's own GA that results/fidelity keeps, as one reference-curves file
(mjx_biped.storage.reference) that ``mjx-biped analyze results/paper --beside FILE`` sets beside the
protocol's runs.

    python scripts/evidence/original_ga_curves.py [--fidelity results/fidelity] [--out results/fidelity/original-ga.json]

Per body: the counted original runs of ``evolution.json`` (generations 0-4), the two long def runs of its
``long`` record (to generation 115), and every long run ``ode-long-BODY/BODY_R/curves.csv`` (bt and sq, to
generation 30; scripts/evidence/fidelity_long.py writes those files). A short run that is the start of a long
one (the long def runs' first five generations are in evolution.json too) counts once, as the long run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from fidelity_long import original_curves  # noqa: E402
from mjx_biped.storage import reference  # noqa: E402

BODIES = ("def", "sq", "bt")
LABEL = "the original program's own GA"
SOURCE = ("The authors' C++/ODE programs (benjack795/solomon-reimp) with their own GA: population 150, 60 s, the "
          "code's GA (15 % elitism, uniform crossover, initial mutation rate ~0.025, its quirks), each run seeded from "
          "the clock; built and run headless by scripts/evidence/fidelity_def_program.sh and ode_ga_parallel.sh. "
          "Runs: results/fidelity/evolution.json (generations 0-4, and def's two long runs to generation 115) and "
          "results/fidelity/ode-long-BODY/ (to generation 30), gathered by scripts/evidence/original_ga_curves.py.")


def gather(fid: Path) -> dict[str, list[reference.Run]]:
    """Body -> the original's runs (best of each generation), long runs first, no run twice."""
    ev = json.loads((fid / "evolution.json").read_text())
    out: dict[str, list[reference.Run]] = {b: [] for b in BODIES}
    long = ev.get("long") or {}
    for i, c in enumerate(long.get("original_curves", [])):
        out["def"].append(reference.Run(f"evolution.json long run {i + 1}", tuple(map(float, c))))
    for b in BODIES:
        for d in sorted((fid / f"ode-long-{b}").glob(f"{b}_*"), key=lambda p: int(p.name.rsplit("_", 1)[1])):
            if (d / "curves.csv").is_file():
                out[b].append(reference.Run(f"ode-long-{b}/{d.name}", tuple(original_curves(d)["best"])))
        for r in ev["original"].get(b, []):
            if not r.get("counted", True):
                continue
            best = tuple(map(float, r["best"]))
            if any(run.best[:len(best)] == best for run in out[b]):
                continue  # the start of a long run already counted
            out[b].append(reference.Run(f"evolution.json {r['source']}", best))
    return {b: runs for b, runs in out.items() if runs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fidelity", default="results/fidelity")
    ap.add_argument("--out", default="results/fidelity/original-ga.json")
    a = ap.parse_args()
    runs = gather(Path(a.fidelity))
    reference.write(a.out, reference.Reference(LABEL, SOURCE, {b: tuple(r) for b, r in runs.items()}))
    for b, r in runs.items():
        print(f"{b}: {len(r)} runs, to generation {max(len(x.best) for x in r) - 1} "
              f"({sum(len(x.best) > 30 for x in r)} reach generation 30)")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
