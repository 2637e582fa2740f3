"""The verdict of `scripts/gpu_run.sh warp-ab` / `split-ab` / `loop-ab`: an MJX-Warp speed lever against the step
it would replace. `--step merged|split`: sim.warp_step (one Warp call per step, or MuJoCo Warp's step cut where the
controller acts) against "separate"; `--step chunk` (a chunk of steps per Warp call, the controller in Warp) against
"split"; `--solver-loop fixed`: sim.warp_solver_loop = "fixed" (the solver's
iterations as a fixed loop) against "conditional", both on the split step; `--graph xla`: sim.warp_graph = "xla"
(XLA recording each Warp call, the fixed loop) against Warp's own graphs, `--graph xla-loops` the same run with
XLA's command buffers over while loops (`graph-ab`'s XLA_FLAGS, told by "+WHILE" in a record's xla_flags).

    python scripts/warp_ab_verdict.py WARP_AB.jsonl [--step merged|split|chunk | --solver-loop fixed | --graph xla|xla-loops]

Per body and batch: ms per step candidate / baseline and their ratio (bench records, by physics.step or
physics.solver_loop; a fixed few graph captures per run spread over a generation's steps: generation_latency);
bench-physics of the candidate's setting and of a repeat of the baseline's against the baseline's (Spearman, median
relative difference). Adopt (exit 0, "adopt") when the candidate is faster by at least
MIN_GAIN at every size and its Spearman is within FLOOR_MARGIN of the repeat's (Warp's run-to-run floor); else exit
1, "keep", saying why.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

MIN_GAIN = 0.05      # at least 5 % less time per step at every size measured
FLOOR_MARGIN = 0.01  # the candidate's rank correlation at most this far under the repeat's
GENERATION_STEPS = 12_000  # one call of the evolution's program: a 60 s episode at 0.005 s a step


def generation_latency(r: dict) -> float:
    """A bench record's ms per step over one call of the evolution's program (GENERATION_STEPS steps).

    A Warp graph captured again when XLA hands a call new buffers costs its capture's host time (bench's
    ``warp_host_ms``: for the chunk step a whole chunk's launches) once per program call, which a bench run of fewer
    steps counts against fewer steps. Where the run captured a fixed few graphs (``warp_host_runs`` at most 2: not
    one per call), that time is spread over a generation's steps instead; otherwise (captures growing with the
    calls, a CPU, where every call runs its body, or no record of them) the bench's own latency."""
    runs, host = r.get("warp_host_runs"), r.get("warp_host_ms")
    if runs is None or host is None or runs > 2:
        return r["latency_ms"]
    return r["latency_ms"] - host / r["steps"] + host / GENERATION_STEPS


@dataclass(frozen=True)
class Lever:
    """What one A/B compares: records whose ``physics[key]`` is ``candidate`` against ``baseline`` (the others'
    physics equal to ``where``), and the bench-physics settings that stand for each."""
    field: str       # the config field, for the verdict's last line
    key: str         # the bench record's physics key
    candidate: str
    baseline: str
    setting: str     # bench-physics setting of the candidate
    reference: str   # ... of the baseline (the reference, and its repeat the run-to-run floor)
    where: tuple = ()
    loops: bool | None = None  # the candidate's records with XLA's command buffers over loops (None: either)
    flags: str = ""  # what the candidate needs beside the field, for the verdict's last line

    def name(self, value: str) -> str:
        """A record's value as the config field spells it (``warp-split`` -> ``split``)."""
        return value.removeprefix("warp-")


def step_lever(step: str) -> Lever:
    """sim.warp_step = ``step`` against the three-call step, bench-physics against warp:4/8 (the three calls);
    "chunk" against "split", the default it would replace, both at ``sim.matmul = float32`` (chunk's kernels compute
    the controller's products at float32, the split step's XLA at the run's sim.matmul: TF32 by default on a GPU),
    bench-physics against warp_split32:4/8."""
    if step == "chunk":
        return Lever("sim.warp_step", "step", "warp-chunk", "warp-split", "warp_chunk:4/8", "warp_split32:4/8",
                     where=(("matmul", "float32"),))
    return Lever("sim.warp_step", "step", f"warp-{step}", "warp-separate", f"warp_{step}:4/8", "warp:4/8")


def loop_lever(loop: str) -> Lever:
    """sim.warp_solver_loop = ``loop`` against the conditional loop, both on the split step (the default)."""
    return Lever("sim.warp_solver_loop", "solver_loop", loop, "conditional", f"warp_split_{loop}:4/8", "warp_split:4/8",
                 where=(("step", "warp-split"),))


LOOPS = "+WHILE"  # in a record's xla_flags: XLA's command buffers take while loops (gpu_run.sh graph-ab)


