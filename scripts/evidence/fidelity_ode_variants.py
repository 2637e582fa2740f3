"""How much of the original's behaviour rests on ODE details: its walkers replayed by variants of the original program.

    python scripts/evidence/fidelity_ode_variants.py ODE_DIR [--out results/fidelity/ode-variants.md]

ODE_DIR is laid out by ``../shared/reference/ode-harness/build.sh`` and ``fidelity_def_program.sh`` (main_default.cpp,
the single-precision ODE 0.16 the programs ship with). Built here, in ODE_DIR/variants/ (nothing of the original's code
enters the project; only its outputs do):

- ``double``: ODE 0.16 configured ``--enable-double-precision`` (the program unchanged);
- ``axis_angle``: ODE 0.16 whose hinge angle (joint.cpp ``getHingeAngleFromRelativeQuat``) is the rotation about the
  hinge axis only. Stock ODE takes |sin(theta/2)| as the norm of the relative quaternion's whole vector part, so a
  hinge's off-axis misalignment (its soft rows give way under load) enters its angle: near 0 the angle jumps between
  -|e| and +|e|, and a stop at 0 (the locked welds; the knees' upper stop) kicks the joint back every step;
- ``stiff_rows``: the program with the world CFM (every joint's five locked rows, welds included) at 1e-7 instead
  of 0.005; ``stiff_rows_stops``: also the joint stops' CFM at 1e-7 (contacts and motors keep 0.005).

Each variant replays the stored lineages (tests/data/fidelity/lineages_{def,sq,bt}.npz: their ``fitness`` is the stock
program's) and is judged as the project is: the share of walkers keeping >= 75 % of the stock distance, and the
median ratio. Also traced: the hip blocks' roll rate relative to the torso for def walker 40 (lineage 3).
"""

from __future__ import annotations

import argparse
import datetime
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HARNESS = Path(os.environ.get("HARNESS", ROOT.parent / "shared" / "reference" / "ode-harness"))
if not HARNESS.is_dir():
    HARNESS = Path("/work/shared/reference/ode-harness")
BODIES = {"def": "default", "sq": "sqbase", "bt": "bigtuck"}
TRACE_ROW = 40
# The stub drawing functions of harness.cpp, for a double-precision ODE (drawstuff's D variants).
DOUBLE_STUBS = [("void dsDrawBox(const float *, const float *, const float *)",
                 "void dsDrawBox(const double *, const double *, const double *)"),
                ("void dsDrawSphere(const float *, const float *, float)",
                 "void dsDrawSphere(const double *, const double *, float)"),
                ("void dsDrawCapsule(const float *, const float *, float, float)",
                 "void dsDrawCapsule(const double *, const double *, float, float)"),
                ("void dsDrawCylinder(const float *, const float *, float, float)",
                 "void dsDrawCylinder(const double *, const double *, float, float)")]
AXIS_ANGLE = ("""    dReal sint2 = dSqrt( qrel[1] * qrel[1] + qrel[2] * qrel[2] + qrel[3] * qrel[3] );
    dReal theta = ( dCalcVectorDot3( qrel + 1, axis ) >= 0 ) ? // @@@ padding assumptions
        ( 2 * dAtan2( sint2, cost2 ) ) :  // if u points in direction of axis
        ( 2 * dAtan2( sint2, -cost2 ) );  // if u points in opposite direction
""", """    dReal sint2 = dCalcVectorDot3( qrel + 1, axis );  // variant: the rotation about the axis only
    if ( cost2 < 0 ) { cost2 = -cost2; sint2 = -sint2; }
    dReal theta = 2 * dAtan2( sint2, cost2 );
""")
# Traced per step besides the harness's own columns: the angular velocity of the hip blocks and the torso.
TRACE_AV = ("                const dReal *b = dBodyGetPosition(w->exbody[1]);",
            "                for (int bi : {0, 8, 1}) { const dReal *av = dBodyGetAngularVel(w->body[bi]);"
            " fprintf(tr, \" %.9g %.9g %.9g\", av[0], av[1], av[2]); }\n"
            "                dReal zero[3] = {0, 0, 0}; const dReal *b = w->exbody[1] ? dBodyGetPosition(w->exbody[1]) : zero;")


