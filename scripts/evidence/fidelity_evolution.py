"""Evolution against evolution: the project's GA against the original program's own GA, per body.

    python scripts/evidence/fidelity_evolution.py \\
        --project def=DIR[,DIR...] --project sq=DIR ... --original-ga def=GA_DIR ... \\
        [--reference-json tests/data/fidelity] [--long-original DIR ...] [--long-project results/paper/def] \\
        [--note TEXT ...] --out results/fidelity/evolution

Project side: experiments written by ``mjx-biped evolve`` (``run_XXX/curve.csv``: the best and the median
of each generation's population). Original side: runs of the original program's GA built by
``scripts/evidence/fidelity_def_program.sh`` (``BODY_R/walkers_gen{g}.txt``: every walker of generation g,
GA fitness first, best first), plus the best-per-generation curves of earlier runs kept in the reference
set's JSON (``meta.json``, ``lineages_BODY.json``: those have the last generation's median only where the
whole population was kept). Per body: every run's best of each generation and its generation-4 median
side by side, a two-sided exact Mann-Whitney U test of the generation-4 bests and of the medians, with
Vargha-Delaney A12 (P(project > original)); the ratio of the medians against the 20 % mark; and the first
generation where the medians of the bests part by more than 20 %.

``--long-original`` and ``--long-project`` add the long comparison (def to >= 115 generations): the
original's best per generation of each long run beside the project's runs (an experiment directory's
checkpoint curves) in one figure, ``OUT-long.png``.

Runs that share a generation-0 population count once (:func:`counted`): every run names its seed (the
project's: the experiment's ``seed`` and the run index; the original's: its clock seed's start time) and
its backend, and of runs with the same seed only the first of ``--prefer`` backends (default ``warp``, the
protocol's) is counted; the others are listed, marked, and enter no test. ``--rejudge OUT.json`` recomputes
OUT.md / .json / .png from an earlier OUT.json alone, ``--meta SOURCE=SEED,BACKEND`` naming the seed and
backend of an earlier file's project runs that lack them (their directories may be gone).

Writes OUT.md, OUT.json and OUT.png (and OUT-long.png).
"""

from __future__ import annotations

import argparse
import datetime
import json
import re
import sys
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu

BODIES = ("def", "sq", "bt")
MARK = 0.20


def a12(x: np.ndarray, y: np.ndarray) -> float:
    """Vargha-Delaney A12: P(X > Y) + P(X = Y) / 2."""
    gt = (x[:, None] > y[None, :]).sum() + 0.5 * (x[:, None] == y[None, :]).sum()
    return float(gt / (len(x) * len(y)))


def project_runs(exp: Path, gens: int) -> list[dict]:
    """Per run of an experiment: best and median of generations 0..gens (run_XXX/curve.csv)."""
    runs = []
    cfg = json.loads((exp / "config.json").read_text())
    backend = cfg.get("sim", {}).get("impl", "?")
    for d in sorted(exp.glob("run_*")):
        c = np.genfromtxt(d / "curve.csv", delimiter=",", names=True)
        if len(c) < gens + 1:
            raise SystemExit(f"{d}/curve.csv: {len(c)} generations, {gens + 1} needed")
        runs.append({"source": f"{exp.name}/{d.name}", "best": [float(v) for v in c["best"][: gens + 1]],
                     "median": float(c["median"][gens]), "seed": f"config seed {cfg['seed']}, run {int(d.name[4:])}",
                     "backend": backend})
    if not runs:
        raise SystemExit(f"{exp}: no run_* directories")
    return runs


def original_runs(ga: Path, body: str, gens: int) -> list[dict]:
    """Runs BODY_R of the original GA with every generation's walkers written (walkers_gen{g}.txt)."""
    runs = []
    for d in sorted(ga.glob(f"{body}_*"), key=lambda p: int(p.name.split("_")[-1])):
        files = [d / f"walkers_gen{g}.txt" for g in range(gens + 1)]
        if not all(f.exists() for f in files):
            print(f"[fidelity_evolution] {d}: generation {gens} not reached, left out", file=sys.stderr)
            continue
        fit = [np.loadtxt(f, ndmin=2)[:, 0] for f in files]
        start = d / "start_epoch.txt"
        runs.append({"source": f"{ga.name}/{d.name}", "best": [float(f.max()) for f in fit],
                     "median": float(np.median(fit[gens])), "population": int(len(fit[gens])),
                     "seed": f"clock, started {start.read_text().strip()}" if start.exists() else f"clock ({ga.name}/{d.name})",
                     "backend": "ode"})
    return runs