def graph_lever(graph: str) -> Lever:
    """sim.warp_graph = "xla" (with the fixed solver loop it needs) against Warp's own graphs on the split step with
    the conditional loop, the default; ``graph`` "xla-loops": the candidate's records with XLA's command buffers
    over loops, "xla" those without."""
    loops = graph == "xla-loops"
    return Lever("sim.warp_graph", "graph", "xla", "warp", "warp_xla:4/8", "warp_split:4/8",
                 where=(("step", "warp-split"),), loops=loops,
                 flags=" (with sim.warp_solver_loop = fixed" + (", XLA_FLAGS " + LOOPS + " command buffers)" if loops else ")"))


def verdict(records: list[dict], lever: Lever | str = "merged", speed_only: bool = False) -> tuple[bool, list[str]]:
    """(adopt?, lines) from the A/B's records; ``lever`` what is compared (a sim.warp_step name: that step
    against separate); ``speed_only``: the times alone (whether the physics is worth measuring next)."""
    lv = step_lever(lever) if isinstance(lever, str) else lever
    cand, base = lv.name(lv.candidate), lv.name(lv.baseline)
    times: dict[tuple, dict] = {}
    raw: dict[tuple, dict] = {}
    for r in records:
        ph = r.get("physics", {})
        kind = ph.get(lv.key, "")
        looped = LOOPS in r.get("xla_flags", "")
        if lv.loops is not None and looped != (lv.loops and kind == lv.candidate):  # the baseline runs without
            continue
        if r.get("engine") == "mjx" and kind in (lv.candidate, lv.baseline) and ph.get("joint_compliance") != "ode_rows" \
                and all(ph.get(k) == v for k, v in lv.where):
            times.setdefault((r["body"], r["batch"]), {})[kind] = generation_latency(r)
            raw.setdefault((r["body"], r["batch"]), {})[kind] = r["latency_ms"]
    lines, adopt = [], True
    pairs = {k: v for k, v in sorted(times.items()) if len(v) == 2}
    if not pairs:
        return False, [f"no pair of {cand} and {base} bench records"]
    for (body, batch), v in pairs.items():
        ratio = v[lv.candidate] / v[lv.baseline]
        adopt &= ratio <= 1 - MIN_GAIN
        b = raw[(body, batch)]
        lines.append(f"{body} {batch} worlds: {cand} {v[lv.candidate]:.3f} / {base} {v[lv.baseline]:.3f} ms per step "
                     f"({ratio:.3f}x)" + ("" if b == v else f" over a generation's {GENERATION_STEPS:,} steps; the "
                                            f"bench's own {b[lv.candidate]:.3f} / {b[lv.baseline]:.3f} (graph captures "
                                            "counted against its steps)"))
    if speed_only:
        return adopt, lines
    phys = {r["setting"]: r for r in records if "setting" in r and r.get("reference") == lv.reference}
    if lv.setting in phys and lv.reference in phys:
        m, rep = phys[lv.setting], phys[lv.reference]
        ok = m["spearman"] >= rep["spearman"] - FLOOR_MARGIN
        adopt &= ok
        lines.append(f"bench-physics vs {lv.reference}: {cand} spearman {m['spearman']:.4f} (median rel diff "
                     f"{m['median_rel_diff']:.2e}), a repeat {rep['spearman']:.4f} ({rep['median_rel_diff']:.2e})"
                     + ("" if ok else f": {cand} under the run-to-run floor"))
    else:
        adopt = False
        lines.append(f"no bench-physics records of {lv.setting} and a {lv.reference} repeat: not judged")
    return adopt, lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("records", type=Path)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--step", choices=("merged", "split", "chunk"), default="merged")
    g.add_argument("--solver-loop", choices=("fixed",))
    g.add_argument("--graph", choices=("xla", "xla-loops"))
    p.add_argument("--speed", action="store_true",
                   help="judge the times alone: exit 0 ('faster') when the candidate is faster by MIN_GAIN at every size")
    a = p.parse_args()
    lv = graph_lever(a.graph) if a.graph else loop_lever(a.solver_loop) if a.solver_loop else step_lever(a.step)
    adopt, lines = verdict([json.loads(line) for line in a.records.read_text().splitlines() if line.strip()], lv,
                           speed_only=a.speed)
    for line in lines:
        print(f"warp-ab: {line}")
    if a.speed:
        print(f"warp-ab: {lv.name(lv.candidate)} faster at every size: measure its physics" if adopt
              else f"warp-ab: {lv.name(lv.candidate)} not {MIN_GAIN:.0%} faster at every size: keep "
                   f"{lv.field} = {lv.name(lv.baseline)}")
    else:
        print(f"warp-ab: adopt {lv.field} = {lv.name(lv.candidate)}{lv.flags}" if adopt
              else f"warp-ab: keep {lv.field} = {lv.name(lv.baseline)}")
    return 0 if adopt else 1


if __name__ == "__main__":
    sys.exit(main())
