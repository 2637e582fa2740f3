"""Select and pack the fidelity reference set (called by scripts/evidence/fidelity_reference.sh).

``select``: the best TOP walkers of each GA run of the original program plus RANDOM generation-0-like
walkers, one 114-number genome per line (the harness's input) and a ``.labels`` file beside it.
``feet``: per walker and second, the steps with a foot on the floor (the harness's TRACE mode).
``pack``: those genomes with the original's numbers (harness output) into OUT/{sq,bt}.npz and
OUT/meta.json. Only genomes and the original's outputs are written, never its code.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
from pathlib import Path

import numpy as np

GENES = 114
RANDOM_SEED = 19
PROGRAM = {"sq": "body_remaster/main_sqbase.cpp @ a660dd8", "bt": "main_bigtuck.cpp @ f7e91c5"}


def random_genomes(n: int, body: str) -> np.ndarray:
    """Genomes drawn as the original's generation 0 (the paper's section 5.3)."""
    rng = np.random.default_rng([RANDOM_SEED, {"sq": 0, "bt": 1}[body]])
    g = rng.integers(-5, 6, size=(n, GENES)) / 100.0
    c0 = np.repeat(np.abs(rng.integers(-5, 6, size=-(-n // 10))) / 100.0, 10)[:n]
    s = rng.normal(c0[:, None], 0.01, size=(n, 6))
    g[:, 18::19] = np.where(s <= 0, 0.01, s)  # the program resets sigma <= 0 to 0.01 before evaluating
    return g


def _walkers(run_dir: Path, generation: int | None = None) -> np.ndarray:
    """(P, 1 + 114): the GA's own fitness and genes of the final generation (or of ``generation``, from the
    per-generation files of scripts/evidence/fidelity_def_program.sh's drivers), best first."""
    f = run_dir / ("walkers.txt" if generation is None else f"walkers_gen{generation}.txt")
    a = np.loadtxt(f, comments="#", ndmin=2)
    if a.shape[1] != 1 + GENES:
        raise SystemExit(f"{f}: expected {1 + GENES} columns, got {a.shape[1]}")
    return a


def select(a: argparse.Namespace) -> None:
    rows, labels = [], []
    for r in range(1, a.runs + 1):
        w = _walkers(Path(a.ga) / f"{a.body}_{r}")[: a.top]
        rows.append(w[:, 1:])
        labels += [f"evolved {r} {float(f)!r}" for f in w[:, 0]]
    rows.append(random_genomes(a.random, a.body))
    labels += ["random 0 nan"] * a.random
    g = np.concatenate(rows)
    np.savetxt(a.out, g, fmt="%.17g")
    Path(a.out + ".labels").write_text("\n".join(labels) + "\n")


def _harness(path: Path, n: int) -> dict[str, np.ndarray]:
    """The harness's output: index fitness field steps fell a1..a6 x@1s..x@60s, and its .extra file."""
    lines = [np.array(ln.split(), float) for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) != n:
        raise SystemExit(f"{path}: {len(lines)} results for {n} genomes")
    x = np.full((n, 60), np.nan)
    for i, ln in enumerate(lines):
        xs = ln[11:71]
        x[i, : len(xs)] = xs
    out = {"fitness": np.array([ln[1] for ln in lines]), "steps": np.array([ln[3] for ln in lines], np.int32),
           "fell": np.array([ln[4] for ln in lines], bool), "outputs1": np.array([ln[5:11] for ln in lines]), "x": x}
    extra = path.with_name(path.name + ".extra")
    if extra.exists():
        e = np.loadtxt(extra, ndmin=2)
        out["foot_share"] = e[:, 1] / e[:, 3]
        out["sphere_share"] = e[:, 2] / e[:, 3]
    return out


