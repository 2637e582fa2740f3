#!/usr/bin/env bash
# The paper's GA against evosax strategies at the same budget (docs/strategies.md):
# per body (def, sq) one sweep over ga.strategy, all strategies in one batched rollout, each point RUNS runs x
# POP walkers x GENS generations x LIFE s from the same seeds; the sweep's own analysis (exact two-tailed
# Mann-Whitney U and A12 of each strategy's winners against paper_ga's, the curves figure). Its outputs, less
# the point directories, and a README.md with the tables, versions and the command go to OUT.
#   scripts/strategies_compare.sh [RUNS POP GENS LIFE STRATEGIES WORK OUT]
# Defaults: 5 16 20 3 paper_ga,CMA_ES,Open_ES runs/strategies results/cpu/strategies (~15 min per body on a
# shared 2-core CPU; 5 x 32 x 20 x 5 s took 2 min per generation there); a second call resumes what a stop
# left. Full size on a GPU: docs/strategies.md.
set -euo pipefail
runs=${1:-5} pop=${2:-16} gens=${3:-20} life=${4:-3} strategies=${5:-paper_ga,CMA_ES,Open_ES}
work=${6:-runs/strategies} out=${7:-results/cpu/strategies}
root=$(cd "$(dirname "$0")/.." && pwd)
mb=${MJX_BIPED:-$root/.venv/bin/mjx-biped}
py=${PYTHON:-$root/.venv/bin/python}
mkdir -p "$work" "$out"
for body in def sq; do
  res=()
  [ -f "$work/$body/sweep.json" ] && res=(--resume)
  "$mb" sweep "configs/$body.toml" --grid ga.strategy="$strategies" --out "$work/$body" "${res[@]}" --runs "$runs" \
    --set ga.population="$pop" --set ga.generations="$gens" --set sim.lifetime="$life" 2>&1 | tee -a "$work/$body.log"
  mkdir -p "$out/$body"
  cp "$work/$body"/{sweep.json,sweep.csv,REPORT.md,parts.jsonl,sweep_lines.png,sweep_curves.png} "$out/$body/"
  cp "$work/$body.log" "$out/$body/sweep.log"
done
"$py" - "$work" "$out" "$runs" "$pop" "$gens" "$life" "$strategies" <<'PY'
import json, sys
from datetime import date
from math import comb
from pathlib import Path
from mjx_biped import config
from mjx_biped.evolution import strategies
work, out = Path(sys.argv[1]), Path(sys.argv[2])
runs, pop, gens, life, names = sys.argv[3:8]
v = next(m["versions"] for f in sorted((work / "def").glob("*/run_000/config.json"))
         if "evosax" in (m := json.loads(f.read_text()))["versions"])
