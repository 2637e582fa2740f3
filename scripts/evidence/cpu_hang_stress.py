"""Stress test for issue 13: does a CPU run wedge XLA's thread pool (all threads waiting, 0 % CPU)?

Runs a workload again and again, each repetition in a fresh process, and calls a repetition hung
when its CPU time stops growing for ``--idle`` seconds (a real computation or compilation always
uses CPU); a hung process's native stacks are read with gdb (when installed) and the frames that
matter are counted (threads inside a LAPACK kernel, in ``ParallelBatchMap``, in a blocking wait).

Workloads:
  batch      the 400-world sq + sq-r batch of the smoke protocol (20 runs x 10 walkers x 2
             conditions, 1 s lifetime), evaluated ``--calls`` times: the shape that hung.
  reproduce  ``mjx-biped reproduce --scale smoke`` into a fresh directory.
  fitness    not a stress test: the same genomes (100 def and 100 sq walkers, 2 s) evaluated with
             LAPACK and with the fix, each in its own process (retried if it hangs); prints how far the
             fitness values differ (float rounding only, if the physics is unchanged).

``--linalg lapack`` keeps JAX's LAPACK lowerings of Cholesky / triangular solve (the state before
the fix); ``--linalg xla`` (default) is the project's fix (``mjx_biped.cpu_linalg``).

Usage:  python scripts/evidence/cpu_hang_stress.py --workload batch --linalg lapack --reps 30 --out results/cpu/x.txt
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def child(args) -> None:
    sys.path.insert(0, str(ROOT))
    from mjx_biped import runtime, genotype

    runtime.configure(args.cache, cpu_lapack=args.linalg == "lapack")
    import numpy as np

    from mjx_biped.evolution import evaluator
    from mjx_biped.studies import protocol

    if args.workload == "fitness":
        from mjx_biped import config

        res = {}
        for body in ("def", "sq"):
            cfg = config.resolve(overrides={"body.morphology": body, "runs": 1, "ga.population": 100,
                                            "sim.lifetime": 2.0})
            g = np.random.default_rng(args.seed).normal(0, 0.5, (1, 100, 114)).astype(np.float32)
            ev, ones = evaluator.Evaluator([cfg]), np.ones((1, 100, 2), np.float32)
            o = ev([g], [ones])[0]
            res[body], res[body + "_steps"] = np.asarray(o.fitness)[0], np.asarray(o.steps)[0]
            # Every weight moved by one float32 ulp: what a rounding-sized change alone does to these
            # walkers over 2 s (chaotic ones amplify it), the floor for comparing the two paths.
            res[body + "_ulp"] = np.asarray(ev([np.nextafter(g, np.float32(np.inf))], [ones])[0].fitness)[0]
        np.savez(args.save, **res)
        print("ok", flush=True)
        return
    if args.workload == "reproduce":
        with tempfile.TemporaryDirectory() as d:
            protocol.reproduce(Path(d) / "smoke", scale="smoke", log=lambda s: None)
        print("ok", flush=True)
        return
    cfgs = [protocol.condition_config(n, Path("/nonexistent"), "smoke") for n in ("sq", "sq-r")]
    ev = evaluator.Evaluator(cfgs)
    rng = np.random.default_rng(args.seed)
    size = genotype.layout_of(cfgs[0]).genome_size
    for _ in range(args.calls):
        genomes = [rng.normal(0, 1, (c.runs, c.ga.population, size)).astype(np.float32) for c in cfgs]
        bodies = [np.stack([rng.uniform(1, 2, (c.runs, c.ga.population)), np.full((c.runs, c.ga.population), 0.1)],
                           -1).astype(np.float32) for c in cfgs]
        ev(genomes, bodies)
    print("ok", flush=True)


def _cpu_seconds(pid: int) -> float:
    """utime + stime of a process and its finished children, in seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(x) for x in fields[11:15]) / os.sysconf("SC_CLK_TCK")


def _stacks(pid: int) -> str:
    if not shutil.which("gdb"):
        return ""
    r = subprocess.run(["gdb", "-p", str(pid), "-batch", "-ex", "thread apply all bt"],
                       capture_output=True, text=True, timeout=120)
    return r.stdout


def _summary(stacks: str) -> str:
    threads = re.split(r"\nThread \d+ ", stacks)[1:]
    lapack = sum(bool(re.search(r"lapack_\w+_ffi", t)) for t in threads)
    pbm = sum("ParallelBatchMap" in t for t in threads)
    wait = sum("BlockingCounter::Wait" in t for t in threads)
    ready = sum("BlockUntilReady" in t for t in threads)
    return (f"{len(threads)} threads; {lapack} in a lapack_*_ffi kernel, {pbm} in ParallelBatchMap, "
            f"{wait} in BlockingCounter::Wait, {ready} in BlockUntilReady")