def feet(a: argparse.Namespace) -> None:
    """Per walker and second, the steps with a foot on the floor (the harness's TRACE mode, one
    walker at a time): OUT, one line of 60 counts per genome."""
    import subprocess
    import tempfile

    g = np.loadtxt(a.genomes, ndmin=2)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        one, tr = Path(tmp) / "one.txt", Path(tmp) / "trace.txt"
        for k, genome in enumerate(g):
            np.savetxt(one, genome[None], fmt="%.17g")
            subprocess.run([a.harness, str(one), str(Path(tmp) / "out.txt"), "0", "12001", str(tr)],
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            t = np.loadtxt(tr, usecols=(0, 21, 22), ndmin=2)   # age, left foot, right foot
            down = (t[:, 1] + t[:, 2]) > 0
            second = ((t[:, 0] - 1) // 200).astype(int)
            rows.append(np.bincount(second[second < 60], weights=down[second < 60], minlength=60)[:60])
    np.savetxt(a.out, np.array(rows), fmt="%d")


def _run_meta(run_dir: Path) -> dict:
    fit = sorted(run_dir.glob("*_fitness.csv"))
    curve = [float(ln.split(",")[1]) for ln in fit[0].read_text().splitlines()[1:]] if fit else []
    epoch = (run_dir / "start_epoch.txt").read_text().strip() if (run_dir / "start_epoch.txt").exists() else ""
    return {"file_seed": fit[0].name.split("_")[0] if fit else "", "start_epoch": int(epoch) if epoch else None,
            "best_per_generation": curve}


def pack(a: argparse.Namespace) -> None:
    from scipy.stats import spearmanr

    work, out = Path(a.work), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"made_by": "scripts/evidence/fidelity_reference.sh GIT_DIR WORK (scripts/evidence/fidelity_pack.py)",
            "date": datetime.date.today().isoformat(), "bodies": {}}
    if a.git_dir:
        head = subprocess.run(["git", "--git-dir", a.git_dir, "rev-parse", "HEAD"], capture_output=True, text=True)
        meta["solomon_reimp_head"] = head.stdout.strip()
    for body in ("sq", "bt"):
        g = np.loadtxt(work / f"{body}_genomes.txt", ndmin=2)
        lab = [ln.split() for ln in (work / f"{body}_genomes.txt.labels").read_text().splitlines()]
        n = len(g)
        ref = _harness(work / f"{body}_ode.txt", n)
        z = _harness(work / f"{body}_startz.txt", n)
        dbl = _harness(work / f"{body}_double.txt", n)
        evolved = np.array([k == "evolved" for k, _, _ in lab])
        ref["foot_per_second"] = np.loadtxt(work / f"{body}_feet.txt", ndmin=2).astype(np.int16)
        np.savez_compressed(
            out / f"{body}.npz", genomes=g, evolved=evolved, run=np.array([int(r) for _, r, _ in lab], np.int8),
            ga_fitness=np.array([float(f) for _, _, f in lab]), fitness_startz=z["fitness"],
            fitness_double=dbl["fitness"], **ref)
        rho = {"all": float(spearmanr(ref["fitness"], z["fitness"])[0]),
               "evolved": float(spearmanr(ref["fitness"][evolved], z["fitness"][evolved])[0])}
        meta["bodies"][body] = {
            "program": PROGRAM[body], "walkers": int(n), "evolved": int(evolved.sum()),
            "random": int((~evolved).sum()), "random_seed": RANDOM_SEED,
            "ga_runs": {str(r): _run_meta(Path(a.ga) / f"{body}_{r}") for r in range(1, a.runs + 1)},
            "top_per_run": a.top,
            "median_fitness_evolved": float(np.median(ref["fitness"][evolved])),
            "median_fitness_random": float(np.median(ref["fitness"][~evolved])),
            "foot_share_evolved": float(np.mean(ref["foot_share"][evolved])),
            "chaos_floor_spearman_startz_1um": rho,
            "spearman_double_precision_ode": {
                "all": float(spearmanr(ref["fitness"], dbl["fitness"])[0]),
                "evolved": float(spearmanr(ref["fitness"][evolved], dbl["fitness"][evolved])[0])},
        }
    (out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("select")
    s.add_argument("--body", required=True, choices=("sq", "bt"))
    s.add_argument("--ga", required=True)
    s.add_argument("--runs", type=int, default=2)
    s.add_argument("--top", type=int, default=30)
    s.add_argument("--random", type=int, default=40)
    s.add_argument("--out", required=True)
    k = sub.add_parser("pack")
    for f in ("--work", "--ga", "--out"):
        k.add_argument(f, required=True)
    k.add_argument("--runs", type=int, default=2)
    k.add_argument("--top", type=int, default=30)
    k.add_argument("--git-dir", default="")
    f = sub.add_parser("feet")
    for k in ("--harness", "--genomes", "--out"):
        f.add_argument(k, required=True)
    a = p.parse_args()
    {"select": select, "pack": pack, "feet": feet}[a.cmd](a)


if __name__ == "__main__":
    main()
