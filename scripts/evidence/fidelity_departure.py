"""Where the sq walkers that do not walk here part from the original, step by step (issue 47).

    python scripts/evidence/fidelity_departure.py --full ODE/full_sqbase --full-startz ODE-STARTZ/full_sqbase \
        --walkers 6 3 9 0 2 [--lineages tests/data/fidelity/lineages_sq.npz] [--steps 12001] \
        [--set KEY=VALUE ...] [--label default] [--out results/fidelity/sq-departure]

``--full``: scripts/evidence/fidelity_harness_full.cpp built around the original main_sqbase.cpp (-O0, as the
reference harness), ``--full-startz`` the same with STARTZ 0.33 -> 0.330001 (the original's own 1 um floor).
Each walker (a row of ``--lineages``; mutation rates <= 0 set to 0.01 as the GA does) runs three times:
in the original, in the original with its start 1 um up, and here (native MuJoCo, today's defaults plus
``--set``). Per step and for all three the script takes the same quantities, each from the same
definition on both sides: the centre (x, z) of every box/sphere of the 11 bodies (the original's order:
hip block L, torso, thigh R/L, shank R/L, foot R/L, hip block R, sphere, base) and the torso's pitch; the
six hinges' angle and rate (ODE's order and sign); the foot flags and the stance flag (the original's own;
here the controller's rule, controller.assign_roles, on the recorded feet and foot centres); whether each
hinge is at or past a stop (ODE's test, angle <= lo or >= hi); the lowest point of the base box, of the
sphere and of each shank, and whether it is below the floor (a contact); the controller outputs are not
compared (the harness's are desired angles, the project's motor targets).

Per quantity it prints the first step where here parts from the original beyond a tolerance (1 mm, 0.01
rad, 0.1 rad/s; flags: the first differing step) and the first step where the original with its 1 um start
parts from itself by as much (the floor), the two values at and around the departure, and per walker the
shares of steps with a foot down, with a base / sphere / shank below the floor and with each hinge at a
stop, and every sit of >= 100 steps (base or sphere down, both feet up: its stance flag and hip angles),
for the three runs. ``--no-here`` runs only the original and ``--full-startz`` (built with any start height,
e.g. fidelity_startz_scan.sh's 0.342: the original's own sits when it starts where this project does).
Writes OUT/<label>.json (per walker, per quantity) and OUT/<label>_w<K>.npz (the three traces, for figures:
scripts/evidence/fidelity_departure_plot.py).

    python scripts/evidence/fidelity_departure.py --full ... --full-startz ... --walkers ... --sits [--label L]

runs the walkers here side by side (one native.evaluate) and in the original, and prints per walker only its
sits of >= 100 steps: the longest, the one the episode ends in (its start and stance leg) and the share of
steps sitting (OUT/<label>_sits.json).

    python scripts/evidence/fidelity_departure.py --summary default geom faithful [--out DIR]

prints, from OUT/<label>.json and the traces, one markdown row per walker and label: the fitness point's x at
the last traced step there / 1 um / here, the first departing step of each kind of quantity (a position, the
fitness point (hip block L) x or z, a hinge angle, a foot flag, the stance flag, a stop, a base/sphere contact;
the floor's first departure of any quantity), and the longest sit (base or sphere down, both feet up) here and
there with its stance flag.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

BODIES = (
    "hipblock_L",
    "torso",
    "thigh_R",
    "thigh_L",
    "shank_R",
    "shank_L",
    "foot_R",
    "foot_L",
    "hipblock_R",
    "sphere",
    "base",
)
JOINTS = ("hip_R", "hip_L", "knee_R", "knee_L", "ankle_R", "ankle_L")
SPHERE_R = 0.4


def quat_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz -> (..., 3, 3)."""
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def lowest(pos: np.ndarray, quat: np.ndarray, half: np.ndarray) -> np.ndarray:
    """z of a box's lowest corner: (T, 3), (T, 4), (3,) -> (T,)."""
    r = quat_mat(quat)
    return pos[:, 2] - np.abs(r[:, 2, :]) @ half


def pitch(quat: np.ndarray) -> np.ndarray:
    """Rotation about world y of a body whose rotation is mostly pitch: atan2 of its x axis's z."""
    r = quat_mat(quat)
    return np.arctan2(-r[:, 2, 0], r[:, 0, 0])