def run_once(args, log) -> str:
    cmd = [sys.executable, __file__, "--child", "--workload", args.workload, "--linalg", args.linalg,
           "--calls", str(args.calls), "--cache", args.cache, "--seed", str(args.seed)] + \
        (["--save", args.save] if args.save else [])
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = last_t = time.time()
    last_cpu = 0.0
    while p.poll() is None:
        time.sleep(1.0)
        try:
            cpu = _cpu_seconds(p.pid)
        except (FileNotFoundError, ProcessLookupError):
            break
        now = time.time()
        if cpu > last_cpu + 0.05:
            last_cpu, last_t = cpu, now
        elif now - last_t > args.idle:
            st = _stacks(p.pid)
            p.kill()
            p.wait()
            log(f"  HUNG after {now - t0:.0f} s (no CPU for {args.idle:.0f} s): {_summary(st) if st else 'no gdb'}")
            if st and args.stacks:
                Path(args.stacks).write_text(st)
            return "hung"
        if now - t0 > args.timeout:
            p.kill()
            p.wait()
            log(f"  TIMEOUT after {now - t0:.0f} s (still using CPU)")
            return "timeout"
    out = p.stdout.read()
    if p.returncode == 0 and out.rstrip().endswith("ok"):
        log(f"  ok in {time.time() - t0:.1f} s")
        return "ok"
    log(f"  FAILED (exit {p.returncode}): {out[-2000:]}")
    return "failed"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workload", choices=("batch", "reproduce", "fitness"), default="batch")
    ap.add_argument("--save", help=argparse.SUPPRESS)
    ap.add_argument("--linalg", choices=("lapack", "xla"), default="xla")
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--calls", type=int, default=3, help="evaluations of the batch per repetition")
    ap.add_argument("--idle", type=float, default=20.0, help="seconds without CPU time that count as a hang")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per repetition before giving up")
    ap.add_argument("--cache", default=str(Path.home() / ".cache" / "mjx_biped" / "jax"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="append the log to this file")
    ap.add_argument("--stacks", help="write the native stacks of the last hung process here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args)
        return 0
    lines = []

    def log(s):
        print(s, flush=True)
        lines.append(s)

    log(f"# {datetime.now(timezone.utc).isoformat(timespec='seconds')}  {' '.join(sys.argv)}")
    log(f"# {os.cpu_count()} cores, XLA_FLAGS set by mjx_biped.runtime; python {sys.version.split()[0]}")
    if args.workload == "fitness":
        compare_fitness(args, log)
        _write(args.out, lines)
        return 0
    counts: dict[str, int] = {}
    for i in range(args.reps):
        log(f"rep {i + 1}/{args.reps}")
        r = run_once(args, log)
        counts[r] = counts.get(r, 0) + 1
    log(f"RESULT workload={args.workload} linalg={args.linalg}: {args.reps} repetitions, "
        + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    _write(args.out, lines)
    return 0


def _write(out: str | None, lines: list[str]) -> None:
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        with open(out, "a") as f:
            f.write("\n".join(lines) + "\n\n")


def compare_fitness(args, log) -> None:
    import numpy as np
    from scipy import stats

    res = {}
    with tempfile.TemporaryDirectory() as d:
        for linalg in ("lapack", "xla"):
            args.linalg, args.save = linalg, str(Path(d) / f"{linalg}.npz")
            for attempt in range(10):  # the LAPACK path may hang: try again
                log(f"{linalg}, attempt {attempt + 1}")
                if run_once(args, log) == "ok":
                    break
            with np.load(args.save) as z:
                res[linalg] = dict(z)
    for body in ("def", "sq"):
        lap = res["lapack"][body]
        for what, b in (("LAPACK vs the fix", res["xla"][body]),
                        ("LAPACK vs LAPACK with every weight 1 ulp larger (rounding alone)", res["lapack"][body + "_ulp"])):
            d = np.abs(lap - b)
            log(f"{body}, 100 genomes, 2 s, {what}: |fitness difference| max {d.max():.3g} m, 90th percentile "
                f"{np.percentile(d, 90):.3g} m, median {np.median(d):.3g} m; Spearman {stats.spearmanr(lap, b).statistic:.4f}")
        same_steps = np.mean(res["lapack"][body + "_steps"] == res["xla"][body + "_steps"])
        log(f"{body}: steps lived equal with and without LAPACK for {same_steps:.0%} of the walkers")


if __name__ == "__main__":
    sys.exit(main())
