"""The round-2 table of issue 27 (results/fidelity/round2.md) from the judges' cached cells.

    python scripts/evidence/fidelity_round2.py [--cells results/fidelity/cells] [--out results/fidelity/round2.md]

Per (body, model) cell of scripts/evidence/fidelity_judge.py (native MuJoCo, 60 s, the reference set): the
evolved walkers kept (>= 75 % of their original distance) beside the original's own figure with its
start height 1 um up, the median against the original's, the foot share, and the Spearman correlations
with the original (all walkers / evolved) beside the original's 1 um floor; then the per-lineage table
of scripts/evidence/fidelity_lineage_judge.py (results/fidelity/lineages.md) is referred to.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from fidelity_judge import MODELS  # noqa: E402

ORDER = ("before", "after", "stop", "geom", "geom_stop", "geom_welds_stop", "faithful")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cells", default=str(ROOT / "results" / "fidelity" / "cells"))
    p.add_argument("--data", default=str(ROOT / "tests" / "data" / "fidelity"))
    p.add_argument("--out", default=str(ROOT / "results" / "fidelity" / "round2.md"))
    a = p.parse_args()
    rows = ["| body | model | choices (beyond issue 19's) | keep (original 1 um) | median (original) | foot share (original) "
            "| rho all / evolved (floor) |", "|---|---|---|---|---|---|---|"]
    for body in ("sq", "bt"):
        ref = np.load(Path(a.data) / f"{body}.npz")
        o, ev = ref["fitness"], ref["evolved"].astype(bool)
        keep_o = np.mean(ref["fitness_startz"][ev] >= 0.75 * o[ev])
        floor = (spearmanr(o, ref["fitness_startz"])[0], spearmanr(o[ev], ref["fitness_startz"][ev])[0])
        for model in ORDER:
            cell = Path(a.cells) / f"{body}_{model}_native_60s.json"
            if not cell.exists():
                continue
            d = json.loads(cell.read_text())
            f, foot = np.asarray(d["fitness"]), np.asarray(d["foot_share"])
            extra = {k: v for k, v in MODELS[model].items() if k not in ("sim.friction_model",)}
            names = ", ".join(f"{k.split('.')[1]}={v}" for k, v in extra.items())
            keep = 100 * np.mean(f[ev] >= 0.75 * o[ev])
            feet = f"{np.mean(foot[ev]):.2f} ({np.mean(ref['foot_share'][ev]):.2f})"
            rho = f"{spearmanr(f, o)[0]:.3f} / {spearmanr(f[ev], o[ev])[0]:.3f} ({floor[0]:.3f} / {floor[1]:.3f})"
            rows.append(f"| {body} | {model} | {names} | {keep:.0f} % ({100 * keep_o:.0f} %) | "
                        f"{np.median(f[ev]):.2f} m ({np.median(o[ev]):.2f}) | {feet} | {rho} |")
    text = ("# Physics fidelity, round 2 (issue 27): native MuJoCo, 60 s, the reference set\n\n"
            f"`python scripts/evidence/fidelity_round2.py` ({datetime.date.today().isoformat()}), from the cells of "
            "`scripts/evidence/fidelity_judge.py --engines native --models MODEL --bodies BODY`. keep = evolved walkers keeping "
            ">= 75 % of their original distance; rho = Spearman with the original's fitness. Per lineage (a third "
            "run of the original GA per body, and the reference set's two runs): `lineages.md`.\n\n" + "\n".join(rows) + "\n")
    Path(a.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
