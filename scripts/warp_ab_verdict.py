"""The verdict of `scripts/gpu_run.sh warp-ab`: MJX-Warp's one-call step (sim.warp_step = "merged") against today's.

    python scripts/warp_ab_verdict.py WARP_AB.jsonl

Per body and batch: ms per step merged / separate and their ratio (bench records, physics.step warp-merged /
warp-separate); bench-physics of warp_merged:4/8 and of a warp:4/8 repeat against warp:4/8 (Spearman, median
relative difference). Adopt (exit 0, "adopt") when merged is faster by at least MIN_GAIN at every size and its
Spearman is within FLOOR_MARGIN of the repeat's (Warp's run-to-run floor); else exit 1, "keep separate", saying why.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

MIN_GAIN = 0.05      # at least 5 % less time per step at every size measured
FLOOR_MARGIN = 0.01  # merged's rank correlation at most this far under the repeat's


def verdict(records: list[dict]) -> tuple[bool, list[str]]:
    """(adopt?, lines) from warp-ab's records."""
    steps: dict[tuple, dict] = {}
    for r in records:
        step = r.get("physics", {}).get("step", "")
        if r.get("engine") == "mjx" and step in ("warp-merged", "warp-separate") \
                and r.get("physics", {}).get("joint_compliance") != "ode_rows":
            steps.setdefault((r["body"], r["batch"]), {})[step] = r["latency_ms"]
    lines, adopt = [], True
    pairs = {k: v for k, v in sorted(steps.items()) if len(v) == 2}
    if not pairs:
        return False, ["no pair of merged and separate bench records"]
    for (body, batch), v in pairs.items():
        ratio = v["warp-merged"] / v["warp-separate"]
        adopt &= ratio <= 1 - MIN_GAIN
        lines.append(f"{body} {batch} worlds: merged {v['warp-merged']:.3f} / separate {v['warp-separate']:.3f} ms per step "
                     f"({ratio:.3f}x)")
    phys = {r["setting"]: r for r in records if "setting" in r and r.get("reference") == "warp:4/8"}
    if "warp_merged:4/8" in phys and "warp:4/8" in phys:
        m, rep = phys["warp_merged:4/8"], phys["warp:4/8"]
        ok = m["spearman"] >= rep["spearman"] - FLOOR_MARGIN
        adopt &= ok
        lines.append(f"bench-physics vs warp:4/8: merged spearman {m['spearman']:.4f} (median rel diff "
                     f"{m['median_rel_diff']:.2e}), a repeat {rep['spearman']:.4f} ({rep['median_rel_diff']:.2e})"
                     + ("" if ok else ": merged under the run-to-run floor"))
    else:
        adopt = False
        lines.append("no bench-physics records of warp_merged:4/8 and a warp:4/8 repeat: not judged")
    return adopt, lines


def main() -> int:
    path = Path(sys.argv[1])
    adopt, lines = verdict([json.loads(line) for line in path.read_text().splitlines() if line.strip()])
    for line in lines:
        print(f"warp-ab: {line}")
    print("warp-ab: adopt sim.warp_step = merged" if adopt else "warp-ab: keep sim.warp_step = separate")
    return 0 if adopt else 1


if __name__ == "__main__":
    sys.exit(main())