def reference_runs(ref: Path, body: str, gens: int) -> list[dict]:
    """Earlier runs of the original GA kept in the reference set's JSON (best per generation)."""
    runs = []
    meta = json.loads((ref / "meta.json").read_text())["bodies"].get(body, {})
    sources = [("meta.json", meta.get("ga_runs", {}))]
    lin = ref / f"lineages_{body}.json"
    if lin.exists():
        sources.append((lin.name, json.loads(lin.read_text())["ga_runs"]))
    for name, ga_runs in sources:
        for r, v in ga_runs.items():
            best = v["best_per_generation"][: gens + 1]
            if len(best) == gens + 1:
                runs.append({"source": f"{name} run {r}", "best": best,
                             "median": v.get("last_generation_median", float("nan")),
                             "seed": f"clock ({name} run {r})", "backend": "ode"})
    return runs


def long_curves_original(dirs: list[Path]) -> list[np.ndarray]:
    out = []
    for d in dirs:
        gens = sorted(int(m.group(1)) for f in d.glob("walkers_gen*.txt") if (m := re.match(r"walkers_gen(\d+)", f.name)))
        out.append(np.array([np.loadtxt(d / f"walkers_gen{g}.txt", ndmin=2)[:, 0].max() for g in gens]))
    return out


def long_curves_project(exp: Path) -> np.ndarray:
    """(generations, runs) best per generation from an experiment's checkpoint (its curves array)."""
    with np.load(exp / "checkpoint.npz", allow_pickle=False) as z:
        c = z["curves"]  # (generations, runs, columns): generation, best, mean, median, ...
    return c[:, :, 1]


def counted(runs: list[dict], prefer: tuple[str, ...] = ("warp",)) -> list[dict]:
    """One run per generation-0 population: of runs with the same seed, the first whose backend comes first
    in ``prefer`` (then in the order given). Marks each run's ``counted``; raises if a run names no seed, or if
    two counted runs share their generation-0 best (a seed named wrongly)."""
    rank = {b: i for i, b in enumerate(prefer)}
    keep: dict[str, dict] = {}
    for r in runs:
        if not r.get("seed"):
            raise SystemExit(f"{r['source']}: names no seed, so it cannot be told apart (give --meta)")
        best = keep.get(r["seed"])
        if best is None or rank.get(r["backend"], len(rank)) < rank.get(best["backend"], len(rank)):
            keep[r["seed"]] = r
    for r in runs:
        r["counted"] = keep[r["seed"]] is r
    out = [r for r in runs if r["counted"]]
    g0 = [round(r["best"][0], 6) for r in out]
    if len(set(g0)) < len(g0):
        raise SystemExit("two counted runs share their generation-0 best: " + ", ".join(
            r["source"] for r in out if g0.count(round(r["best"][0], 6)) > 1))
    return out


