"""How long bodies stay apart: body diversity and the winners' fitness against the body genes' initial
mutation rate (morph.init_sigma), from one compiled sweep.

    python scripts/evidence/morph_diversity.py SWEEP_DIR OUT_DIR

SWEEP_DIR: a finished ``mjx-biped sweep`` over morph.init_sigma (and any other axes; each point's runs write body.csv:
every gene's population mean and sd per generation). Writes OUT_DIR/diversity.json (per point: the spread per
generation, the winners' fitness, the test against the sweep's baseline) and OUT_DIR/diversity.png; prints the
table for the README. Spread: the population's sd of each gene over its range (hi - lo), averaged over genes
and runs (a population uniform in the ranges: 0.289).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from mjx_biped.outputs import analysis
from mjx_biped.storage import runs
from mjx_biped.studies import sweep

MARKS = (0, 5, 10, 15, 20)


def spread_of(point: Path) -> np.ndarray:
    """(generations,) the spread of one point: each gene's sd over its range, mean over genes and runs."""
    cfg = runs.read_config(point)
    curves = runs.read_body_curves(point, cfg.morph.names)  # (R, G, columns of runs.body_columns)
    sd = curves[..., runs.BODY_STATS.index("sd"):-1:len(runs.BODY_STATS)]  # (R, G, K), the genes in name order
    width = np.array([g.hi - g.lo for g in cfg.morph.genes])
    return np.mean(sd / width, axis=(0, 2))


def main(src: Path, out: Path) -> None:
    meta = sweep.read_sweep(src)
    base = meta.get("baseline")
    keys = [a["key"] for a in meta["grid"]]
    pts = []
    for pt, d in zip(meta["points"], sweep.point_dirs(meta)):
        fit = np.array([w["fitness"] for w in runs.read_winners(src / d)])
        pts.append({"name": pt["name"], "values": pt["values"], "spread": spread_of(src / d).round(5).tolist(),
                    "winners": fit.round(4).tolist()})
    ref = next((p for p in pts if p["name"] == base), pts[0])  # the sweep's baseline point (its name)
    for p in pts:
        p["test"] = None if p is ref else analysis.two_tailed(np.array(p["winners"]), np.array(ref["winners"]))
    cfg = runs.read_config(src / sweep.point_dirs(meta)[0])
    v = runs.read_summary(src / sweep.point_dirs(meta)[0]).get("versions", {})
    out.mkdir(parents=True, exist_ok=True)
    (out / "diversity.json").write_text(json.dumps(
        {"sweep": str(src), "baseline": ref["name"], "size": {"runs": cfg.runs, "population": cfg.ga.population,
         "generations": cfg.ga.generations, "lifetime": cfg.sim.lifetime, "genes": list(cfg.morph.names)},
         "versions": v, "points": pts}, indent=1))
    cols = " | ".join(f"spread g{g}" for g in MARKS)
    print(f"| {' | '.join(k.split('.')[-1] for k in keys)} | {cols} | winners median | min | max | "
          f"against {ref['name']}: U, p (two-tailed), A12 |")
    print("|" + "---|" * (len(keys) + len(MARKS) + 4))
    for p in pts:
        s = p["spread"]
        t = p["test"]
        f = np.array(p["winners"])
        vs = "baseline" if t is None else f"{t['U']:g}, {t['p']:.3g}, {t['A12']:.2f}"
        vals = " | ".join(f"{p['values'][k]:g}" for k in keys)
        print(f"| {vals} | "
              f"{' | '.join(f'{s[g]:.3f}' if g < len(s) else '' for g in MARKS)} | "
              f"{np.median(f):.3f} | {f.min():.3f} | {f.max():.3f} | {vs} |")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    sig = sorted({p["values"][keys[0]] for p in pts})
    colors = dict(zip(sig, plt.cm.viridis(np.linspace(0, 0.85, len(sig)))))
    styles = dict(zip(sorted({p["values"][keys[1]] for p in pts}), ("-", "--", ":", "-."))) if len(keys) > 1 else {}
    for p in pts:
        ls = styles[p["values"][keys[1]]] if styles else "-"
        a.plot(p["spread"], color=colors[p["values"][keys[0]]], ls=ls, label=p["name"])
    a.set_xlabel("generation")
    a.set_ylabel("body spread: sd / range, mean over genes and runs")
    a.set_yscale("log")
    a.legend(fontsize=7)
    b.boxplot([p["winners"] for p in pts], tick_labels=[p["name"].replace(",", "\n") for p in pts])
    b.tick_params(axis="x", labelsize=7)
    b.set_ylabel("winner fitness (m along +x)")
    fig.suptitle(f"def, {len(cfg.morph.genes)} body genes, {cfg.runs} runs x {cfg.ga.population} x "
                 f"{cfg.ga.generations} generations x {cfg.sim.lifetime:g} s per point")
    fig.tight_layout()
    fig.savefig(out / "diversity.png", dpi=110)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
