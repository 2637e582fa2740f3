"""Are the paper protocol's stored winners' distances reproducible elsewhere, and if not, is it chaos?

`mjx-biped render` replays a condition's best winner in native MuJoCo (float64); for sq-r and bt-r the replay
went 36.4 and 97.7 m where MJX-Warp on the GPU recorded 93.2 and 133.7 m (results/gpu/attempts.md, session 25),
while sq's and bt's replays matched to 0.1-2 %. Either the leg-gene bodies are simulated differently in the replay
(a bug), or the gaits are chaotic and a rounding-sized difference grows into another trajectory. This script tells
them apart: every winner of each finished condition is evaluated on this machine's MJX-JAX (float32) from its
own start and from ``--trials - 1`` starts whose joint angles are moved by N(0, ``--noise``) rad (1e-6: far below
any physical meaning; robustness.fall_rate, the ``evaluate`` command), and replayed in native MuJoCo (float64).
Chaos predicts a spread of the perturbed distances that covers the stored and the replayed ones; a bug predicts
a replay outside that spread for the leg-gene conditions only.

    python scripts/evidence/winners_chaos.py --exp results/paper --conditions def,sq,sq-r,bt,bt-r \\
        --out results/fidelity/paper-winners-chaos

On a GPU (``scripts/gpu_run.sh winners-eval``, beside the lanes) ``--impl warp --no-native`` re-evaluates them on the
evolution's own MJX-Warp, and ``--set sim.matmul=float32`` without its TF32 controller products: whether the stored
distances are reproducible where they were made, or the best draws of a chaotic, non-deterministic evaluation.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _copy_condition(src: Path, dest: Path, sets: dict) -> None:
    """The files a fall-rate evaluation reads (configs and winners), not the populations or curves; ``sets``
    (dotted config keys) written into the copies' run configs."""
    from mjx_biped import config

    dest.mkdir(parents=True)
    for f in ("config.json", "summary.json"):
        if (src / f).exists():
            shutil.copy2(src / f, dest / f)
    for run in sorted(src.glob("run_*")):
        (dest / run.name).mkdir()
        shutil.copy2(run / "winner.json", dest / run.name / "winner.json")
        rec = json.loads((run / "config.json").read_text())
        if sets:
            rec["config"] = config.resolve(rec["config"], sets).to_dict()
        (dest / run.name / "config.json").write_text(json.dumps(rec, indent=2))


def condition(src: Path, trials: int, noise: float, work: Path, log, impl: str = "jax", native_too: bool = True,
              sets: dict | None = None) -> list[dict]:
    from mjx_biped.outputs import robustness
    from mjx_biped.physics import body_genes, native
    from mjx_biped.storage import runs

    tmp = work / src.name
    _copy_condition(src, tmp, sets or {})
    t0 = time.time()
    robustness.fall_rate(tmp, trials, noise, seed=0, impl=impl, log=lambda s: None)
    t_mjx = time.time() - t0
    rows = []
    t0 = time.time()
    for run in runs.finished_runs(tmp):
        cfg, w = runs.read_run(run)
        res = json.loads((run / "fall_rate.json").read_text())
        nat = None
        if native_too:
            m, idx = body_genes.stored_model(cfg, w["body"], run=int(w.get("run", 0)))
            nat = native.replay(m, idx, cfg, np.asarray(w["genome"], np.float32))
        rows.append({"condition": src.name, "run": run.name, "stored": float(w["fitness"]),
                     "body": [float(b) for b in w["body"]] if cfg.body.leg_gene or cfg.morph.genes else [],
                     "impl": res["impl"], "sets": sets or {},
                     "lifetime": cfg.sim.lifetime,
                     "mjx": res["fitness_per_trial"][0], "mjx_perturbed": res["fitness_per_trial"][1:],
                     "native": nat.fitness if nat else None, "native_fell": nat.fell if nat else None})
    log(f"{src.name}: {len(rows)} winners, {res['impl']} {trials} trials each in {t_mjx:.0f} s"
        + (f", native replays in {time.time() - t0:.0f} s" if native_too else ""))
    return rows


def summarise(rows: list[dict]) -> dict:
    """Per condition: how far each evaluation lies from the stored distance, and whether the spread of the
    perturbed starts (and the same start) covers it."""
    out = {}
    for name in dict.fromkeys(r["condition"] for r in rows):
        rs = [r for r in rows if r["condition"] == name]
        near = lambda a, b: abs(a - b) <= 0.1 * max(abs(b), 1e-9)
        spread = [(min(r["mjx_perturbed"] + [r["mjx"]]), max(r["mjx_perturbed"] + [r["mjx"]])) for r in rs]
        s = {"winners": len(rs), "impl": rs[0]["impl"], "sets": rs[0]["sets"],
             "stored_median": float(np.median([r["stored"] for r in rs])),
             "mjx_median": float(np.median([r["mjx"] for r in rs])),
             "perturbed_median": float(np.median([np.median(r["mjx_perturbed"]) for r in rs])),
             "mjx_within_10pc_of_stored": sum(near(r["mjx"], r["stored"]) for r in rs),
             "stored_in_spread": sum(lo <= r["stored"] <= hi for r, (lo, hi) in zip(rs, spread)),
             "stored_above_spread": sum(r["stored"] > hi for r, (_, hi) in zip(rs, spread)),
             "spread_relative_median": float(np.median([(hi - lo) / max(abs(r["stored"]), 1e-9)
                                                        for r, (lo, hi) in zip(rs, spread)]))}
        if all(r["native"] is not None for r in rs):
            s.update({"native_median": float(np.median([r["native"] for r in rs])),
                      "native_within_10pc_of_stored": sum(near(r["native"], r["stored"]) for r in rs),
                      "native_in_spread": sum(lo <= r["native"] <= hi for r, (lo, hi) in zip(rs, spread))})
        out[name] = s
    return out