def first_parting(proj: list[dict], orig: list[dict], gens: int) -> int | None:
    for g in range(1, gens + 1):
        p, o = np.median([r["best"][g] for r in proj]), np.median([r["best"][g] for r in orig])
        if o > 0 and abs(p / o - 1) > MARK:
            return g
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--project", action="append", default=[], help="BODY=DIR[,DIR...] (experiments)")
    ap.add_argument("--original-ga", action="append", default=[], help="BODY=GA_DIR (holds BODY_R/)")
    ap.add_argument("--reference-json", default="", help="the reference set's folder (meta.json, lineages_*.json)")
    ap.add_argument("--generations", type=int, default=4)
    ap.add_argument("--long-original", nargs="*", default=[])
    ap.add_argument("--long-project", default="")
    ap.add_argument("--note", action="append", default=[], help="a line for the report (device, wall times)")
    ap.add_argument("--prefer", nargs="+", default=["warp"], help="backends to count first among same-seed runs")
    ap.add_argument("--rejudge", default="", help="an earlier OUT.json: recompute from its runs alone")
    ap.add_argument("--meta", action="append", default=[],
                    help="SOURCE_DIR=SEED,BACKEND for an earlier file's project runs that name no seed")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    gens, out = a.generations, Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if a.rejudge:
        old = json.loads(Path(a.rejudge).read_text())
        meta = dict(m.split("=", 1) for m in a.meta)
        for runs in old["project"].values():
            for r in runs:
                src = r["source"].split("/")[0]
                if not r.get("seed") and src in meta:
                    seed, r["backend"] = meta[src].split(",")
                    r["seed"] = f"config seed {seed}, run {int(r['source'].split('_')[-1])}"
        for runs in old["original"].values():
            for r in runs:
                r.setdefault("seed", f"clock ({r['source']})")
                r.setdefault("backend", "ode")
        old_lines = Path(a.rejudge).with_suffix(".md").read_text().splitlines()
        head = old_lines[:next(i for i, ln in enumerate(old_lines) if ln.startswith("Both GAs"))]
        notes = [ln[2:] for ln in head if ln.startswith("- ")] + a.note
        write(out, old["generations"], old["project"], old["original"], old.get("long", {}), notes,
              tuple(a.prefer), old_lines if old["long"] else None)
        return

    project: dict[str, list[dict]] = {}
    for spec in a.project:
        body, dirs = spec.split("=", 1)
        for d in dirs.split(","):
            project.setdefault(body, []).extend(project_runs(Path(d), gens))
    original: dict[str, list[dict]] = {}
    for spec in a.original_ga:
        body, d = spec.split("=", 1)
        original.setdefault(body, []).extend(original_runs(Path(d), body, gens))
    if a.reference_json:  # runs kept there that are not also given as GA directories (same curve)
        for body in BODIES:
            have = {tuple(np.round(r["best"], 4)) for r in original.get(body, [])}
            original.setdefault(body, []).extend(r for r in reference_runs(Path(a.reference_json), body, gens)
                                                 if tuple(np.round(r["best"], 4)) not in have)

    long = {}
    if a.long_original and a.long_project:
        lo = long_curves_original([Path(d) for d in a.long_original])
        lp = long_curves_project(Path(a.long_project))
        plot_long(lo, lp, out.parent / f"{out.name}-long.png", a.long_project)
        n = min(min(len(c) for c in lo), lp.shape[0]) - 1
        long = {"generation": n, "original_best": [float(c[n]) for c in lo], "project_best_median": float(np.median(lp[n])),
                "project_best_range": [float(lp[n].min()), float(lp[n].max())],
                "original_curves": [c.tolist() for c in lo], "project": a.long_project, "project_runs": int(lp.shape[1])}
    write(out, gens, project, original, long, a.note, tuple(a.prefer))