def sh(cmd: str, cwd: Path) -> None:
    r = subprocess.run(cmd, shell=True, cwd=cwd, capture_output=True, text=True)
    if r.returncode:
        sys.exit(f"fidelity_ode_variants: failed ({r.returncode}): {cmd}\n{r.stderr[-2000:]}")


def replace(text: str, old: str, new: str, what: str) -> str:
    if old not in text:
        sys.exit(f"fidelity_ode_variants: the edit for {what} did not apply")
    return text.replace(old, new)


def build_ode(ode_dir: Path, dest: Path, configure: str, patch=None) -> Path:
    """A copy of the programs' ODE 0.16, reconfigured and rebuilt; returns its root."""
    if (dest / "ode-0.16" / "ode" / "src" / ".libs" / "libode.a").is_file():
        return dest / "ode-0.16"
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    shutil.copytree(ode_dir / "ode-0.16", dest / "ode-0.16", symlinks=True)
    src = dest / "ode-0.16"
    if patch:
        patch(src)
    if configure:
        sh("(make distclean >/dev/null 2>&1 || true)", src)
        sh("find . -type f -exec touch -d '2020-01-01 00:00' {} + && find . -name aclocal.m4 -exec touch -d "
           "'2020-01-01 00:01' {} + && find . -name configure -exec touch -d '2020-01-01 00:02' {} + && find . \\( -name "
           "Makefile.in -o -name '*.h.in' \\) -exec touch -d '2020-01-01 00:03' {} +", src)
        sh(f"./configure --disable-demos {configure} > configure.log 2>&1", src)
    sh(f"make -j{os.cpu_count()} > make.log 2>&1", src)
    return src


def compile_harness(ode_dir: Path, ode: Path, prog: str, harness_src: Path, out: Path) -> Path:
    sh(f"g++ -O2 -DPROG='\"{prog}\"' -I{ode_dir} -I{ode}/include {harness_src} -L{ode}/ode/src/.libs -lode -lpthread "
       f"-o {out}", ode_dir)
    return out


