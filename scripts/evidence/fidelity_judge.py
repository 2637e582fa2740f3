"""Judge the project's physics against the original program on the fidelity reference set (issue 19).

    python scripts/evidence/fidelity_judge.py [--models before after implicit] [--engines mjx native]
        [--lifetime 60] [--data tests/data/fidelity] [--out results/fidelity]

Every (body, model, engine) cell scores the reference walkers with ``mjx_biped.outputs.score`` and is cached
in OUT/cells/ (a stopped run continues; delete a cell to redo it). Then OUT/fidelity.md (the table)
and OUT/fidelity.json (the figures, the command, date and versions) are written. The marks, against
the original program's own numbers (tests/data/fidelity, scripts/evidence/fidelity_reference.sh):
- median distance of the evolved walkers within 25 % of the original's;
- >= 95 % of (evolved, random) pairs in the original's order;
- foot-on-floor share of the evolved walkers within 10 points of the original's;
- Spearman correlation with the original's fitness over all reference walkers at or above the
  original's own chaos floor (its fitness with the start height moved by 1 micrometre).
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

# The physics models compared: "before" is the model the project had, "after" the faithful default.
AFTER = {"sim.friction_model": "ode_slip", "body.joint_compliance": "ode"}
GEOM = {"body.start_height": "literal", "body.leg_geometry": "code"}
MODELS = {
    "before": {"sim.friction_model": "coulomb", "body.joint_compliance": "rigid"},
    "after": {"sim.friction_model": "ode_slip", "body.joint_compliance": "ode"},
    "implicit": {"sim.friction_model": "ode_slip_implicit", "body.joint_compliance": "ode"},
    "after_literal": {"sim.friction_model": "ode_slip", "body.joint_compliance": "ode", "body.start_height": "literal"},
    "slip_rigid": {"sim.friction_model": "ode_slip", "body.joint_compliance": "rigid"},
    "coulomb_ode": {"sim.friction_model": "coulomb", "body.joint_compliance": "ode"},
    "stop": {**AFTER, "controller.at_stop": "ode"},
    # Issue 27's candidates, on the original's own geometry ("geom": its start height and raised left leg).
    "geom": {**AFTER, **GEOM},
    "geom_welds": {**AFTER, **GEOM, "body.welds": "ode"},
    "geom_stop": {**AFTER, **GEOM, "controller.at_stop": "ode"},
    "geom_welds_stop": {**AFTER, **GEOM, "body.welds": "ode", "controller.at_stop": "ode"},
    # ... and ODE's one solve: the dampers in the mass matrix, each hinge's own compliance.
    "faithful": {**AFTER, **GEOM, "body.welds": "ode", "controller.at_stop": "ode", "sim.dampers": "solver",
                 "body.joint_compliance": "ode_each"},
    "geom_stop_solver": {**AFTER, **GEOM, "controller.at_stop": "ode", "sim.dampers": "solver",
                         "body.joint_compliance": "ode_each"},
}
# Each model names every physics choice it was measured with: the fields it leaves out are the ones
# that existed before issue 27 (controller.at_stop was "servo" then, "ode" is today's default).
MODELS = {k: {"controller.at_stop": "servo", **v} for k, v in MODELS.items()}
# The defaults as they are today (no overrides): what `mjx-biped score` uses.
MODELS["default"] = {}
# ... with the hip-block welds' roll and yaw rows too (body.welds = "ode_3d"), alone and in the faithful set.
MODELS["default_3d"] = {"body.welds": "ode_3d"}
MODELS["faithful_3d"] = {**MODELS["faithful"], "body.welds": "ode_3d", "controller.at_stop": "ode"}
# ... with every hinge's five locked rows as ODE's soft rows in the solver (body.joint_compliance = "ode_rows").
MODELS["default_rows"] = {"body.joint_compliance": "ode_rows"}
MODELS["default_rows_welds"] = {"body.joint_compliance": "ode_rows", "body.welds": "ode"}
BODIES = ("sq", "bt")


def metrics(ref: dict, fit: np.ndarray, foot: np.ndarray) -> dict:
    """The issue's four marks for one body: project fitness ``fit`` and foot share ``foot`` against
    the original's (``ref``: a reference .npz)."""
    from scipy.stats import spearmanr

    ev = ref["evolved"].astype(bool)
    o = ref["fitness"]
    med_o, med_p = float(np.median(o[ev])), float(np.median(fit[ev]))
    # Pairs (evolved i, random j): the project orders them as the original does.
    so = np.sign(o[ev][:, None] - o[~ev][None, :])
    sp = np.sign(fit[ev][:, None] - fit[~ev][None, :])
    pairs = float(np.mean(so == sp))
    foot_o, foot_p = float(np.mean(ref["foot_share"][ev])), float(np.mean(foot[ev]))
    rho = float(spearmanr(o, fit)[0])
    rho_ev = float(spearmanr(o[ev], fit[ev])[0])
    floor = float(spearmanr(o, ref["fitness_startz"])[0])
    floor_ev = float(spearmanr(o[ev], ref["fitness_startz"][ev])[0])
    return {
        "median_evolved": med_p, "median_evolved_original": med_o, "median_ratio": med_p / med_o,
        "median_ok": abs(med_p / med_o - 1) <= 0.25,
        "pairs_in_order": pairs, "pairs_ok": pairs >= 0.95,
        "foot_share_evolved": foot_p, "foot_share_evolved_original": foot_o,
        "foot_ok": abs(foot_p - foot_o) <= 0.10,
        "spearman_all": rho, "chaos_floor_all": floor, "spearman_ok": rho >= floor,
        "spearman_evolved": rho_ev, "chaos_floor_evolved": floor_ev,
        "median_random": float(np.median(fit[~ev])), "median_random_original": float(np.median(o[~ev])),
        "fell": int(np.sum(np.asarray(fit) == -np.inf)),
    }


