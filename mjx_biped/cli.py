"""Command line: ``mjx-biped evolve CONFIG [--set KEY=VALUE ...] [--runs R] [--seed S] [--out DIR] [--resume]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .config import ConfigError, load, parse_override


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mjx-biped", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("evolve", help="evolve one condition (all its runs batched in one rollout)")
    e.add_argument("config", help="experiment file, e.g. configs/def.toml")
    e.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set ga.population=30 (repeatable)")
    e.add_argument("--runs", type=int, help="independent runs (overrides the file)")
    e.add_argument("--seed", type=int, help="random seed (overrides the file)")
    e.add_argument("--out", help="experiment directory (default: runs/CONDITION)")
    e.add_argument("--resume", action="store_true", help="continue the experiment in --out from its checkpoint")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        overrides = dict(parse_override(s) for s in args.overrides)
        if args.runs is not None:
            overrides["runs"] = args.runs
        if args.seed is not None:
            overrides["seed"] = args.seed
        cfg = load(args.config, overrides)
    except ConfigError as e:
        print(f"mjx-biped: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out or Path("runs") / cfg.condition)
    if not args.resume and ((out / "summary.json").exists() or (out / "checkpoint.npz").exists()):
        print(f"mjx-biped: error: --out {out}: already holds an experiment; use --resume or another directory",
              file=sys.stderr)
        return 2

    from . import runtime

    runtime.configure()
    from .experiment import CheckpointError, evolve

    try:
        evolve(cfg, out, resume=args.resume)
    except CheckpointError as e:
        print(f"mjx-biped: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