def ode_run(full: str, genome: np.ndarray, steps: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        g, out, tr = Path(d) / "g.txt", Path(d) / "out.txt", Path(d) / "trace.txt"
        np.savetxt(g, genome[None], fmt="%.17g")
        subprocess.run([full, str(g), str(out), "0", str(steps), str(tr)], check=True, stdout=subprocess.DEVNULL)
        a = np.loadtxt(tr, ndmin=2)
        fit = float(np.loadtxt(out, ndmin=2)[0, 1])
    b = a[:, 1 : 1 + 11 * 13].reshape(len(a), 11, 13)
    j = a[:, 1 + 143 : 1 + 143 + 12].reshape(len(a), 6, 2)
    flags = a[:, 1 + 155 : 1 + 158]
    return {
        "pos": b[:, :, 0:3],
        "quat": b[:, :, 3:7],
        "angle": j[:, :, 0],
        "rate": j[:, :, 1],
        "stance_left": flags[:, 0],
        "foot_L": flags[:, 1],
        "foot_R": flags[:, 2],
        "sphere_count": a[:, -1],
        "fitness": fit,
    }


def mj_run(cfg, genome: np.ndarray, steps: int) -> dict:
    """One walker here (native MuJoCo, today's defaults plus the config's overrides)."""
    return mj_runs(cfg, genome[None], steps)[0]


def mj_runs(cfg, genomes: np.ndarray, steps: int) -> list[dict]:
    """Walkers (N, genes) here, side by side in one ``native.evaluate`` (one controller call per step)."""
    import mujoco

    from mjx_biped.physics import model, native

    m, idx = model.build(cfg)
    gid = [
        mujoco.mj_name2id(
            m, mujoco.mjtObj.mjOBJ_GEOM, n if n not in ("hipblock_L", "hipblock_R") else n.replace("block", "")
        )
        for n in BODIES
    ]
    jq = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in JOINTS]
    jd = [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in JOINTS]
    rec = [{"pos": [], "quat": [], "angle": [], "rate": [], "feet": []} for _ in genomes]

    def cb(mm, d, i, t):
        mujoco.mj_kinematics(mm, d)
        r = rec[i]
        r["pos"].append(d.geom_xpos[gid].copy())
        q = np.zeros((len(gid), 4))
        for k, g in enumerate(gid):
            mujoco.mju_mat2Quat(q[k], d.geom_xmat[g])
        r["quat"].append(q)
        r["angle"].append(d.qpos[jq].copy())
        r["rate"].append(d.qvel[jd].copy())
        r["feet"].append(native._floor_contacts(mm, d, idx.foot_contacts))

    ep, _ = native.evaluate(
        m, idx, cfg, np.asarray(genomes, np.float32), n_steps=steps, stop_on_done=False, frame_callback=cb
    )
    ranges = np.array([m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in JOINTS])
    half = {n: m.geom_size[g].copy() for n, g in zip(BODIES, gid)}
    out = []
    for i, r in enumerate(rec):
        pos, quat, feet = np.array(r["pos"]), np.array(r["quat"]), np.array(r["feet"])
        # The controller's stance rule (controller.assign_roles) on the feet and foot centres after each step:
        # the stance of step t comes from step t-1's contacts (the original's flag is written after its step).
        fx_l, fx_r = pos[:, BODIES.index("foot_L"), 0], pos[:, BODIES.index("foot_R"), 0]
        st = np.zeros(len(feet))
        left = False
        for t in range(len(feet)):
            if t > 0:
                lf, rf = feet[t - 1]
                left = (fx_l[t - 1] <= fx_r[t - 1]) if (lf and rf) else (True if lf else (False if rf else left))
            st[t] = left
        out.append(
            {
                "pos": pos,
                "quat": quat,
                "angle": np.array(r["angle"]),
                "rate": np.array(r["rate"]),
                "stance_left": st,
                "foot_L": feet[:, 0].astype(float),
                "foot_R": feet[:, 1].astype(float),
                "fitness": float(ep.fitness[i]),
                "ranges": ranges,
                "half": half,
            }
        )
    return out


