"""ode_rows judged by evolution (issue 47): def with ``body.joint_compliance = "ode_rows"`` against the default physics
and against the original program's own GA, generations 0 to 4 at population 150.

    python scripts/evidence/fidelity_ode_rows.py --arm DIR [--evolution results/fidelity/evolution.json] \\
        [--bench FILE.jsonl] [--note TEXT ...] --out results/fidelity/ode-rows-evolution

DIR: the ode_rows experiment (``scripts/gpu_run.sh fidelity-evolve --set body.joint_compliance=ode_rows``:
``fid-def/``, 6 runs of configs/def.toml with ``ga.preset = original``). The default arm and the original's runs
are evolution.json's counted def runs (the default arm: fid-def-warp, the same config seed, so the same
generation-0 populations: a paired design, which this compares as two independent samples, the conservative
reading). Per generation 0 and 4: the medians of the runs' bests and of their population medians, and two-sided
exact Mann-Whitney U with Vargha-Delaney A12 (P(ode_rows > other)). ``--bench``: bench records (``warp-ab``'s
jsonl) whose def rows at 3,000 worlds give the cost per step of ode_rows against the default on MJX-Warp.
Writes OUT.md and OUT.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fidelity_evolution import a12, project_runs  # noqa: E402

GENS = 4


def _compare(x: list[float], y: list[float]) -> dict:
    x, y = np.asarray(x, float), np.asarray(y, float)
    return {"median_arm": float(np.median(x)), "median_other": float(np.median(y)),
            "p": float(mannwhitneyu(x, y, alternative="two-sided", method="exact").pvalue), "a12": a12(x, y)}


def _step_costs(path: Path) -> dict:
    """ms per step of def at 3,000 worlds on MJX-Warp: the default and ode_rows (the last record of each)."""
    out = {}
    for line in path.read_text().splitlines():
        r = json.loads(line)
        if r.get("body") != "def" or r.get("batch") != 3000 or r.get("engine") != "mjx":
            continue
        phys = r.get("physics", {})
        if phys.get("impl") != "warp" or phys.get("step") not in ("warp", "warp-separate"):  # "warp": before warp_step
            continue
        out[phys.get("joint_compliance", "?")] = {"ms_per_step": r["latency_ms"], "device": r.get("device")}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--arm", required=True, type=Path, help="the ode_rows experiment directory")
    ap.add_argument("--evolution", type=Path, default=Path("results/fidelity/evolution.json"))
    ap.add_argument("--bench", type=Path, help="bench records with def at 3,000 worlds, default and ode_rows")
    ap.add_argument("--note", action="append", default=[])
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    cfg = json.loads((a.arm / "config.json").read_text())
    if cfg.get("body", {}).get("joint_compliance") != "ode_rows" or cfg.get("body", {}).get("morphology") != "def":
        raise SystemExit(f"{a.arm}: not a def experiment with body.joint_compliance = ode_rows")
    arm = project_runs(a.arm, GENS)
    ev = json.loads(a.evolution.read_text())
    others = {"default": [r for r in ev["project"]["def"] if r["counted"]],
              "original": [r for r in ev["original"]["def"] if r["counted"]]}
    rows = {}
    for name, runs in others.items():
        for g in (0, GENS):
            rows[f"best gen {g} vs {name}"] = _compare([r["best"][g] for r in arm], [r["best"][g] for r in runs])
        med = [r["median"] for r in runs if np.isfinite(r["median"])]
        rows[f"population median gen {GENS} vs {name}"] = _compare([r["median"] for r in arm], med)
    res = {"command": " ".join(sys.argv), "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="minutes"),
           "arm": str(a.arm), "runs": {"ode_rows": len(arm), **{k: len(v) for k, v in others.items()}},
           "comparisons": rows, "arm_runs": arm, "notes": a.note,
           "step_cost": _step_costs(a.bench) if a.bench else None}
    out = Path(a.out)
    out.with_suffix(".json").write_text(json.dumps(res, indent=1))
    lines = [f"# ode_rows judged by evolution: def, generations 0-{GENS}, population 150", "",
             f"`{res['command']}` ({res['date']})", "", *[f"- {n}" for n in a.note], "",
             f"Runs: ode_rows {len(arm)}, default {len(others['default'])} (evolution.json's counted def runs), "
             f"original {len(others['original'])}. Two-sided exact Mann-Whitney U; A12 = P(ode_rows > other).", "",
             "| comparison | ode_rows | other | p | A12 |", "|---|---|---|---|---|"]
    lines += [f"| {k} | {v['median_arm']:.2f} | {v['median_other']:.2f} | {v['p']:.3f} | {v['a12']:.2f} |"
              for k, v in rows.items()]
    if res["step_cost"]:
        lines += ["", "Cost per step on MJX-Warp, def at 3,000 worlds: " + ", ".join(
            f"{k} {v['ms_per_step']:.3f} ms ({v['device']})" for k, v in res["step_cost"].items())]
    lines += ["", "## Runs", ""] + [f"- `{r['source']}`: best " + " ".join(f"{b:.2f}" for b in r["best"])
                                     + f"; median {r['median']:.2f}" for r in arm]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(out.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
