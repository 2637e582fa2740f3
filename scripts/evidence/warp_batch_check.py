"""Per-world bodies on MJX-Warp against bodies compiled alone, on the device at hand (issue 45's GPU test failed).

`pytest -m gpu` (scripts/gpu_run.sh gpu-tests, 2026-12-24 on an H200) found def's and bt's mapped worlds 1-2.5 apart
from the same bodies compiled alone within 0.25 s, where Warp's CPU backend agrees to 1e-5. This takes it apart:

- ``fields-def``, ``fields-bt``: the body map's fields computed on the device against MuJoCo's compile of the same
  bodies (once per body: the map is JAX on either implementation), the largest relative difference per field;
- ``legs``: the protocol's own path (sq with the leg gene: model.LegFields, per-world fields given to the program,
  as the lanes' sq-r runs them) against each multiplier's model compiled alone;
- ``morph-def``, ``morph-bt``: the body map (fields mapped inside the program), as the GPU test does;
- ``fitness-def``, ``fitness-bt``: the evolution's own path (rollout.make_evaluate with the body map, no early exit):
  each world's fitness and steps lived against its body alone (at 1 s chaos parts strong-reflex walkers by
  centimetres even on the CPU; ``--set sim.lifetime=0.25`` keeps to the window where they agree);

each on MJX-Warp with MJX's default graph mode (WARP on a GPU), with graph modes NONE and WARP_STAGED_EX, and on
MJX-JAX; per case the largest |qpos difference| per world over the first 0.25 s and at step 1, whether the batched
worlds move at all, world 1's first qpos values batched and alone, and every batched world's distance to every
alone world at 0.1 s. One JSON line per case to --out, with the worlds, the bodies alone and XLA's optimisation
level (tests/conftest.py's -O0, or XLA's default with MJX_BIPED_TEST_FULL_OPT=1 as `gpu-tests` runs pytest).

On one H200 (2026-12-24, session 22, `gpu_run.sh warp-ab`: 16 worlds, 2 alone, -O0) every Warp case agreed: the
leg fields within 3.8e-7 over 0.25 s, def's and bt's body maps within 1.3e-5 and 3.6e-5, graph modes WARP and NONE
the same (results/gpu/2026-12-24-h200-s22/). What differed from the failed test: 64 worlds, 64 bodies alone, XLA's
default optimisation and MPS beside the lanes. On one H100 (2026-12-25, session 24, `gpu_run.sh gpu-tests`, the split
step): at 64 worlds and XLA's default optimisation the mapped worlds' qpos is all zeros from step 1 on (the failed
test's numbers exactly), and each process's first Warp case fails in warp-lang's graph capture ("unknown stream");
`gpu_run.sh warp-diag` ran one setting per process (session 25, results/gpu/2026-12-25-h100-s25/): with the streams
Warp did not create kept registered (now backend.keep_external_streams, always) or Python's GC off, no process failed
so; the zeros stayed at 64 worlds and XLA's default optimisation (3 of 3 processes), and the evolution's own path
(``fitness-def``, 64 worlds, the same optimisation) agreed with each body alone to 2.3e-6 per world. Its second round
takes the trajectories' zeros apart (the job's header).

    python scripts/evidence/warp_batch_check.py [--worlds 16] [--alone 6] [--set KEY=VALUE ...] [--out FILE.jsonl]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

root = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(root), str(root / "tests")]

import jax  # noqa: E402
import numpy as np  # noqa: E402

from conftest import TINY  # noqa: E402
from mjx_biped import config  # noqa: E402
from mjx_biped.physics import backend, body_genes, model, rollout  # noqa: E402
from test_warp import EARLY, mapped_and_alone, mapped_genes, strong_reflexes  # noqa: E402


def _compare(batched, alone, label, t0):
    """One record: batched (steps+1, N, nq) against alone (steps+1, K, nq), the first K worlds."""
    k = alone.shape[1]
    err = np.abs(batched[:, :k] - alone).max(axis=-1).T  # (K, steps+1)
    moved = np.abs(batched - batched[:1]).max(axis=(0, 2))
    diff = np.abs(batched[: EARLY + 1, :k] - alone[: EARLY + 1])  # (steps, K, nq): where the worlds part
    first = [int(np.argmax(diff[:, i].max(axis=-1) > 1e-3)) if diff[:, i].max() > 1e-3 else -1 for i in range(k)]
    return {"case": label, "backend": jax.default_backend(), "device": jax.devices()[0].device_kind,
            "early_max_per_world": [float(x) for x in err[:, : EARLY + 1].max(axis=1)],
            "step1_max": float(err[:, 1].max()), "step0_max": float(err[:, 0].max()),
            "batched_moved_min": float(moved.min()), "alone_moved_min": float(np.abs(alone - alone[:1]).max(axis=(0, 2)).min()),
            "world1_batched_q0_q1": [batched[0, 1, :8].tolist(), batched[1, 1, :8].tolist()],
            "world1_alone_q0_q1": [alone[0, 1, :8].tolist(), alone[1, 1, :8].tolist()],
            "worst_qpos_index_per_world": [int(np.argmax(diff[:, i].max(axis=0))) for i in range(k)],
            "first_step_over_1mm_per_world": first,
            "world1_batched_vs_alone_at_first_parting": (
                [batched[max(first[1], 0), 1].tolist(), alone[max(first[1], 0), 1].tolist()] if k > 1 else None),
            # batched world i (row) against alone world j (column) at 0.1 s: a misindexed field matches another column
            "cross_at_0.1s": np.abs(batched[20, :k, None] - alone[20, None]).max(axis=-1).tolist(),
            # steps after the start at which a batched world's whole qpos is 0 (outputs never written)
            "batched_zero_state_fraction": float(np.mean(np.all(batched[1:] == 0, axis=-1))),
            "finite": bool(np.isfinite(batched).all()), "seconds": round(time.perf_counter() - t0, 1)}


def fields(body, n, k):
    """The body map's fields on this device (``n`` worlds' genes, test_warp.mapped_genes' draw) against
    MuJoCo's compile of the first ``k`` bodies: per field the largest |difference| over its scale (the suite's
    test_map_equals_mujocos_compile_of_each_body asserts 2e-6, 1e-4 for fields from M^-1, on the CPU)."""
    cfg, bm, values = mapped_genes(body, n, "auto")
    got = jax.jit(jax.vmap(bm.fields_of))(jax.numpy.asarray(values))
    worst = {}
    for i in range(k):
        ref, _ = body_genes.build(cfg, dict(zip(bm.layout.names, values[i].tolist())))
        for f in bm.fields:
            a, b = np.asarray(got[f][i], np.float64), np.asarray(getattr(ref, f), np.float64)
            if f == "body_iquat":  # a principal frame: any sign of the quaternion
                a, b = np.abs(a), np.abs(b)
            worst[f] = max(worst.get(f, 0.0), float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-9)))
    return {"case": f"fields-{body}", "backend": jax.default_backend(), "device": jax.devices()[0].device_kind,
            "worst_relative_per_field": worst, "worst": max(worst.values())}


def legs(n, k, impl, graph, over=None, record="before"):
    """sq with the leg gene, per-world fields as inputs (the protocol's sq-r path) against each model alone."""
    cfg = config.resolve(overrides={**TINY, "sim.impl": impl, "runs": 1, "ga.population": n,
                                    "body.morphology": "sq", "body.leg_gene": True, **(over or {})})
    lf = model.LegFields(cfg)
    mults = np.linspace(1.0, 2.0, n)
    mx = backend.put_model_of(lf.m1, cfg, graph)
    mb, axes = model.batch_model(mx, lf(mults))
    w = strong_reflexes(n)
    run = rollout.make_trajectories(cfg, lf.idx, cfg.n_steps, mj_model=lf.m1, model_axes=axes, record=record)
    batched = np.asarray(run(mb, backend.make_data(lf.m1), w)[0])
    alone = []
    for i in range(k):
        m, idx = model.build(cfg, float(mults[i]))
        one = rollout.make_trajectories(cfg, idx, cfg.n_steps, mj_model=m, record=record)
        alone.append(np.asarray(one(backend.put_model_of(m, cfg, graph), backend.make_data(m), w[i: i + 1])[0])[:, 0])
    return batched, np.stack(alone, 1)


def fitness(body, n, k, impl, graph, over=None):
    """The evolution's own path (rollout.make_evaluate, as evaluator.Evaluator builds it: the body map inside the
    program, the whole lifetime, no early exit) for ``n`` mapped bodies in one program against the first ``k``
    each compiled alone: (n,) and (k,) fitness, (n,) and (k,) steps lived."""
    cfg, bm, values = mapped_genes(body, n, impl, over)
    w = strong_reflexes(n)
    mx = backend.put_model_of(bm.m0, cfg, graph)
    run = rollout.make_evaluate(cfg, bm.idx, model_axes=model.batch_axes(mx, bm.fields), early_exit=False,
                                mj_model=bm.m0, body_map=bm.apply)
    out = run(mx, backend.make_data(bm.m0), w, jax.numpy.asarray(values))
    fit, steps = np.asarray(out.fitness), np.asarray(out.steps)
    alone_fit, alone_steps = [], []
    for i in range(k):
        m, idx = body_genes.build(cfg, dict(zip(bm.layout.names, values[i].tolist())))
        one = rollout.make_evaluate(cfg, idx, early_exit=False, mj_model=m)(
            backend.put_model_of(m, cfg, graph), backend.make_data(m), w[i: i + 1])
        alone_fit.append(float(np.asarray(one.fitness)[0]))
        alone_steps.append(int(np.asarray(one.steps)[0]))
    return fit, np.array(alone_fit), steps, np.array(alone_steps)


def _compare_fitness(fit, alone_fit, steps, alone_steps, label, t0):
    """One record of :func:`fitness`: per world |fitness difference| to its body alone, and the spread of the batch."""
    k = len(alone_fit)
    return {"case": label, "backend": jax.default_backend(), "device": jax.devices()[0].device_kind,
            "fitness_abs_diff_per_world": np.abs(fit[:k] - alone_fit).tolist(),
            "fitness_batched": fit[:k].tolist(), "fitness_alone": alone_fit.tolist(),
            "batched_fitness_spread": float(np.ptp(fit)), "steps_batched": steps[:k].tolist(),
            "steps_alone": alone_steps.tolist(), "finite": bool(np.isfinite(fit).all()),
            "seconds": round(time.perf_counter() - t0, 1)}


def _emit(rec: dict, shown: str, out: str | None, size: dict) -> None:
    """Print ``shown`` (a case's line) and append ``rec`` with ``size`` (worlds, alone), XLA's optimisation level
    (tests/conftest.py's -O0 unless MJX_BIPED_TEST_FULL_OPT is set), whether CUDA MPS is on (its pipe directory set)
    and XLA's memory fraction to ``out`` as one JSON line."""
    rec = {**rec, **size, "xla_opt": "default" if os.environ.get("MJX_BIPED_TEST_FULL_OPT") else "O0",
           "mps": bool(os.environ.get("CUDA_MPS_PIPE_DIRECTORY")),
           "mem_fraction": os.environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION")}
    print(shown, flush=True)
    if out:
        with open(out, "a") as f:
            f.write(json.dumps(rec) + "\n")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worlds", type=int, default=16)
    p.add_argument("--alone", type=int, default=6)
    p.add_argument("--cases", nargs="+", default=["fields-def", "fields-bt", "legs", "morph-def", "morph-bt"])
    p.add_argument("--modes", nargs="+", default=["warp", "warp:NONE", "warp:WARP_STAGED_EX", "jax"],
                   help="IMPL[:GRAPH][@PRECISION] (GRAPH: a warp-lang JaxCallableGraphMode, none: MJX's default; "
                        "PRECISION: highest, the programs' float32 products at full precision, no TF32 on a GPU: "
                        "sim.matmul = float32, which the programs trace with, e.g. jax@highest)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override for every case (e.g. sim.warp_step=separate), recorded with each case")
    p.add_argument("--out", default=None)
    p.add_argument("--no-gc", action="store_true", help="Python's cyclic garbage collector off (a hypothesis test)")
    p.add_argument("--record", choices=("after", "before"), default="before",
                   help="the trajectories' qpos stacked from the state each step starts from (the default) or from "
                        "each step's result (rollout.make_trajectories; 'after' stacked zeros at 64 Warp worlds)")
    a = p.parse_args()
    if a.no_gc:
        import gc

        gc.disable()
    over = dict(config.parse_override(kv) for kv in a.set)
    size = {"worlds": a.worlds, "alone": a.alone, "set": over, "no_gc": a.no_gc, "record": a.record,
            "warp_step": config.resolve(overrides=over).sim.warp_step}
    for case in a.cases:
        if case.startswith("fields-"):  # the map alone, once per body (it is JAX on any impl)
            rec = fields(case.split("-")[1], a.worlds, a.alone)
            _emit(rec, json.dumps(rec), a.out, size)
            continue
        for mode in a.modes:
            spec, _, precision = mode.partition("@")
            impl, _, graph = spec.partition(":")
            if precision not in ("", "highest"):
                p.error(f"--modes {mode}: the precision after @ can only be 'highest'")
            # The programs trace with sim.matmul's precision (rollout.make_trajectories), which an outer
            # jax.default_matmul_precision does not reach: "@highest" is the config's "float32".
            over_mode = {**over, "sim.matmul": "float32"} if precision else over
            t0 = time.perf_counter()
            try:
                if case == "legs":
                    rec = _compare(*legs(a.worlds, a.alone, impl, graph or None, over_mode, a.record), f"{case} {mode}", t0)
                elif case.startswith("fitness-"):
                    rec = _compare_fitness(*fitness(case.split("-")[1], a.worlds, a.alone, impl, graph or None, over_mode),
                                           f"{case} {mode}", t0)
                else:
                    rec = _compare(*mapped_and_alone(case.split("-")[1], a.worlds, impl, a.alone, graph or None,
                                                     over_mode, a.record), f"{case} {mode}", t0)
            except Exception as e:  # one failed case must not cost the others
                rec = {"case": f"{case} {mode}", "error": f"{type(e).__name__}: {e}"}
            if "error" in rec:
                shown = json.dumps(rec)
            elif "fitness_batched" in rec:
                d = rec["fitness_abs_diff_per_world"]
                shown = (f"{rec['case']:28s} |fitness - alone| per world median {np.median(d):.1e} "
                         f"max {max(d):.1e}  batch spread {rec['batched_fitness_spread']:.2e}  "
                         f"{rec['seconds']} s")
            else:
                shown = (f"{rec['case']:28s} early max/world median {np.median(rec['early_max_per_world']):.1e} "
                         f"max {max(rec['early_max_per_world']):.1e}  step0 {rec['step0_max']:.1e} step1 {rec['step1_max']:.1e}  "
                         f"moved min {rec['batched_moved_min']:.2e} (alone {rec['alone_moved_min']:.2e})  "
                         f"zero states {rec['batched_zero_state_fraction']:.2f}  {rec['seconds']} s")
            _emit(rec, shown, a.out, size)


if __name__ == "__main__":
    main()
