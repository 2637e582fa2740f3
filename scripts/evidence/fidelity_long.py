"""Long evolution against long evolution, one body: the original program's GA runs and the project's.

    python scripts/evidence/fidelity_long.py --body bt --original DIR [DIR ...] [--project EXP [EXP ...]]
        [--at 4 10 20 30] [--note TEXT ...] --out results/fidelity/evolution-long-bt

DIR: a run of the original's GA driver (scripts/evidence/ode_ga_parallel.sh: walkers_gen{g}.txt, column 0
the fitness of each of the 150 walkers). EXP: an experiment of the project (its checkpoint's curves, one column
per run: best and population median per generation). Writes OUT.md (per generation the best and the
population median, median over runs, each side; MWU two-tailed and A12 = P(project > original) at the
generations of --at where both sides have them), OUT.json (every run's curves: the original's walkers files
need not be kept) and OUT.png. Runs counted on one side are independent: the original seeds from the clock,
started apart; the project's runs of one experiment are stacked runs of distinct keys.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu


CURVES = "curves.csv"  # generation,best,median of an original run: what is kept of its walkers files


def original_curves(d: Path) -> dict:
    """Best and median fitness per generation of one original GA run: from its walkers files, written to
    ``d/curves.csv`` (kept in the repository, the walkers files are not), or from that file alone."""
    gens = sorted(int(m.group(1)) for f in d.glob("walkers_gen*.txt") if (m := re.match(r"walkers_gen(\d+)", f.name)))
    if gens:
        fit = [np.loadtxt(d / f"walkers_gen{g}.txt", ndmin=2)[:, 0] for g in gens]
        best, median = [float(f.max()) for f in fit], [float(np.median(f)) for f in fit]
        (d / CURVES).write_text("generation,best,median\n" + "".join(
            f"{g},{b!r},{m!r}\n" for g, b, m in zip(gens, best, median)))
    else:
        rows = np.loadtxt(d / CURVES, delimiter=",", skiprows=1, ndmin=2)
        gens, best, median = rows[:, 0].astype(int).tolist(), rows[:, 1].tolist(), rows[:, 2].tolist()
    if gens != list(range(len(gens))):
        raise SystemExit(f"{d}: generations {gens[0]}..{gens[-1]} are not 0, 1, 2, ... without a gap")
    return {"source": str(d), "best": best, "median": median}


def project_curves(exp: Path) -> list[dict]:
    """Each run's best and median per generation, from an experiment's checkpoint (its curves array)."""
    with np.load(exp / "checkpoint.npz", allow_pickle=False) as z:
        c = z["curves"]  # (generations, runs, columns): generation, best, mean, median, ...
    return [{"source": f"{exp}/run_{r:03d}", "best": c[:, r, 1].tolist(), "median": c[:, r, 3].tolist()}
            for r in range(c.shape[1])]


def a12(x: np.ndarray, y: np.ndarray) -> float:
    gt = (x[:, None] > y[None, :]).sum() + 0.5 * (x[:, None] == y[None, :]).sum()
    return float(gt / (x.size * y.size))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--body", required=True)
    ap.add_argument("--original", nargs="+", required=True)
    ap.add_argument("--project", nargs="*", default=[])
    ap.add_argument("--at", nargs="*", type=int, default=[4, 10, 20, 30])
    ap.add_argument("--note", action="append", default=[])
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    out = Path(a.out)
    orig = [original_curves(Path(d)) for d in a.original]
    proj = [r for e in a.project for r in project_curves(Path(e))]
    n_o = min(len(r["best"]) for r in orig)
    n_p = min((len(r["best"]) for r in proj), default=0)
    lines = [f"# {a.body} over {n_o - 1} generations: the original's GA and the project's", "",
             f"`python {' '.join(sys.argv)}` ({datetime.datetime.now(datetime.timezone.utc):%Y-%m-%dT%H:%MZ})", ""]
    lines += [f"- {n}" for n in a.note] + ([""] if a.note else [])
    lines += [f"Original: {len(orig)} runs (generation 0 to {n_o - 1}); project: "
              + (f"{len(proj)} runs (0 to {n_p - 1})" if proj else "not run") + ". Population 150, 60 s. "
              "Medians over runs of each run's best, and of each run's population median.", "",
              "| generation | best, original | best, project | ratio | MWU p (A12) | population median, original | "
              "project | ratio | MWU p (A12) |", "|---|---|---|---|---|---|---|---|---|"]
    tests = {}
    for g in sorted(set(a.at) | {0}):
        if g >= n_o:
            continue
        ob, om = (np.array([r[k][g] for r in orig]) for k in ("best", "median"))
        cells = [f"{np.median(ob):.2f}"]
        if g < n_p:
            pb, pm = (np.array([r[k][g] for r in proj]) for k in ("best", "median"))
            tb = mannwhitneyu(pb, ob, alternative="two-sided", method="exact")
            tm = mannwhitneyu(pm, om, alternative="two-sided", method="exact")
            tests[g] = {"best_p": float(tb.pvalue), "best_a12": a12(pb, ob), "median_p": float(tm.pvalue),
                        "median_a12": a12(pm, om)}
            cells += [f"{np.median(pb):.2f}", f"{np.median(pb) / np.median(ob):.0%}",
                      f"{tb.pvalue:.3f} ({tests[g]['best_a12']:.2f})", f"{np.median(om):.2f}", f"{np.median(pm):.2f}",
                      f"{np.median(pm) / np.median(om):.0%}", f"{tm.pvalue:.3f} ({tests[g]['median_a12']:.2f})"]
        else:
            cells += ["—", "—", "—", f"{np.median(om):.2f}", "—", "—", "—"]
        lines.append(f"| {g} | " + " | ".join(cells) + " |")
    n1, n2 = len(proj) or 6, len(orig)  # the project's 6 runs planned where they are not run yet
    p_min = 2 / math.comb(n1 + n2, n1)  # two-tailed exact, complete separation
    lines += ["", f"With {n1} against {n2} runs the smallest two-tailed exact p is {p_min:.3g}"
              + (": the tests can show a consistent ordering, not a significant one." if p_min >= 0.05 else "."),
              "", "## Per run", ""]
    for side, rs in (("original", orig), ("project", proj)):
        for r in rs:
            lines.append(f"- {side} `{r['source']}`: best " + " ".join(f"{v:.2f}" for v in r["best"]))
    _plot(orig, proj, a.body, out.with_suffix(".png"))
    lines += ["", f"![{out.name}.png]({out.name}.png)", ""]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    out.with_suffix(".json").write_text(json.dumps({"command": " ".join(sys.argv), "body": a.body, "original": orig,
                                                    "project": proj, "tests": tests}, indent=1) + "\n")
    print("\n".join(lines))


def _plot(orig: list[dict], proj: list[dict], body: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key in ((a, "best"), (b, "median")):
        for i, r in enumerate(orig):
            ax.plot(r[key], color="tab:red", lw=1.6, label="original GA" if i == 0 else None)
        for i, r in enumerate(proj):
            ax.plot(r[key], color="tab:blue", lw=0.8, alpha=0.6, label="project" if i == 0 else None)
        ax.set_xlabel("generation")
        ax.set_ylabel(f"{key} fitness (m)" if key == "best" else "population median (m)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"{body}: the original's GA and the project's", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