def quantities(r: dict, ranges: np.ndarray, half: dict) -> dict[str, np.ndarray]:
    """The compared quantities of one run, name -> (T,)."""
    q = {}
    for k, n in enumerate(BODIES):
        q[f"{n}.x"], q[f"{n}.z"] = r["pos"][:, k, 0], r["pos"][:, k, 2]
    q["torso.pitch"] = pitch(r["quat"][:, 1])
    for k, j in enumerate(JOINTS):
        q[f"{j}.angle"], q[f"{j}.rate"] = r["angle"][:, k], r["rate"][:, k]
        lo, hi = ranges[k]
        q[f"{j}.at_stop"] = np.where(r["angle"][:, k] >= hi, 1.0, np.where(r["angle"][:, k] <= lo, -1.0, 0.0))
    for f in ("foot_L", "foot_R", "stance_left"):
        q[f] = np.asarray(r[f], float)
    q["base.lowest"] = lowest(r["pos"][:, 10], r["quat"][:, 10], half["base"])
    q["sphere.lowest"] = r["pos"][:, 9, 2] - SPHERE_R
    for n in ("shank_R", "shank_L", "foot_R", "foot_L"):
        q[f"{n}.lowest"] = lowest(r["pos"][:, BODIES.index(n)], r["quat"][:, BODIES.index(n)], half[n])
    for n in ("base", "sphere", "shank_R", "shank_L"):
        q[f"{n}.contact"] = (q[f"{n}.lowest"] < 0).astype(float)
    return q


def tol(name: str) -> float:
    if name.endswith((".x", ".z", ".lowest")):
        return 1e-3
    if name.endswith((".angle", ".pitch")):
        return 1e-2
    if name.endswith(".rate"):
        return 0.1
    return 0.5  # flags


def first(a: np.ndarray, b: np.ndarray, t: float) -> int | None:
    bad = np.flatnonzero(np.abs(a - b) > t)
    return int(bad[0]) + 1 if bad.size else None


def longest_sit(q: dict) -> tuple[int, int]:
    """The longest run of steps with the base or sphere below the floor and no foot down: (first step, length)."""
    sit = ((q["base.contact"] > 0) | (q["sphere.contact"] > 0)) & (q["foot_L"] == 0) & (q["foot_R"] == 0)
    best, start, run = (0, 0), 0, 0
    for t, v in enumerate(sit):
        run = run + 1 if v else 0
        start = t - run + 1 if v else start
        if run > best[1]:
            best = (start + 1, run)
    return best


def sit_episodes(q: dict, minlen: int = 100) -> list[dict]:
    """Every run of >= minlen steps with the base or sphere below the floor and both feet up: its first step,
    length, stance flag and hip angles 50 steps in, and whether the trace ends in it."""
    sit = ((q["base.contact"] > 0) | (q["sphere.contact"] > 0)) & (q["foot_L"] == 0) & (q["foot_R"] == 0)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], sit.astype(int), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a >= minlen:
            k = min(a + 50, b - 1)
            out.append(
                {
                    "from": int(a) + 1,
                    "steps": int(b - a),
                    "stance_left": int(q["stance_left"][k]),
                    "hip_R": round(float(q["hip_R.angle"][k]), 3),
                    "hip_L": round(float(q["hip_L.angle"][k]), 3),
                    "to_end": bool(b == len(sit)),
                }
            )
    return out


def shares(q: dict) -> dict[str, float]:
    s = {"foot": float(np.mean((q["foot_L"] > 0) | (q["foot_R"] > 0)))}
    for n in ("base", "sphere", "shank_R", "shank_L"):
        s[n] = float(np.mean(q[f"{n}.contact"]))
    for j in JOINTS:
        s[f"{j}_stop"] = float(np.mean(q[f"{j}.at_stop"] != 0))
    s["stance_switches"] = int(np.sum(np.abs(np.diff(q["stance_left"])) > 0))
    s["longest_sit_from"], s["longest_sit_steps"] = longest_sit(q)
    return s


KINDS = (
    ("position", lambda q: q.endswith((".x", ".z"))),
    ("pelvis", lambda q: q in ("hipblock_L.x", "hipblock_L.z")),
    ("angle", lambda q: q.endswith((".angle", ".pitch"))),
    ("foot flag", lambda q: q in ("foot_L", "foot_R")),
    ("stance", lambda q: q == "stance_left"),
    ("stop", lambda q: q.endswith(".at_stop")),
    ("base/sphere", lambda q: q in ("base.contact", "sphere.contact")),
)