def cell(body: str, model: str, engine: str, lifetime: float, data: Path, cells: Path) -> dict:
    """The reference set's walkers under one model (cached in CELLS)."""
    return scored(cells / f"{body}_{model}_{engine}_{lifetime:g}s.json", body, model, engine, lifetime,
                  lambda: np.load(data / f"{body}.npz")["genomes"])


def scored(path: Path, body: str, model: str, engine: str, lifetime: float, genomes) -> dict:
    """``genomes()`` scored by ``mjx_biped.outputs.score`` under one model, cached as JSON at ``path``."""
    if path.exists():
        return json.loads(path.read_text())
    from mjx_biped import config
    from mjx_biped.outputs import score

    cfg = config.resolve(overrides={"body.morphology": body, "sim.lifetime": lifetime, **MODELS[model]})
    s = score.score(cfg, np.asarray(genomes(), np.float32), engine)
    res = {"body": body, "model": model, "engine": engine, "lifetime": lifetime, "overrides": MODELS[model],
           "seconds": s.seconds, "fitness": s.fitness.tolist(), "foot_share": s.foot_share.tolist(),
           "fell": s.fell.tolist(), "nonfinite": s.nonfinite.tolist()}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res) + "\n")
    print(f"{path.name}: {s.seconds:.0f} s", flush=True)
    return res


def own_floor(body: str, lifetime: float, data: Path, cells: Path) -> dict:
    """The project's own 1-micrometre floor: the `after` model natively, start height + 1 um."""
    path = cells / f"{body}_after_native_startz_{lifetime:g}s.json"
    if path.exists():
        return json.loads(path.read_text())
    from mjx_biped import config
    from mjx_biped.physics import model, native

    ref = np.load(data / f"{body}.npz")
    cfg = config.resolve(overrides={"body.morphology": body, "sim.lifetime": lifetime, **MODELS["after"]})
    m, idx = model.build(cfg)
    q0 = m.qpos0.copy()
    q0[2] += 1e-6
    ep, _ = native.evaluate(m, idx, cfg, ref["genomes"].astype(np.float32), qpos0=q0)
    res = {"body": body, "fitness": ep.fitness.tolist()}
    path.write_text(json.dumps(res) + "\n")
    return res


def floors(body: str, ref: dict, cells: dict, own: dict | None) -> dict:
    """Spearman correlations that bound what any model in another engine can reach (all, evolved)."""
    from scipy.stats import spearmanr

    ev = ref["evolved"].astype(bool)

    def rho(a, b):
        a, b = np.asarray(a), np.asarray(b)
        return [float(spearmanr(a, b)[0]), float(spearmanr(a[ev], b[ev])[0])]

    out = {"original, start height + 1 um": rho(ref["fitness"], ref["fitness_startz"]),
           "original on double-precision ODE": rho(ref["fitness"], ref["fitness_double"])}
    if ("after", "mjx") in cells and ("after", "native") in cells:
        out["project after: MJX vs native"] = rho(cells[("after", "mjx")], cells[("after", "native")])
    if own is not None and ("after", "native") in cells:
        out["project after native, start height + 1 um"] = rho(cells[("after", "native")], own["fitness"])
    return out