def write(out: Path, gens: int, project: dict, original: dict, long: dict, notes: list[str],
          prefer: tuple[str, ...], old_lines: list[str] | None = None) -> None:
    """OUT.md, OUT.json and OUT.png from every run's record, each generation-0 population counted once."""
    results = {}
    lines = ["# Evolution against evolution: the project's GA and the original's, generation 0 + 4", "",
             f"`python {' '.join(sys.argv)}` ({datetime.datetime.now(datetime.timezone.utc):%Y-%m-%dT%H:%M}Z)", ""]
    lines += [f"- {n}" for n in notes] + ([""] if notes else [])
    lines += ["Runs that share a generation-0 population (the same seed on two backends) count once: of each "
              f"such pair the {'/'.join(prefer)} run; the others are listed below, marked *not counted*.", ""]
    lines += ["Both GAs: population 150, 60 s lifetimes, generation 0 then 4 generations; the project's with "
              "`ga.preset=original`. A12 = P(project > original). Medians of the 6+ runs per side; mark: within "
              f"{MARK:.0%}.", "",
              "| body | runs here / there | gen-4 best, median here | there | ratio | MWU p (A12) | "
              "gen-4 population median, here | there | ratio | MWU p (A12) | first generation parting > 20 % |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for body in BODIES:
        if not project.get(body) or not original.get(body):
            continue
        p, o = counted(project[body], prefer), counted(original[body], prefer)
        pb, ob = np.array([r["best"][gens] for r in p]), np.array([r["best"][gens] for r in o])
        pm = np.array([r["median"] for r in p])
        om = np.array([r["median"] for r in o if np.isfinite(r["median"])])
        tb = mannwhitneyu(pb, ob, alternative="two-sided", method="exact")
        row = {"runs_project": len(p), "runs_original": len(o), "best_project": pb.tolist(), "best_original": ob.tolist(),
               "best_ratio": float(np.median(pb) / np.median(ob)), "best_p": float(tb.pvalue), "best_a12": a12(pb, ob),
               "median_project": pm.tolist(), "median_original": om.tolist(), "first_parting": first_parting(p, o, gens)}
        cell_m = "— | — | — |"
        if len(om) >= 2:
            tm = mannwhitneyu(pm, om, alternative="two-sided", method="exact")
            row.update(median_ratio=float(np.median(pm) / np.median(om)), median_p=float(tm.pvalue), median_a12=a12(pm, om))
            mark = "" if abs(row["median_ratio"] - 1) <= MARK else " ✗"
            cell_m = (f"{np.median(om):.2f} ({len(om)} runs) | {row['median_ratio']:.0%}{mark} | "
                      f"{tm.pvalue:.3f} ({row['median_a12']:.2f}) |")
        results[body] = row
        mark = "" if abs(row["best_ratio"] - 1) <= MARK else " ✗"
        lines.append(f"| {body} | {len(p)} / {len(o)} | {np.median(pb):.2f} | {np.median(ob):.2f} | "
                     f"{row['best_ratio']:.0%}{mark} | {tb.pvalue:.3f} ({row['best_a12']:.2f}) | {np.median(pm):.2f} | {cell_m} "
                     f"{row['first_parting'] if row['first_parting'] is not None else 'none'} |")
    lines += ["", "## Per run: best of each generation, and the generation-4 population's median", ""]
    for body in BODIES:
        for side, runs in (("here", project.get(body, [])), ("original", original.get(body, []))):
            for r in runs:
                med = f"{r['median']:.2f}" if np.isfinite(r["median"]) else "—"
                lines.append(f"- {body} {side} `{r['source']}` ({r['backend']}; {r['seed']}"
                             + ("" if r.get("counted", True) else "; *not counted*: its seed's run is counted above")
                             + f"): best {' '.join(f'{v:.2f}' for v in r['best'])}; median {med}")
    plot({b: [r for r in v if r.get("counted", True)] for b, v in project.items()},
         {b: [r for r in v if r.get("counted", True)] for b, v in original.items()}, gens, out.with_suffix(".png"))
    if long:
        n, lo = long["generation"], long["original_best"]
        if old_lines:  # the earlier file's own section, its runs' directories gone
            lines += [""] + old_lines[next(i for i, ln in enumerate(old_lines) if ln.startswith("## def over")):]
        else:
            lines += ["", f"## def over {n} generations", "",
                      f"Original def GA ({len(lo)} runs): best at generation {n} " + ", ".join(f"{v:.2f}" for v in lo)
                      + f"; the project's `{long['project']}` ({long['project_runs']} runs): median "
                      f"{long['project_best_median']:.2f} ({long['project_best_range'][0]:.2f}-"
                      f"{long['project_best_range'][1]:.2f}). Figure: `{out.name}-long.png`."]
    out.with_suffix(".json").write_text(json.dumps({"command": " ".join(sys.argv), "generations": gens, "bodies": results,
                                                    "project": project, "original": original, "long": long}, indent=1) + "\n")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:14 + len(notes)]))


def plot(project: dict, original: dict, gens: int, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    bodies = [b for b in BODIES if project.get(b) and original.get(b)]
    fig, axes = plt.subplots(1, len(bodies), figsize=(4.2 * len(bodies), 3.6), squeeze=False)
    x = np.arange(gens + 1)
    for ax, body in zip(axes[0], bodies):
        for side, runs, col in (("here", project[body], "tab:blue"), ("original", original[body], "tab:red")):
            for i, r in enumerate(runs):
                ax.plot(x, r["best"], color=col, alpha=0.35, lw=1, label=None)
            ax.plot(x, np.median([r["best"] for r in runs], axis=0), color=col, lw=2.5,
                    label=f"{side}: median of {len(runs)} runs' best")
            meds = [r["median"] for r in runs if np.isfinite(r["median"])]
            ax.scatter([gens + 0.15 if side == "here" else gens + 0.3] * len(meds), meds, color=col, marker="x", s=18)
        ax.set_title(f"{body}: best per generation (x: gen-4 medians)")
        ax.set_xlabel("generation")
        ax.set_ylabel("distance (m)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_long(orig: list[np.ndarray], proj: np.ndarray, path: Path, label: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    for j in range(proj.shape[1]):
        ax.plot(proj[:, j], color="tab:blue", alpha=0.3, lw=1)
    ax.plot(np.median(proj, axis=1), color="tab:blue", lw=2.5, label=f"here ({label}, {proj.shape[1]} runs): median")
    for i, c in enumerate(orig):
        ax.plot(c, color="tab:red", lw=1.8, label="original def GA" if i == 0 else None)
    ax.set_xlabel("generation")
    ax.set_ylabel("best distance (m)")
    ax.set_title("def: best per generation, the project's runs and the original GA's")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