def summary(out: Path, labels: list[str]) -> None:
    print(
        "| walker | lineage | model | x at the end: there / 1 um / here | first: "
        + " / ".join(k for k, _ in KINDS)
        + " (1 um: any) | longest sit there / here (steps from, length, stance left) |"
    )
    print("|---" * 6 + "|")
    for label in labels:
        res = json.loads((out / f"{label}.json").read_text())
        for w, info in res["walkers"].items():
            z = np.load(out / f"{label}_w{w}.npz")
            ix = list(z["names"]).index("hipblock_L.x")
            firsts = []
            for _, pred in KINDS:
                steps = [(r["mj"], r["q"]) for r in info["first"] if pred(r["q"]) and r["mj"] is not None]
                firsts.append(f"{min(steps)[0]} ({min(steps)[1]})" if steps else "—")
            floor = [r["floor"] for r in info["first"] if r["floor"] is not None]
            sit = []
            for k in ("ode", "mj"):
                sh = info["shares"][k]
                st = (
                    z[k][list(z["names"]).index("stance_left"), sh["longest_sit_from"] - 1] if sh["longest_sit_steps"] else 0
                )
                sit.append(
                    f"{sh['longest_sit_from']}, {sh['longest_sit_steps']}, {int(st)}" if sh["longest_sit_steps"] else "—"
                )
            print(
                f"| {w} | {info['lineage']} | {label} | {z['ode'][ix, -1]:.2f} / {z['z'][ix, -1]:.2f} / {z['mj'][ix, -1]:.2f} m "
                f"({info['steps']} steps) | {' / '.join(firsts)} ({min(floor) if floor else '—'}) | {sit[0]} / {sit[1]} |"
            )


def sits_table(a, cfg, data, out: Path) -> None:
    """``--sits``: the walkers here side by side and in the original, their sits (no per-step comparison)."""
    genomes = []
    for w in a.walkers:
        g = data["genomes"][w].astype(np.float64)
        genomes.append(np.where(np.arange(g.size) % 19 == 18, np.where(g <= 0, 0.01, g), g))
    here = mj_runs(cfg, np.array(genomes, np.float32), a.steps)
    res = {"command": " ".join(["scripts/evidence/fidelity_departure.py", *sys.argv[1:]]), "walkers": {}}
    print(
        "| walker | lineage | original / here (m) | longest sit there / here (s) | sits to the end there / here | "
        "sitting there / here (share of steps) |"
    )
    print("|---|---|---|---|---|---|")
    for w, g, mj in zip(a.walkers, genomes, here):
        ode = ode_run(a.full, g, a.steps)
        n = min(len(ode["angle"]), len(mj["angle"]))
        Q = {
            k: quantities(
                {kk: (v[:n] if isinstance(v, np.ndarray) and v.ndim and len(v) >= n else v) for kk, v in r.items()},
                mj["ranges"],
                mj["half"],
            )
            for k, r in (("ode", ode), ("mj", mj))
        }
        e = {k: sit_episodes(Q[k]) for k in Q}
        longest = {k: max([x["steps"] for x in e[k]], default=0) * 0.005 for k in Q}
        end = {
            k: next((f"{x['from'] * 0.005:.1f} s, {'L' if x['stance_left'] else 'R'}" for x in e[k] if x["to_end"]), "—")
            for k in Q
        }
        share = {k: sum(x["steps"] for x in e[k]) / n for k in Q}
        res["walkers"][str(w)] = {
            "lineage": int(data["run"][w]),
            "fitness_original": ode["fitness"],
            "fitness_here": mj["fitness"],
            "sits": e,
            "steps": n,
        }
        print(
            f"| {w} | {int(data['run'][w])} | {ode['fitness']:.2f} / {mj['fitness']:.2f} | "
            f"{longest['ode']:.1f} / {longest['mj']:.1f} | "
            f"{end['ode']} / {end['mj']} | {share['ode']:.2f} / {share['mj']:.2f} |",
            flush=True,
        )
    (out / f"{a.label}_sits.json").write_text(json.dumps(res, indent=1) + "\n")


