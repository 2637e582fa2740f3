"""Judge the physics models lineage by lineage against the original program (issue 27).

    python scripts/evidence/fidelity_lineage_judge.py [--models default faithful] [--engines native mjx]
        [--bodies def sq bt] [--data tests/data/fidelity] [--out results/fidelity]

Lineages: runs 1 and 2 of the reference set (``{body}.npz``: the 20 best of each run's 30) and every run
of ``lineages_{body}.npz`` (scripts/evidence/fidelity_lineages.py), each the 20 best distinct walkers of
generation 4 of one run of the original GA. Cells (body, model, engine) are scored with
``mjx_biped.outputs.score`` and cached in OUT/cells/ (as scripts/evidence/fidelity_judge.py's; the reference set's own
cells are shared). def has no reference set (its original is scripts/evidence/fidelity_def_program.sh's): its
lineages are those of ``lineages_def.npz`` only, and its pairs mark is left out. Marks: >= 85 % of a
lineage's walkers (>= 90 % pooled) keep >= 75 % of their original distance (beside it the original's own
figure with its start height moved by 1 um); the lineage's median within 20 % of the original's; >= 95 %
of (evolved, random) pairs in the original's order (random: the reference set's 40); foot share within 10
points. Writes OUT/lineages.md and OUT/lineages.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from fidelity_judge import BODIES, MODELS, cell, scored  # noqa: E402


def lineages(body: str, data: Path) -> dict[str, dict[str, np.ndarray]]:
    """Per lineage: genomes, the original's fitness, its 1-um fitness, foot share (the reference set's
    runs 1, 2 and the further runs)."""
    out = {}
    ref = np.load(data / f"{body}.npz") if (data / f"{body}.npz").exists() else {"run": np.zeros(0)}
    for r in (1, 2) if len(ref["run"]) else ():
        idx = np.flatnonzero(ref["run"] == r)
        idx = idx[np.argsort(-ref["ga_fitness"][idx], kind="stable")][:20]
        out[f"{r}"] = {"index": idx, "genomes": ref["genomes"][idx], "fitness": ref["fitness"][idx],
                       "fitness_startz": ref["fitness_startz"][idx], "foot_share": ref["foot_share"][idx]}
    more = data / f"lineages_{body}.npz"
    if more.exists():
        m = np.load(more)
        for r in np.unique(m["run"]):
            k = m["run"] == r
            out[f"{r}"] = {"genomes": m["genomes"][k], "fitness": m["fitness"][k],
                           "fitness_startz": m["fitness_startz"][k], "foot_share": m["foot_share"][k]}
    return out


KEEP_LINEAGE, KEEP_POOLED, MEDIAN = 0.85, 0.90, 0.20


def marks(fit: np.ndarray, foot: np.ndarray, lin: dict, random_fit: np.ndarray | None, pooled: bool = False) -> dict:
    o = lin["fitness"]
    keep = float(np.mean(fit >= 0.75 * o))
    pairs = float(np.mean(fit[:, None] > random_fit[None, :])) if random_fit is not None else float("nan")
    ratio = float(np.median(fit) / np.median(o))
    return {"n": int(len(o)), "keep75": keep, "keep75_original_1um": float(np.mean(lin["fitness_startz"] >= 0.75 * o)),
            "median": float(np.median(fit)), "median_original": float(np.median(o)), "median_ratio": ratio,
            "pairs_in_order": pairs, "foot_share": float(np.mean(foot)), "foot_share_original": float(np.mean(lin["foot_share"])),
            "ok": {"keep75": keep >= (KEEP_POOLED if pooled else KEEP_LINEAGE), "median": abs(ratio - 1) <= MEDIAN,
                   "pairs": random_fit is None or pairs >= 0.95,
                   "foot": abs(float(np.mean(foot)) - float(np.mean(lin["foot_share"]))) <= 0.10}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", nargs="+", default=["default"], choices=sorted(MODELS))
    p.add_argument("--engines", nargs="+", default=["native"], choices=("mjx", "native"))
    p.add_argument("--bodies", nargs="+", default=["def", *BODIES], choices=("def", *BODIES))
    p.add_argument("--data", default=str(ROOT / "tests" / "data" / "fidelity"))
    p.add_argument("--out", default=str(ROOT / "results" / "fidelity"))
    a = p.parse_args()
    data, out = Path(a.data), Path(a.out)
    cells = out / "cells"
    res = []
    for body in a.bodies:
        has_ref = (data / f"{body}.npz").exists()
        lins = lineages(body, data)
        for model in a.models:
            for engine in a.engines:
                random_fit = None
                if has_ref:
                    ev = np.load(data / f"{body}.npz")["evolved"].astype(bool)
                    main_cell = cell(body, model, engine, 60.0, data, cells)
                    f_main = np.asarray(main_cell["fitness"])
                    foot_main = np.asarray(main_cell["foot_share"])
                    random_fit = f_main[~ev]
                pooled_fit, pooled_foot, pooled = [], [], {"fitness": [], "fitness_startz": [], "foot_share": []}
                for name, lin in lins.items():
                    if "index" in lin:
                        fit, foot = f_main[lin["index"]], foot_main[lin["index"]]
                    else:
                        c = scored(cells / f"{body}_lineage{name}_{model}_{engine}_60s.json", body, model, engine,
                                   60.0, lambda lin=lin: lin["genomes"])
                        fit, foot = np.asarray(c["fitness"]), np.asarray(c["foot_share"])
                    res.append({"body": body, "model": model, "engine": engine, "lineage": name,
                                **marks(fit, foot, lin, random_fit)})
                    pooled_fit.append(fit)
                    pooled_foot.append(foot)
                    for k in pooled:
                        pooled[k].append(lin[k])
                lin_all = {k: np.concatenate(v) for k, v in pooled.items()}
                res.append({"body": body, "model": model, "engine": engine, "lineage": "pooled",
                            **marks(np.concatenate(pooled_fit), np.concatenate(pooled_foot), lin_all, random_fit,
                                    pooled=True)})
    x = lambda ok: "" if ok else " ✗"  # noqa: E731
    cmd = " ".join(["scripts/evidence/fidelity_lineage_judge.py", *sys.argv[1:]])
    lines = [f"# Fidelity per lineage (60 s)\n\n`python {cmd}` "
             f"({datetime.datetime.now().isoformat(timespec='seconds')}); models as in scripts/evidence/fidelity_judge.py. "
             "✗ = mark missed. keep = walkers keeping >= 75 % of their original distance (mark 85 % per lineage, "
             "90 % pooled); beside it the original's own with its start height moved by 1 um; median mark: within 20 %; "
             "pairs: evolved above the reference set's random walkers (none for def).\n",
             "| body | model | engine | lineage | walkers | keep (original 1 um) | median (original) | pairs in order | "
             "foot share (original) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in res:
        ok = r["ok"]
        lines.append(f"| {r['body']} | {r['model']} | {r['engine']} | {r['lineage']} | {r['n']} | "
                     f"{100 * r['keep75']:.0f} %{x(ok['keep75'])} ({100 * r['keep75_original_1um']:.0f} %) | "
                     f"{r['median']:.2f} m{x(ok['median'])} ({r['median_original']:.2f}) | "
                     + (f"{100 * r['pairs_in_order']:.1f} %{x(ok['pairs'])} | " if np.isfinite(r["pairs_in_order"]) else "— | ")
                     + f"{r['foot_share']:.2f}{x(ok['foot'])} ({r['foot_share_original']:.2f}) |")
    out.mkdir(parents=True, exist_ok=True)
    (out / "lineages.md").write_text("\n".join(lines) + "\n")
    (out / "lineages.json").write_text(json.dumps({"command": " ".join(sys.argv), "rows": res}, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