def markdown(summary: dict, rows: list[dict], header: str) -> str:
    native = all("native_median" in s for s in summary.values())
    lines = [header, "",
             "| condition | winners | stored median (the evolution's) | same start, median | perturbed starts, "
             "median of medians | same start within 10 % of stored | stored inside the starts' spread | stored above "
             "it | spread / stored (median) |" + (" native f64 median | native within 10 % of stored | native inside "
             "the spread |" if native else ""),
             "|---|---|---|---|---|---|---|---|---|" + ("---|---|---|" if native else "")]
    for name, s in summary.items():
        n = s["winners"]
        line = (f"| {name} | {n} | {s['stored_median']:.1f} m | {s['mjx_median']:.1f} m | {s['perturbed_median']:.1f} m | "
                f"{s['mjx_within_10pc_of_stored']}/{n} | {s['stored_in_spread']}/{n} | {s['stored_above_spread']}/{n} | "
                f"{s['spread_relative_median']:.2f} |")
        if native:
            line += (f" {s['native_median']:.1f} m | {s['native_within_10pc_of_stored']}/{n} | "
                     f"{s['native_in_spread']}/{n} |")
        lines.append(line)
    lines += ["", "Per winner (m): stored, the same start, the perturbed starts' min-max" + (", native" if native else "")
              + ":", "", "| condition | run | body | stored | same start | starts' min-max |" + (" native |" if native
                                                                                                 else ""),
              "|---|---|---|---|---|---|" + ("---|" if native else "")]
    for r in rows:
        p = r["mjx_perturbed"] + [r["mjx"]]
        body = " ".join(f"{b:.3f}" for b in r["body"]) or "-"
        line = f"| {r['condition']} | {r['run']} | {body} | {r['stored']:.2f} | {r['mjx']:.2f} | {min(p):.2f}-{max(p):.2f} |"
        if native:
            line += f" {r['native']:.2f}{' (fell)' if r['native_fell'] else ''} |"
        lines.append(line)
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--exp", type=Path, default=Path("results/paper"))
    ap.add_argument("--conditions", default="def,sq,sq-r,bt,bt-r")
    ap.add_argument("--trials", type=int, default=9, help="starts per winner, the first unperturbed")
    ap.add_argument("--noise", type=float, default=1e-6, help="s.d. of the start joint angles' noise, rad")
    ap.add_argument("--impl", default="jax", choices=("jax", "warp"), help="the MJX implementation to evaluate on")
    ap.add_argument("--no-native", dest="native", action="store_false", help="no native MuJoCo replays")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="a config field changed in the copies' run configs (e.g. sim.matmul=float32)")
    ap.add_argument("--out", type=Path, required=True, help="OUT.json and OUT.md")
    args = ap.parse_args(argv)
    from mjx_biped import config, runtime

    sets = dict(config.parse_override(kv) for kv in args.sets)
    runtime.configure()
    import jax
    import mujoco

    rows = []
    with tempfile.TemporaryDirectory() as work:
        for name in args.conditions.split(","):
            rows += condition(args.exp / name, args.trials, args.noise, Path(work) / str(len(rows)),
                              log=lambda s: print(s, flush=True), impl=args.impl, native_too=args.native, sets=sets)
            args.out.with_suffix(".json").write_text(json.dumps({"rows": rows}, indent=1) + "\n")
    summary = summarise(rows)
    cmd = "python " + " ".join([sys.argv[0], *(argv or sys.argv[1:])])
    what = {"jax": "MJX-JAX", "warp": "MJX-Warp"}[args.impl] + (" and native MuJoCo" if args.native else "")
    header = (f"# The protocol's winners re-evaluated: {what} against the stored distances\n\n"
              f"{datetime.date.today()}, {platform.node() or 'this machine'} ({jax.default_backend()}: "
              f"{jax.devices()[0].device_kind}), jax {jax.__version__}, MuJoCo {mujoco.__version__}"
              + (f", {', '.join(f'{k} = {v}' for k, v in sets.items())}" if sets else "")
              + f"; {args.trials} starts per winner (the first unperturbed, the others with joint noise "
              f"{args.noise:g} rad), {rows[0]['lifetime']:g} s each.\n\n`{cmd}`")
    args.out.with_suffix(".json").write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(markdown(summary, rows, header))
    print(markdown(summary, [], header).split("\n\nPer winner")[0], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
