"""Body and brain co-evolution study: conditions of one body against each other (scripts/morph_study.sh).

    python scripts/evidence/morph_study.py OUT COND [COND ...]

Reads OUT/COND (finished experiments), writes OUT/README.md (sizes, device and versions, the winners'
fitness per condition, exact two-tailed Mann-Whitney U and A12 for every pair, the winners' body genes)
and OUT/fitness.png, OUT/body-COND.png (each evolving condition's genes: the winners' and their course),
OUT/COND_best.xml (the MJCF of each condition's best winner's body, as `mjx-biped export-body` writes it), and
each condition's four best bodies side by side (`mjx-biped render --top 4`: OUT/COND/bodies.png) where OpenGL
is available.
"""

from __future__ import annotations

import itertools
import json
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from mjx_biped import runtime

runtime.configure(rendering=True)  # a headless OpenGL back-end (EGL, OSMesa) chosen before MuJoCo is imported

from mjx_biped.outputs import analysis  # noqa: E402
from mjx_biped.physics import body_genes  # noqa: E402
from mjx_biped.storage import runs, store  # noqa: E402

PAPER_SIZE = (20, 150, 500, 60.0)  # runs x walkers x generations x seconds (configs/def-morph.toml)


def main(out: Path, names: list[str]) -> None:
    conds = {}
    for n in names:
        d = out / n
        cfg = runs.read_config(d)
        winners = runs.read_winners(d)
        conds[n] = (cfg, winners, runs.read_curves(d))
    cfg0, _, _ = conds[names[0]]
    s = runs.read_summary(out / names[0])
    v = s.get("versions", {})
    full = (cfg0.runs, cfg0.ga.population, cfg0.ga.generations, cfg0.sim.lifetime) == PAPER_SIZE
    lines = ["# Body and brain co-evolution" + (" at the paper's size" if full else " on CPU (a small-scale study)"), "",
             f"Command: `{'SIZE=full ' if full else ''}scripts/morph_study.sh {out}` (then `python "
             f"scripts/evidence/morph_study.py {out} {' '.join(names)}`); written "
             f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC.", "",
             f"Size ({'the paper' if full else 'CPU-small, not the paper'}'s): {cfg0.runs} runs x {cfg0.ga.population} "
             f"walkers x {cfg0.ga.generations} generations x {cfg0.sim.lifetime:g} s per condition, the same seed "
             f"({cfg0.seed}) and GA (preset `{cfg0.ga.preset}`) in each; body `{cfg0.body.morphology}`; device "
             f"{v.get('device', '?')}; jax {v.get('jax', '?')}, mujoco {v.get('mujoco', '?')}; sim.matmul "
             f"`{cfg0.sim.matmul}`." + ("" if full else " The full-size run: `SIZE=full scripts/morph_study.sh "
                                        "results/paper-morph` on a GPU (20 x 150 x 500 x 60 s each)."), "",
             "| condition | body genes | winners: median | min | max |", "|---|---|---|---|---|"]
    fit = {}
    for n, (cfg, winners, _) in conds.items():
        f = np.array([w["fitness"] for w in winners])
        fit[n] = f
        genes = ", ".join(f"{g.name} [{g.lo:g}, {g.hi:g}]" for g in cfg.morph.genes) or "none"
        genes += " (frozen at the start values)" if cfg.morph.frozen else (f", init {cfg.morph.init}" if cfg.morph.genes else "")
        lines.append(f"| {n} | {genes} | {np.median(f):.3f} | {f.min():.3f} | {f.max():.3f} |")
    lines += ["", "## Mann-Whitney U (exact, two-tailed) of the winners' fitness", "",
              "| condition | against | n1, n2 | U | p | A12 |", "|---|---|---|---|---|---|"]
    tests = []
    for a, b in itertools.combinations(names, 2):
        r = analysis.two_tailed(fit[a], fit[b])
        tests.append({"condition": a, "against": b, **r})
        lines.append(f"| {a} | {b} | {r['n1']}, {r['n2']} | {r['U']:g} | {r['p']:.4g} | {r['A12']:.3f} |")
    lines += ["", "A12 = P(condition's winner > the other's). No correction for the comparisons."
              + ("" if full else " At this budget a difference between the conditions would have to be large to "
                 "show; none is claimed here."), ""]
    lines += ["## Each condition's best body", "", "| condition | run | fitness (m) | MJCF |", "|---|---|---|---|"]
    for n, (cfg, _, _) in conds.items():  # the best winner's body as a standalone MJCF (mjx-biped export-body)
        run_dir, winner = runs.best_winner(out / n)
        store.atomic_write(out / f"{n}_best.xml", body_genes.stored_mjcf(cfg, winner["body"]).encode())
        lines.append(f"| {n} | {run_dir.name} | {winner['fitness']:.3f} | [{n}_best.xml]({n}_best.xml) |")
    lines += [""]
    figs = {"fitness.png": _fitness_png(fit, {n: c[2] for n, c in conds.items()})}
    for n, (cfg, winners, _) in conds.items():
        if cfg.morph.genes and not cfg.morph.frozen:
            lines += [f"## Winners' body genes: {n}", ""] + analysis.body_genes_table(winners, cfg.morph.names) + [""]
            figs[f"body-{n}.png"] = analysis.body_genes_figure(
                {n: (np.array([[w["body_genes"][g] for g in cfg.morph.names] for w in winners]),
                     runs.read_body_curves(out / n, cfg.morph.names))}, cfg.morph.names)
    lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figs] + [""]
    from mjx_biped.outputs import render

    for n in names:  # each condition's four best winners side by side, on their own bodies (mjx-biped render DIR)
        try:
            render.bodies(out / n, top=4, at=1.0, log=lambda s: None)
            lines += [f"`{n}`: its four best winners, best first (`mjx-biped render {out / n} --top 4 --seconds 1`; "
                      "top: start pose, bottom: 1 s in)", "", f"![{n}/bodies.png]({n}/bodies.png)", ""]
        except render.RenderError as e:  # no OpenGL here: the figures above stand
            print(f"no bodies.png for {n}: {e}")
    for f, png in figs.items():
        (out / f).write_bytes(png)
    (out / "README.md").write_text("\n".join(lines))
    (out / "stats.json").write_text(json.dumps({"winners": {n: f.tolist() for n, f in fit.items()}, "tests": tests},
                                               indent=1))
    print("\n".join(lines))


def _fitness_png(fit: dict[str, np.ndarray], curves: dict[str, np.ndarray]) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    a.boxplot(list(fit.values()))
    a.set_xticks(range(1, len(fit) + 1), list(fit))
    for i, f in enumerate(fit.values()):
        a.plot(np.full(len(f), i + 1) + np.linspace(-0.1, 0.1, len(f)), f, "o", ms=3, alpha=0.6)
    a.set_ylabel("winner fitness (m)")
    a.grid(alpha=0.3)
    for n, c in curves.items():
        b.plot(np.arange(c.shape[1]), c.mean(0), label=n)
    b.set_xlabel("generation")
    b.set_ylabel("best fitness, mean of runs (m)")
    b.legend()
    b.grid(alpha=0.3)
    fig.tight_layout()
    return analysis._png(fig)


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:])
