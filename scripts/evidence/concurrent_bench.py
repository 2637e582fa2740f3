"""One of several episode programs timed side by side on one GPU, all timed over the same window (issue 44's stage 2).

The protocol's second stage runs sq-p beside bt-p, one condition of 3,000 worlds per process: half the worlds of
the first stage's lanes, where a step's fixed cost dominates. Whether more, smaller processes under CUDA MPS would
do more is measured by starting N of these (``scripts/gpu_run.sh stage2-ab``). Each builds the GA's episode
(benchmark.rollout_program: random walkers, early exit off) and runs it once, then waits until all N have done so
(a file each in ``--barrier``), runs it ``--repeats`` times and appends one record (ms per step, world-steps per
second, the timed window's start and end) to ``--out``.

    python scripts/evidence/concurrent_bench.py --body sq --worlds 1500 --steps 4000 --barrier DIR --n 4 --id 0 \\
        [--repeats 3] [--layout NAME] [--set KEY=VALUE ...] --out FILE.jsonl
    python scripts/evidence/concurrent_bench.py --summarize FILE.jsonl   # per layout: world-steps/s summed

A layout's processes are comparable only where their windows overlap: the summary gives the shared fraction.
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import jax  # noqa: E402
import mujoco  # noqa: E402

from mjx_biped import config, runtime  # noqa: E402
from mjx_biped.outputs import benchmark  # noqa: E402


def wait_for_peers(barrier: Path, n: int, me: int, timeout_s: float) -> float:
    """Mark this process ready in ``barrier`` and wait until ``n`` are; the seconds waited."""
    barrier.mkdir(parents=True, exist_ok=True)
    (barrier / f"ready-{me}").touch()
    t0 = time.perf_counter()
    while len(list(barrier.glob("ready-*"))) < n:
        if time.perf_counter() - t0 > timeout_s:
            raise TimeoutError(f"{barrier}: {len(list(barrier.glob('ready-*')))} of {n} processes ready after {timeout_s} s")
        time.sleep(0.05)
    return time.perf_counter() - t0


def summarize(path: Path) -> list[str]:
    """Per layout (its records' ``layout``): the processes' world-steps per second summed, and the fraction of the
    longest window that all of them shared."""
    by: dict[str, list[dict]] = {}
    for line in path.read_text().splitlines():
        r = json.loads(line)
        by.setdefault(r.get("layout", ""), []).append(r)
    lines = []
    for name, rs in by.items():
        shared = min(r["window"][1] for r in rs) - max(r["window"][0] for r in rs)
        longest = max(r["window"][1] - r["window"][0] for r in rs)
        each = ", ".join(f"{r['body']} {r['batch']} {r['latency_ms']:.3f} ms" for r in rs)
        lines.append(f"stage2-ab: {name}: {len(rs)} processes, {sum(r['world_steps_per_s'] for r in rs) / 1e6:.2f} M "
                     f"world-steps/s ({each}); windows shared {max(shared, 0.0) / longest:.0%}")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--summarize", type=Path, help="print each layout's summed rate from this file, and stop")
    p.add_argument("--layout", default="", help="a name for the processes started together (the summary's key)")
    p.add_argument("--body", default="sq")
    p.add_argument("--worlds", type=int)
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--barrier", type=Path)
    p.add_argument("--n", type=int, help="processes side by side (the barrier's count)")
    p.add_argument("--id", type=int)
    p.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the others")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out")
    a = p.parse_args()
    if a.summarize:
        print("\n".join(summarize(a.summarize)))
        return
    missing = [f"--{k}" for k in ("worlds", "barrier", "n", "id", "out") if getattr(a, k) is None]
    if missing:
        p.error(f"needs {', '.join(missing)} (or --summarize FILE)")
    runtime.configure()
    over = {"body.morphology": a.body, **dict(config.parse_override(s) for s in a.overrides)}
    cfg = config.resolve(overrides=over)
    call = benchmark.rollout_program(cfg, a.worlds, a.steps)
    t0 = time.perf_counter()
    runtime.wait_for(call)
    first = time.perf_counter() - t0
    waited = wait_for_peers(a.barrier, a.n, a.id, a.timeout)
    start = time.time()
    t0 = time.perf_counter()
    for _ in range(a.repeats):
        out = runtime.wait_for(call)
    run = (time.perf_counter() - t0) / a.repeats
    rec = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "engine": "concurrent",
           "layout": a.layout, "body": a.body, "batch": a.worlds, "steps": a.steps, "repeats": a.repeats,
           "processes": a.n, "id": a.id, "latency_ms": 1e3 * run / a.steps, "world_steps_per_s": a.worlds * a.steps / run,
           "first_s": first, "waited_s": waited, "window": [start, time.time()],
           "all_steps_run": int(jax.numpy.max(out.steps)) == a.steps, "device": str(jax.devices()[0].device_kind),
           "jax": jax.__version__, "mujoco": mujoco.__version__, "overrides": over,
           "command": "python scripts/evidence/concurrent_bench.py " + " ".join(sys.argv[1:]),
           **benchmark.warp_settings(cfg, None, None)}
    with open(a.out, "a") as f:
        f.write(json.dumps(rec) + "\n")
    print(f"concurrent_bench {a.id}/{a.n}: {a.body} {a.worlds} worlds {rec['latency_ms']:.3f} ms/step "
          f"({rec['world_steps_per_s'] / 1e6:.2f} M world-steps/s; built {first:.0f} s, waited {waited:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
