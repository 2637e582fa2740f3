#!/usr/bin/env python3
"""Kernels per step of a jax.profiler trace (what `mjx-biped bench-anatomy --parts profile` writes, or
gpu_run.sh anatomy's anatomy-trace.tgz unpacked): one JSON line per trace found under each DIR.

    scripts/parse_trace.py DIR... [--steps 200] [--top 12]

Each line: Warp's and XLA's kernels per step (by kind: fusion, copy, select, memcpy, ...), kernel time,
busy time, span and idle time per step in us, and the kernels that take the most time
(mjx_biped.outputs.anatomy.parse_trace).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mjx_biped.outputs.anatomy import parse_trace  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", help="trace directories (or *.trace.json.gz files)")
    p.add_argument("--steps", type=int, default=200, help="physics steps the trace holds (default 200)")
    p.add_argument("--top", type=int, default=12, help="kernels listed by time (default 12)")
    args = p.parse_args(argv)
    found = 0
    for d in map(Path, args.dirs):
        files = [d] if d.is_file() else sorted(d.rglob("*.trace.json.gz"))
        for f in files:
            print(json.dumps({"dir": str(f.parent), **parse_trace(f, args.steps, args.top)}))
            found += 1
    if not found:
        print(f"parse_trace: no *.trace.json.gz under {' '.join(args.dirs)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