def table(rows: list[dict]) -> str:
    head = ("| body | model | engine | median evolved (original) | ratio | pairs in order | foot share evolved "
            "(original) | Spearman all (floor) | Spearman evolved (floor) | marks |")
    out = [head, "|" + "---|" * 10]
    for r in rows:
        m = r["metrics"]
        marks = sum([m["median_ok"], m["pairs_ok"], m["foot_ok"], m["spearman_ok"]])
        flag = lambda ok: "" if ok else " ✗"
        out.append(
            f"| {r['body']} | {r['model']} | {r['engine']} | {m['median_evolved']:.2f} m ({m['median_evolved_original']:.2f})"
            f"{flag(m['median_ok'])} | {m['median_ratio']:.2f} | {100 * m['pairs_in_order']:.1f} %{flag(m['pairs_ok'])} | "
            f"{m['foot_share_evolved']:.2f} ({m['foot_share_evolved_original']:.2f}){flag(m['foot_ok'])} | "
            f"{m['spearman_all']:.3f} ({m['chaos_floor_all']:.3f}){flag(m['spearman_ok'])} | "
            f"{m['spearman_evolved']:.3f} ({m['chaos_floor_evolved']:.3f}) | {marks}/4 |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", nargs="+", default=["before", "after", "implicit"], choices=sorted(MODELS))
    p.add_argument("--engines", nargs="+", default=["mjx", "native"], choices=("mjx", "native"))
    p.add_argument("--bodies", nargs="+", default=list(BODIES), choices=BODIES)
    p.add_argument("--lifetime", type=float, default=60.0)
    p.add_argument("--data", default=str(ROOT / "tests" / "data" / "fidelity"))
    p.add_argument("--out", default=str(ROOT / "results" / "fidelity"))
    p.add_argument("--own-floor", action="store_true", help="also the project's own 1-um floor (native `after`)")
    a = p.parse_args()
    from mjx_biped import runtime

    runtime.configure()
    data, out = Path(a.data), Path(a.out)
    rows, bounds = [], {}
    for body in a.bodies:
        ref = np.load(data / f"{body}.npz")
        fits = {}
        for model in a.models:
            for engine in a.engines:
                c = cell(body, model, engine, a.lifetime, data, out / "cells")
                fits[(model, engine)] = c["fitness"]
                rows.append({**{k: c[k] for k in ("body", "model", "engine", "lifetime", "overrides", "seconds")},
                             "metrics": metrics(ref, np.array(c["fitness"]), np.array(c["foot_share"]))})
        own = own_floor(body, a.lifetime, data, out / "cells") if a.own_floor else None
        bounds[body] = floors(body, ref, fits, own)
    from mjx_biped import runtime as rt

    meta = json.loads((data / "meta.json").read_text())
    doc = {"command": "python scripts/evidence/fidelity_judge.py " + " ".join(sys.argv[1:]),
           "date": datetime.datetime.now().isoformat(timespec="seconds"), "versions": rt.versions(),
           "reference": {"data": str(Path(a.data).resolve().relative_to(ROOT))
                         if Path(a.data).resolve().is_relative_to(ROOT) else a.data,
                         "made": meta.get("date"), "bodies": {b: {k: v for k, v in d.items() if k != "ga_runs"}
                                                            for b, d in meta["bodies"].items()}},
           "models": {m: MODELS[m] for m in a.models}, "rows": rows,
           "floors_spearman_all_evolved": bounds}
    out.mkdir(parents=True, exist_ok=True)
    (out / "fidelity.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = [f"# Physics fidelity against the original program ({a.lifetime:g} s)", "",
          f"`{doc['command']}` ({doc['date']}); reference set `{doc['reference']['data']}` "
          "(scripts/evidence/fidelity_reference.sh). ✗ = mark missed; marks: median within 25 %, >= 95 % of "
          "(evolved, random) pairs in order, foot share within 10 points, Spearman >= the original's chaos floor.",
          "", "Models: " + "; ".join(f"`{m}` = " + ", ".join(f"{k}={v}" for k, v in MODELS[m].items()) for m in a.models),
          "", table(rows), "",
          "Floors: Spearman correlations (all walkers / evolved) of fitness under perturbations that change no "
          "model, i.e. the bound on what a model in another engine can be expected to reach:", "",
          "| body | perturbation | all | evolved |", "|---|---|---|---|"]
    md += [f"| {b} | {k} | {v[0]:.3f} | {v[1]:.3f} |" for b, d in bounds.items() for k, v in d.items()]
    md += [""]
    (out / "fidelity.md").write_text("\n".join(md))
    print(table(rows))


if __name__ == "__main__":
    main()
