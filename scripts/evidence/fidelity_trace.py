"""Per-step traces of one walker in the original program and in this project, side by side (issue 27).

    python scripts/evidence/fidelity_trace.py --harness /tmp/fid/ode/harness_sqbase --genomes G.txt --index K \
        [--body sq] [--steps 2000] [--set KEY=VALUE ...] [--out trace.npz]

The harness's TRACE mode (../shared/reference/ode-harness) writes, per step: the left hip block's
position, the torso quaternion, angle and rate of the six hinges (ODE's order hip R/L, knee R/L,
ankle R/L and ODE's sign), the stance flag, the foot flags, the controller outputs, the base's
position and the sphere's contact count. The project's native MuJoCo replay of the same genome
(``mjx_biped.physics.native``, same config as ``mjx-biped score``) records the same quantities; the script
prints, per quantity, the first step where the two part by more than a tolerance, the two values
around it, and summary differences (mean heights, foot shares, the pelvis-to-base offset), then
saves both traces (``ode`` and ``mj``, columns in :data:`COLUMNS`) to ``--out``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

# Columns of both traces (the harness's order, minus the outputs and the sphere count).
COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz",
           "hipR", "hipR_v", "hipL", "hipL_v", "kneeR", "kneeR_v", "kneeL", "kneeL_v",
           "ankleR", "ankleR_v", "ankleL", "ankleL_v", "stance_left", "foot_L", "foot_R",
           "base_x", "base_y", "base_z")
ODE_JOINTS = ("hip_R", "hip_L", "knee_R", "knee_L", "ankle_R", "ankle_L")
TOL = {"x": 1e-3, "y": 1e-3, "z": 1e-3, "qw": 1e-3, "qx": 1e-3, "qy": 1e-3, "qz": 1e-3,
       "base_x": 1e-3, "base_y": 1e-3, "base_z": 1e-3}


def ode_trace(harness: str, genome: np.ndarray, steps: int) -> np.ndarray:
    with tempfile.TemporaryDirectory() as d:
        g, out, tr = Path(d) / "g.txt", Path(d) / "out.txt", Path(d) / "trace.txt"
        np.savetxt(g, genome[None], fmt="%.17g")
        subprocess.run([harness, str(g), str(out), "0", str(steps), str(tr)], check=True,
                       stdout=subprocess.DEVNULL)
        a = np.loadtxt(tr, ndmin=2)
    # step | pos(3) quat(4) | 6 x (angle, rate) | stance, footL, footR | outputs(6) | base(3) | sphere count
    return np.concatenate([a[:, 1:23], a[:, 29:32]], axis=1), a[:, 0].astype(int)


def mj_trace(cfg, genome: np.ndarray, steps: int) -> np.ndarray:
    import mujoco

    from mjx_biped.physics import model, native

    m, idx = model.build(cfg)
    hip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hipblock_L")
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(m.nbody)]
    base = names.index("base") if "base" in names else (names.index("sphere") if "sphere" in names else torso)
    jq = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in ODE_JOINTS]
    jd = [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in ODE_JOINTS]
    rows = []

    def cb(mm, d, t):
        mujoco.mj_kinematics(mm, d)
        feet = native._floor_contacts(mm, d, idx.foot_contacts)
        joints = np.ravel([(d.qpos[q], d.qvel[v]) for q, v in zip(jq, jd)])
        rows.append(np.concatenate([d.xpos[hip], d.xquat[torso], joints, [np.nan, feet[0], feet[1]], d.xpos[base]]))

    native.replay(m, idx, cfg, genome, n_steps=steps, stop_on_done=False, frame_callback=cb)
    return np.array(rows)


def first_parting(ode: np.ndarray, mj: np.ndarray) -> list[tuple[str, int | None, float]]:
    res = []
    for c, name in enumerate(COLUMNS):
        if name == "stance_left":
            continue
        tol = TOL.get(name, 1e-2)
        diff = np.abs(ode[:, c] - mj[:, c])
        bad = np.flatnonzero(diff > tol)
        res.append((name, int(bad[0]) + 1 if bad.size else None, float(np.nanmax(diff))))
    return res


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--harness", required=True)
    p.add_argument("--genomes", required=True)
    p.add_argument("--index", type=int, default=0)
    p.add_argument("--body", default="sq", choices=("sq", "bt", "def"))
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--out", default="")
    a = p.parse_args()
    from mjx_biped import config

    genomes = np.loadtxt(a.genomes, ndmin=2) if not a.genomes.endswith(".npz") else np.load(a.genomes)["genomes"]
    genome = genomes[a.index]
    genome = np.where(np.arange(genome.size) % 19 == 18, np.where(genome <= 0, 0.01, genome), genome)
    over = dict(config.parse_override(s) for s in a.overrides)
    cfg = config.resolve(overrides={"body.morphology": a.body, "sim.lifetime": a.steps * 0.005, **over})
    ode, _ = ode_trace(a.harness, genome, a.steps)
    mj = mj_trace(cfg, genome.astype(np.float32), a.steps)
    n = min(len(ode), len(mj))
    ode, mj = ode[:n], mj[:n]
    print(f"{n} steps; first step where the traces part (tolerance 1 mm / 1e-3 / 0.01 rad):")
    for name, step, mx in first_parting(ode, mj):
        print(f"  {name:10s} step {step!s:>6s}  max |diff| {mx:.4g}")
    zc, bc = COLUMNS.index("z"), COLUMNS.index("base_z")
    fl, fr = COLUMNS.index("foot_L"), COLUMNS.index("foot_R")
    for label, tr in (("ode", ode), ("mj", mj)):
        feet = np.mean((tr[:, fl] > 0) | (tr[:, fr] > 0))
        print(f"  {label}: hip z mean {tr[:, zc].mean():.4f}, base z mean {tr[:, bc].mean():.4f}, "
              f"hip - base z mean {np.mean(tr[:, zc] - tr[:, bc]):.5f} (min {np.min(tr[:, zc] - tr[:, bc]):.5f}), "
              f"foot share {feet:.3f}, x at end {tr[-1, 0]:.3f}")
    if a.out:
        np.savez(a.out, ode=ode, mj=mj, columns=np.array(COLUMNS), genome=genome, overrides=np.array(a.overrides))


if __name__ == "__main__":
    main()
