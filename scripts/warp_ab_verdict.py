"""The verdict of `scripts/gpu_run.sh warp-ab` / `split-ab`: an MJX-Warp step (sim.warp_step = "merged", one Warp
call per step, or "split", MuJoCo Warp's step cut where the controller acts) against today's ("separate").

    python scripts/warp_ab_verdict.py WARP_AB.jsonl [--step merged|split]

Per body and batch: ms per step candidate / separate and their ratio (bench records, physics.step warp-STEP /
warp-separate); bench-physics of warp_STEP:4/8 and of a warp:4/8 repeat against warp:4/8 (Spearman, median
relative difference). Adopt (exit 0, "adopt") when the candidate is faster by at least MIN_GAIN at every size and
its Spearman is within FLOOR_MARGIN of the repeat's (Warp's run-to-run floor); else exit 1, "keep separate", saying why.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

MIN_GAIN = 0.05      # at least 5 % less time per step at every size measured
FLOOR_MARGIN = 0.01  # the candidate's rank correlation at most this far under the repeat's


def verdict(records: list[dict], step: str = "merged") -> tuple[bool, list[str]]:
    """(adopt?, lines) from the A/B's records, ``step`` the candidate (sim.warp_step)."""
    cand = f"warp-{step}"
    steps: dict[tuple, dict] = {}
    for r in records:
        kind = r.get("physics", {}).get("step", "")
        if r.get("engine") == "mjx" and kind in (cand, "warp-separate") \
                and r.get("physics", {}).get("joint_compliance") != "ode_rows":
            steps.setdefault((r["body"], r["batch"]), {})[kind] = r["latency_ms"]
    lines, adopt = [], True
    pairs = {k: v for k, v in sorted(steps.items()) if len(v) == 2}
    if not pairs:
        return False, [f"no pair of {step} and separate bench records"]
    for (body, batch), v in pairs.items():
        ratio = v[cand] / v["warp-separate"]
        adopt &= ratio <= 1 - MIN_GAIN
        lines.append(f"{body} {batch} worlds: {step} {v[cand]:.3f} / separate {v['warp-separate']:.3f} ms per step "
                     f"({ratio:.3f}x)")
    phys = {r["setting"]: r for r in records if "setting" in r and r.get("reference") == "warp:4/8"}
    if f"warp_{step}:4/8" in phys and "warp:4/8" in phys:
        m, rep = phys[f"warp_{step}:4/8"], phys["warp:4/8"]
        ok = m["spearman"] >= rep["spearman"] - FLOOR_MARGIN
        adopt &= ok
        lines.append(f"bench-physics vs warp:4/8: {step} spearman {m['spearman']:.4f} (median rel diff "
                     f"{m['median_rel_diff']:.2e}), a repeat {rep['spearman']:.4f} ({rep['median_rel_diff']:.2e})"
                     + ("" if ok else f": {step} under the run-to-run floor"))
    else:
        adopt = False
        lines.append(f"no bench-physics records of warp_{step}:4/8 and a warp:4/8 repeat: not judged")
    return adopt, lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("records", type=Path)
    p.add_argument("--step", choices=("merged", "split"), default="merged")
    a = p.parse_args()
    adopt, lines = verdict([json.loads(line) for line in a.records.read_text().splitlines() if line.strip()], a.step)
    for line in lines:
        print(f"warp-ab: {line}")
    print(f"warp-ab: adopt sim.warp_step = {a.step}" if adopt else "warp-ab: keep sim.warp_step = separate")
    return 0 if adopt else 1


if __name__ == "__main__":
    sys.exit(main())