def main() -> None:
    if "--summary" in sys.argv:
        q = argparse.ArgumentParser()
        q.add_argument("--summary", nargs="+", required=True)
        q.add_argument("--out", default=str(ROOT / "results" / "fidelity" / "sq-departure"))
        b = q.parse_args()
        summary(Path(b.out), b.summary)
        return
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--full", required=True)
    p.add_argument("--full-startz", required=True)
    p.add_argument("--lineages", default=str(ROOT / "tests" / "data" / "fidelity" / "lineages_sq.npz"))
    p.add_argument("--walkers", type=int, nargs="+", required=True)
    p.add_argument("--steps", type=int, default=12001)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--label", default="default")
    p.add_argument("--out", default=str(ROOT / "results" / "fidelity" / "sq-departure"))
    p.add_argument(
        "--no-here",
        action="store_true",
        help="run only the original and --full-startz (any start height: its sits, fidelity_startz_scan.sh)",
    )
    p.add_argument(
        "--sits",
        action="store_true",
        help="only the sits (>= 100 steps) of each walker here and in the original, all walkers side by side",
    )
    p.add_argument("--show", type=int, default=12, help="quantities printed per walker, earliest first")
    a = p.parse_args()
    from mjx_biped import config

    data = np.load(a.lineages)
    over = dict(config.parse_override(s) for s in a.overrides)
    cfg = config.resolve(overrides={"body.morphology": "sq", "sim.lifetime": a.steps * 0.005, **over})
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.sits:
        sits_table(a, cfg, data, out)
        return
    res = {
        "command": " ".join(["scripts/evidence/fidelity_departure.py", *sys.argv[1:]]),
        "overrides": a.overrides,
        "walkers": {},
    }
    for w in a.walkers:
        genome = data["genomes"][w].astype(np.float64)
        genome = np.where(np.arange(genome.size) % 19 == 18, np.where(genome <= 0, 0.01, genome), genome)
        ode, odz = ode_run(a.full, genome, a.steps), ode_run(a.full_startz, genome, a.steps)
        if a.no_here:  # the original and its twin only; "here" is the twin again (for the model's ranges and sizes)
            mj = {**odz, **{k: v for k, v in mj_run(cfg, genome.astype(np.float32), 1).items() if k in ("ranges", "half")}}
        else:
            mj = mj_run(cfg, genome.astype(np.float32), a.steps)
        n = min(len(ode["angle"]), len(odz["angle"]), len(mj["angle"]))
        cut = lambda r: {k: (v[:n] if isinstance(v, np.ndarray) and v.ndim and len(v) >= n else v) for k, v in r.items()}  # noqa: E731
        ode, odz, mj = cut(ode), cut(odz), cut(mj)
        Q = {k: quantities(r, mj["ranges"], mj["half"]) for k, r in (("ode", ode), ("z", odz), ("mj", mj))}
        rows = []
        for name in Q["ode"]:
            t = tol(name)
            rows.append(
                {
                    "q": name,
                    "tol": t,
                    "mj": first(Q["mj"][name], Q["ode"][name], t),
                    "floor": first(Q["z"][name], Q["ode"][name], t),
                }
            )
        rows.sort(key=lambda r: (r["mj"] is None, r["mj"] or 0))
        run = int(data["run"][w])
        info = {
            "lineage": run,
            "fitness_original": float(data["fitness"][w]),
            "fitness_original_1um": float(data["fitness_startz"][w]),
            "fitness_trace_ode": ode["fitness"],
            "fitness_trace_ode_1um": odz["fitness"],
            "fitness_here": mj["fitness"],
            "fitness_here_note": "over --steps only",
            "steps": n,
            "first": rows,
            "shares": {k: shares(Q[k]) for k in Q},
            "sits": {k: sit_episodes(Q[k]) for k in Q},
        }
        res["walkers"][str(w)] = info
        print(
            f"\nwalker {w} (lineage {run}): original {ode['fitness']:.2f} m, 1 um {odz['fitness']:.2f} m, "
            f"here {mj['fitness']:.2f} m"
        )
        print(f"  {'quantity':18s} {'here':>6s} {'1um':>6s}   values at the departure (ode / 1um / here)")
        for r in rows[: a.show]:
            s = r["mj"]
            v = "" if s is None else " ".join(f"{Q[k][r['q']][s - 1]:+.4f}" for k in ("ode", "z", "mj"))
            print(f"  {r['q']:18s} {s!s:>6s} {r['floor']!s:>6s}   {v}")
        for k in ("ode", "z", "mj"):
            print(
                f"  {k:4s} sits >= 100 steps: "
                + ", ".join(
                    f"{e['from']}+{e['steps']} ({'L' if e['stance_left'] else 'R'} stance, "
                    f"hips {e['hip_R']:+.2f}/{e['hip_L']:+.2f}{', to the end' if e['to_end'] else ''})"
                    for e in info["sits"][k]
                )
            )
        for k in ("ode", "z", "mj"):
            sh = info["shares"][k]
            print(
                f"  {k:4s} " + " ".join(f"{kk} {vv:.3f}" if isinstance(vv, float) else f"{kk} {vv}" for kk, vv in sh.items())
            )
        np.savez_compressed(
            out / f"{a.label}_w{w}.npz",
            names=np.array(list(Q["ode"])),
            **{f"{k}": np.stack([Q[k][nm] for nm in Q["ode"]]) for k in Q},
        )
        (out / f"{a.label}.json").write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