wall = {b: sum(json.loads(l)["wall_s"] for l in (work / b / "parts.jsonl").read_text().splitlines()) for b in ("def", "sq")}
cfg = config.resolve(overrides={"ga.strategy": "CMA_ES"})
lines = [
    "# The paper's GA against evosax strategies: a small-scale CPU comparison", "",
    f"**Small scale, not the paper's**: {runs} runs x {pop} walkers x {gens} generations x {life} s lifetimes per "
    "strategy and body (the paper: 20 x 150 x 500 x 60 s). At this budget the ranking says which optimiser climbs "
    f"fastest from the same start, not which finds the best walkers; p-values of {runs} runs against {runs} are "
    f"coarse (the smallest two-tailed exact p is {2 / comb(2 * int(runs), int(runs)):.2g})."
    + (" Smaller than the issue's 5 x 32 x 20 x 5 s: at that size one generation took about 2 minutes on this "
       "shared CPU." if int(pop) * float(life) < 32 * 5 else ""), "",
    f"- Command: `scripts/strategies_compare.sh {runs} {pop} {gens} {life} {names}` "
    f"(per body: `mjx-biped sweep configs/BODY.toml --grid ga.strategy={names} --runs {runs} "
    f"--set ga.population={pop} --set ga.generations={gens} --set sim.lifetime={life}`)",
    f"- Date {date.today()}; device {v['device']} ({v['host']}, a 2-core CPU shared with other work); "
    f"wall time def {wall['def'] / 60:.1f} min, sq {wall['sq'] / 60:.1f} min (all strategies of a body in one rollout)",
    f"- Versions: python {v['python']}, jax {v['jax']}, mujoco {v['mujoco']}, evosax {v['evosax']}, "
    f"flax {v['flax']}, optax {v['optax']}",
    "- Same budget for every strategy: the same population, generations and seeds (run r of every strategy starts "
    "from the same first individual). An evosax strategy simulates all its individuals every generation; the paper "
    "GA its offspring, its 20 % elites keeping their outcome (its default), so it spends 80 % of the simulations.",
    f"- What is optimised: the paper GA every gene (its self-adaptive mutation rates included); an evosax strategy "
    f"the {len(strategies.genes(cfg))} weights the controllers read, the rest fixed at the run's first "
    f"individual's (module `mjx_biped.evolution.strategies`); evosax's defaults with `es.std_init = {cfg.es.std_init}`, "
    f"Open_ES with Adam at `es.learning_rate = {cfg.es.learning_rate}`.",
    f"- Step sizes: the paper GA mutates a gene by N(0, {cfg.ga.mutation_scale} x sigma), sigma starting at "
    f"{cfg.ga.init_sigma}: {cfg.ga.mutation_scale * cfg.ga.init_sigma:g}, {cfg.es.std_init / (cfg.ga.mutation_scale * cfg.ga.init_sigma):.0f}x "
    f"less than the strategies' initial {cfg.es.std_init}; over {gens} generations this compares step sizes as much as "
    "optimisers. The evosax strategies keep no elite, so their best-of-generation curves are not monotone; the "
    "winner rule (best of the last 10 % of generations) is the same for all.",
    "- Tests: exact two-tailed Mann-Whitney U of each strategy's winners against paper_ga's, A12 = P(strategy > "
    "paper_ga), as the sweep's REPORT.md (per body below) computes them; no correction for multiple tests.", ""]
for body in ("def", "sq"):
    meta = json.loads((out / body / "sweep.json").read_text())
    t = {r["point"]: r for r in meta["tests"]}
    lines += [f"## {body}", "", "| strategy | winner median (m) | mean | min | max | final best, mean over runs | U | p | A12 |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in meta["results"]:
        s = t.get(r["point"], {})
        cell = lambda k, f=".3f": format(s[k], f) if k in s else "–"
        lines.append(f"| {r['ga.strategy']}{' (baseline)' if r['point'] == meta['baseline'] else ''} | "
                     f"{r['winner_median']:.3f} | {r['winner_mean']:.3f} | {r['winner_min']:.3f} | "
                     f"{r['winner_max']:.3f} | {r['curve_final']:.3f} | {cell('U', 'g')} | {cell('p', '.4g')} | "
                     f"{cell('A12')} |")
    lines += ["", f"![{body}: mean best-of-generation fitness per strategy]({body}/sweep_curves.png)", "",
              f"Files: `{body}/REPORT.md` (the sweep's report), `{body}/sweep.csv`, `{body}/sweep.json`, "
              f"`{body}/sweep_lines.png` (winners' median and quartiles per strategy), `{body}/sweep.log`.", ""]
lines += ["## Full size on a GPU", "",
          "The same comparison at the paper's size (each config's own 20 runs x 150 x 500 generations x 60 s per "
          "strategy: 9,000 worlds per batched step for three strategies), in resumable shares of at most 9 minutes "
          "(exit code 3: run it again with `--resume` until it exits 0); then the same for `configs/sq.toml`:", "",
          "```bash", f"mjx-biped sweep configs/def.toml --grid ga.strategy={names} --out runs/strategies-def --max-minutes 9",
          f"mjx-biped sweep configs/def.toml --grid ga.strategy={names} --out runs/strategies-def --max-minutes 9 --resume",
          "```", ""]
(out / "README.md").write_text("\n".join(lines))
print(f"wrote {out / 'README.md'}")
PY
