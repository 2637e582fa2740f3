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
stop, for the three runs. Writes OUT/<label>.json (per walker, per quantity) and OUT/<label>_w<K>.npz (the
three traces, for figures: scripts/evidence/fidelity_departure_plot.py).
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

BODIES = ("hipblock_L", "torso", "thigh_R", "thigh_L", "shank_R", "shank_L", "foot_R", "foot_L", "hipblock_R",
          "sphere", "base")
JOINTS = ("hip_R", "hip_L", "knee_R", "knee_L", "ankle_R", "ankle_L")
SPHERE_R = 0.4


def quat_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz -> (..., 3, 3)."""
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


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
    b = a[:, 1:1 + 11 * 13].reshape(len(a), 11, 13)
    j = a[:, 1 + 143:1 + 143 + 12].reshape(len(a), 6, 2)
    flags = a[:, 1 + 155:1 + 158]
    return {"pos": b[:, :, 0:3], "quat": b[:, :, 3:7], "angle": j[:, :, 0], "rate": j[:, :, 1],
            "stance_left": flags[:, 0], "foot_L": flags[:, 1], "foot_R": flags[:, 2], "sphere_count": a[:, -1],
            "fitness": fit}


def mj_run(cfg, genome: np.ndarray, steps: int) -> dict:
    import mujoco

    from mjx_biped.physics import model, native

    m, idx = model.build(cfg)
    gid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n if n not in ("hipblock_L", "hipblock_R")
                             else n.replace("block", "")) for n in BODIES]
    jq = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in JOINTS]
    jd = [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in JOINTS]
    pos, quat, ang, rate, feet = [], [], [], [], []

    def cb(mm, d, t):
        mujoco.mj_kinematics(mm, d)
        pos.append(d.geom_xpos[gid].copy())
        q = np.zeros((len(gid), 4))
        for k, g in enumerate(gid):
            mujoco.mju_mat2Quat(q[k], d.geom_xmat[g])
        quat.append(q)
        ang.append(d.qpos[jq].copy())
        rate.append(d.qvel[jd].copy())
        feet.append(native._floor_contacts(mm, d, idx.foot_contacts))

    tr = native.replay(m, idx, cfg, genome, n_steps=steps, stop_on_done=False, frame_callback=cb)
    pos, quat, feet = np.array(pos), np.array(quat), np.array(feet)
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
    ranges = np.array([m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in JOINTS])
    half = {n: m.geom_size[g].copy() for n, g in zip(BODIES, gid)}
    return {"pos": pos, "quat": quat, "angle": np.array(ang), "rate": np.array(rate), "stance_left": st,
            "foot_L": feet[:, 0].astype(float), "foot_R": feet[:, 1].astype(float), "fitness": tr.fitness,
            "ranges": ranges, "half": half}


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


def shares(q: dict) -> dict[str, float]:
    s = {"foot": float(np.mean((q["foot_L"] > 0) | (q["foot_R"] > 0)))}
    for n in ("base", "sphere", "shank_R", "shank_L"):
        s[n] = float(np.mean(q[f"{n}.contact"]))
    for j in JOINTS:
        s[f"{j}_stop"] = float(np.mean(q[f"{j}.at_stop"] != 0))
    s["stance_switches"] = int(np.sum(np.abs(np.diff(q["stance_left"])) > 0))
    s["longest_sit_from"], s["longest_sit_steps"] = longest_sit(q)
    return s


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--full", required=True)
    p.add_argument("--full-startz", required=True)
    p.add_argument("--lineages", default=str(ROOT / "tests" / "data" / "fidelity" / "lineages_sq.npz"))
    p.add_argument("--walkers", type=int, nargs="+", required=True)
    p.add_argument("--steps", type=int, default=12001)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--label", default="default")
    p.add_argument("--out", default=str(ROOT / "results" / "fidelity" / "sq-departure"))
    p.add_argument("--show", type=int, default=12, help="quantities printed per walker, earliest first")
    a = p.parse_args()
    from mjx_biped import config

    data = np.load(a.lineages)
    over = dict(config.parse_override(s) for s in a.overrides)
    cfg = config.resolve(overrides={"body.morphology": "sq", "sim.lifetime": a.steps * 0.005, **over})
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {"command": " ".join(["scripts/evidence/fidelity_departure.py", *sys.argv[1:]]), "overrides": a.overrides,
           "walkers": {}}
    for w in a.walkers:
        genome = data["genomes"][w].astype(np.float64)
        genome = np.where(np.arange(genome.size) % 19 == 18, np.where(genome <= 0, 0.01, genome), genome)
        ode, odz = ode_run(a.full, genome, a.steps), ode_run(a.full_startz, genome, a.steps)
        mj = mj_run(cfg, genome.astype(np.float32), a.steps)
        n = min(len(ode["angle"]), len(odz["angle"]), len(mj["angle"]))
        cut = lambda r: {k: (v[:n] if isinstance(v, np.ndarray) and v.ndim and len(v) >= n else v) for k, v in r.items()}  # noqa: E731
        ode, odz, mj = cut(ode), cut(odz), cut(mj)
        Q = {k: quantities(r, mj["ranges"], mj["half"]) for k, r in (("ode", ode), ("z", odz), ("mj", mj))}
        rows = []
        for name in Q["ode"]:
            t = tol(name)
            rows.append({"q": name, "tol": t, "mj": first(Q["mj"][name], Q["ode"][name], t),
                         "floor": first(Q["z"][name], Q["ode"][name], t)})
        rows.sort(key=lambda r: (r["mj"] is None, r["mj"] or 0))
        run = int(data["run"][w])
        info = {"lineage": run, "fitness_original": float(data["fitness"][w]), "fitness_original_1um": float(data["fitness_startz"][w]),
                "fitness_trace_ode": ode["fitness"], "fitness_trace_ode_1um": odz["fitness"], "fitness_here": mj["fitness"], "fitness_here_note": "over --steps only",
                "steps": n, "first": rows, "shares": {k: shares(Q[k]) for k in Q}}
        res["walkers"][str(w)] = info
        print(f"\nwalker {w} (lineage {run}): original {ode['fitness']:.2f} m, 1 um {odz['fitness']:.2f} m, here {mj['fitness']:.2f} m")
        print(f"  {'quantity':18s} {'here':>6s} {'1um':>6s}   values at the departure (ode / 1um / here)")
        for r in rows[: a.show]:
            s = r["mj"]
            v = "" if s is None else " ".join(f"{Q[k][r['q']][s - 1]:+.4f}" for k in ("ode", "z", "mj"))
            print(f"  {r['q']:18s} {s!s:>6s} {r['floor']!s:>6s}   {v}")
        for k in ("ode", "z", "mj"):
            sh = info["shares"][k]
            print(f"  {k:4s} " + " ".join(f"{kk} {vv:.3f}" if isinstance(vv, float) else f"{kk} {vv}" for kk, vv in sh.items()))
        np.savez_compressed(out / f"{a.label}_w{w}.npz", names=np.array(list(Q["ode"])),
                            **{f"{k}": np.stack([Q[k][nm] for nm in Q["ode"]]) for k in Q})
        (out / f"{a.label}.json").write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