def fitness(harness: Path, genomes: np.ndarray, out: Path) -> tuple[np.ndarray, int]:
    """The harness's fitness of every genome; a genome on which ODE aborts (a non-finite state) gets NaN and
    the rest go on in a new process. Returns (fitness, aborted)."""
    f: list[float] = []
    aborted = 0
    while len(f) < len(genomes):
        part = out.with_suffix(".in")
        np.savetxt(part, genomes[len(f):], fmt="%.17g")
        r = subprocess.run([str(harness), str(part), str(out)], cwd=out.parent, capture_output=True, text=True)
        f += [float(line.split()[1]) for line in out.read_text().splitlines() if line.strip()]
        if r.returncode:
            f.append(np.nan)
            aborted += 1
    return np.array(f), aborted


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("ode_dir", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "fidelity" / "ode-variants.md")
    args = ap.parse_args()
    ode_dir = args.ode_dir.resolve()
    work = ode_dir / "variants"
    work.mkdir(exist_ok=True)
    h_src = (HARNESS / "harness.cpp").read_text()
    (work / "harness.cpp").write_text(h_src)
    dbl = h_src
    for old, new in DOUBLE_STUBS:
        dbl = replace(dbl, old, new, "the double-precision stubs")
    (work / "harness_double.cpp").write_text(dbl)
    for name, text in (("trace", h_src), ("trace_double", dbl)):
        (work / f"harness_{name}.cpp").write_text(replace(text, *TRACE_AV, "the trace"))

    def axis_patch(src: Path) -> None:
        p = src / "ode" / "src" / "joints" / "joint.cpp"
        p.write_text(replace(p.read_text(), *AXIS_ANGLE, "the hinge angle"))

    stock = ode_dir / "ode-0.16"
    odes = {"stock": stock, "double": build_ode(ode_dir, work / "double", "--enable-double-precision"),
            "axis_angle": build_ode(ode_dir, work / "axis_angle", "", axis_patch)}
    progs = {}
    for body, p in BODIES.items():
        text = (ode_dir / f"main_{p}.cpp").read_text()
        v1 = replace(text, "dWorldSetCFM(world, CFM);", "dWorldSetCFM(world, 1e-7);", "the world CFM")
        v2 = replace(v1, "dJointSetHingeParam(joint[i], dParamStopCFM, CFM);",
                     "dJointSetHingeParam(joint[i], dParamStopCFM, 1e-7);", "the stop CFM")
        for name, t in (("stiff_rows", v1), ("stiff_rows_stops", v2)):
            (ode_dir / f"main_{p}_{name}.cpp").write_text(t)  # beside the original, for its includes
        progs[body] = {"stock": (stock, f"main_{p}.cpp"), "double": (odes["double"], f"main_{p}.cpp"),
                       "axis_angle": (odes["axis_angle"], f"main_{p}.cpp"),
                       "stiff_rows": (stock, f"main_{p}_stiff_rows.cpp"),
                       "stiff_rows_stops": (stock, f"main_{p}_stiff_rows_stops.cpp")}
    rows, traces = [], {}
    for body in BODIES:
        d = np.load(ROOT / "tests" / "data" / "fidelity" / f"lineages_{body}.npz")
        f0 = d["fitness"]
        kept_floor = float(np.mean(d["fitness_startz"] / f0 >= 0.75))
        for variant, (ode, prog) in progs[body].items():
            src = work / ("harness_double.cpp" if variant == "double" else "harness.cpp")
            exe = compile_harness(ode_dir, ode, prog, src, work / f"h_{body}_{variant}")
            f, aborted = fitness(exe, d["genomes"], work / f"{body}_{variant}.out")
            r = np.nan_to_num(f / f0, nan=0.0)  # an abort keeps nothing
            rows.append((body, variant, len(f), float(np.mean(f == f0)), float(np.mean(r >= 0.75)), float(np.median(r)),
                         kept_floor, aborted))
            print(rows[-1], flush=True)
        if body == "def":
            for variant in ("stock", "double", "axis_angle"):
                ode, prog = progs[body][variant]
                src = work / ("harness_trace_double.cpp" if variant == "double" else "harness_trace.cpp")
                exe = compile_harness(ode_dir, ode, prog, src, work / f"t_{variant}")
                one = work / "w40.txt"
                np.savetxt(one, d["genomes"][TRACE_ROW:TRACE_ROW + 1], fmt="%.17g")
                sh(f"{exe} {one} {work / 'w40.out'} 0 2400 {work / f'trace_{variant}.txt'} > /dev/null", work)
                t = np.loadtxt(work / f"trace_{variant}.txt")
                av = t[:, 29:38].reshape(len(t), 3, 3)  # hip block L, hip block R, torso; x y z
                rel = av[1:, 0, 0] - av[1:, 2, 0]
                traces[variant] = (float(np.std(rel)), float(np.corrcoef(rel[1:], rel[:-1])[0, 1]), av[1:7, 0, 0])
    write(args.out, rows, traces)


def write(out: Path, rows: list, traces: dict) -> None:
    lines = [f"# The original's walkers replayed by variants of the original program ({datetime.date.today()})", "",
             "`python scripts/evidence/fidelity_ode_variants.py ODE_DIR` (its docstring says what each variant changes). "
             "Walkers: tests/data/fidelity/lineages_{def,sq,bt}.npz; kept = share keeping >= 75 % of the stock program's "
             "distance, as the project's replay is judged (results/fidelity/lineages.md); the last column is the stock "
             "program started 1 um higher (its own chaos floor).", "",
             "| body | variant | walkers | bit-identical | kept | median ratio | 1 um floor kept | ODE aborted |",
             "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {b} | {v} | {n} | {same:.0%} | {kept:.0%} | {med:.2f} | {floor:.0%} | {ab} |"
              for b, v, n, same, kept, med, floor, ab in rows]
    lines += ["", f"Hip block L's roll rate relative to the torso, def walker {TRACE_ROW} (lineage 3), steps 1-2400:", "",
              "| variant | rms (rad/s) | lag-1 correlation | steps 1-6 (rad/s) |", "|---|---|---|---|"]
    lines += [f"| {v} | {rms:.4f} | {ac:+.2f} | {' '.join(f'{x:+.3f}' for x in first)} |"
              for v, (rms, ac, first) in traces.items()]
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
