"""Throughput of the protocol's lanes from their logs: condition-generations per minute, per lane and in all.

    python3 scripts/lanes_rate.py DIR [DIR ...]    (each DIR: one lanes call's lane-N.log files)

A lane's log (``reproduce --only LANE``) has one line per condition per generation, ``[sq] gen 127/500 ...
19.88 s/gen`` (a group of several conditions) or ``gen 457/500 ... 17.38 s/gen`` (a lane of one); a generation
advances each condition in it. Each lane's first generation (its compile or cache load) is left out; the rest
give the median s/gen, so a lane's rate is conditions per generation x 60 / that median. With two DIRs the
second's total is set against the first's (``scripts/gpu_run.sh lanes-ab``: grouped against split lanes).
Standard library only: it runs on the GPU machine.
"""

from __future__ import annotations

import re
import statistics
import sys
from pathlib import Path

GEN = re.compile(r"^(?:\[(?P<cond>[\w-]+)\] )?gen +(?P<gen>\d+)/\d+ .* (?P<sec>[\d.]+) s/gen")


def lane_rate(log: Path) -> dict | None:
    """``{"lane", "conditions", "generations", "s_per_gen", "per_min"}`` of one lane's log (None: no steady
    generation: it ran one generation or none)."""
    per_gen: dict[int, tuple[set, float]] = {}
    for line in log.read_text(errors="replace").splitlines():
        m = GEN.match(line.strip())
        if m:
            conds, _ = per_gen.setdefault(int(m["gen"]), (set(), float(m["sec"])))
            conds.add(m["cond"] or "")
    steady = sorted(per_gen)[1:]
    if not steady:
        return None
    conditions = statistics.median(len(per_gen[g][0]) for g in steady)
    sec = statistics.median(per_gen[g][1] for g in steady)
    return {"lane": log.stem, "conditions": conditions, "generations": len(steady), "s_per_gen": sec,
            "per_min": conditions * 60.0 / sec}


def call_rate(d: Path) -> tuple[list[dict], float]:
    """Every lane of one call and their summed condition-generations per minute."""
    lanes = [r for log in sorted(d.glob("lane-*.log")) if (r := lane_rate(log))]
    return lanes, sum(r["per_min"] for r in lanes)


def report(dirs: list[Path]) -> str:
    lines = ["| call | lane | conditions per generation | steady generations | s/gen (median) | "
             "condition-generations per minute |", "|---|---|---|---|---|---|"]
    totals = []
    for d in dirs:
        lanes, total = call_rate(d)
        totals.append(total)
        lines += [f"| {d.name} | {r['lane']} | {r['conditions']:g} | {r['generations']} | {r['s_per_gen']:.2f} | "
                  f"{r['per_min']:.2f} |" for r in lanes]
        lines.append(f"| {d.name} | all | | | | **{total:.2f}** |")
    if len(totals) == 2 and totals[0] > 0:
        ratio = totals[1] / totals[0]
        lines += ["", f"{dirs[1].name} against {dirs[0].name}: {ratio:.3f}x "
                  f"({'adopt it: at least 10 % faster' if ratio >= 1.10 else 'keep ' + dirs[0].name + ': under 10 % faster'})."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    sys.stdout.write(report([Path(a) for a in sys.argv[1:]]))
