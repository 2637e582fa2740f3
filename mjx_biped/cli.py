"""Command line: ``mjx-biped evolve CONFIG [--set KEY=VALUE ...] [--runs R] [--seed S] [--out DIR] [--resume]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import runs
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
    e.add_argument("--preload", metavar="DIR", help="seed run r's controllers from winner r of this finished experiment")
    b = sub.add_parser("bench", help="time the batched rollout (MJX) against native MuJoCo")
    b.add_argument("--bodies", nargs="+", default=["def"], help="body topologies (default: def)")
    b.add_argument("--batches", nargs="+", type=int, default=[150, 3000, 21000], help="worlds per batched step")
    b.add_argument("--steps", type=int, default=1000, help="physics steps per timing (default 1000)")
    b.add_argument("--no-native", action="store_true", help="skip the native MuJoCo comparison")
    b.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    b.add_argument("--out", help="append JSON records to this file")
    return p


def _bench(args) -> int:
    from . import config

    try:
        overrides = dict(parse_override(s) for s in args.overrides)
        for body in args.bodies:
            config.resolve(overrides={"body.morphology": body, **overrides})
        if any(b < 1 for b in args.batches) or args.steps < 1:
            raise ConfigError("--batches/--steps: must be >= 1")
    except ConfigError as e:
        print(f"mjx-biped: error: {e}", file=sys.stderr)
        return 2
    from . import runtime

    runtime.configure()
    from . import benchmark

    benchmark.run(args.bodies, args.batches, args.steps, args.out, native=not args.no_native, overrides=overrides)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "bench":
        return _bench(args)
    try:
        overrides = dict(parse_override(s) for s in args.overrides)
        if args.runs is not None:
            overrides["runs"] = args.runs
        if args.seed is not None:
            overrides["seed"] = args.seed
        if args.preload is not None:
            overrides["preload"] = args.preload
        cfg = load(args.config, overrides)
        if cfg.preload and not args.resume:
            try:
                runs.read_winners(cfg.preload, cfg.runs)
            except runs.RunsError as e:
                raise ConfigError(f"preload: {e}") from e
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
