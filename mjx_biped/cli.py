"""Command line: ``mjx-biped evolve CONFIG [--set KEY=VALUE ...] [--runs R] [--seed S] [--out DIR] [--resume]``,
``mjx-biped resume DIR [--set ga.generations=N]``, ``reproduce``, ``sweep``, ``analyze``, ... (``--help``)."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shlex
import signal
import sys
import tempfile
from pathlib import Path

from . import config
from .config import ConfigError, ExperimentConfig, load, parse_override
from .storage import runs
from .evolution.watchdog import DEFAULT_STALL_MINUTES, Stall

EXIT_STOPPED = 3  # stopped by --max-minutes before the end, checkpoint written: --resume continues
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT): the last checkpoint is intact, --resume continues
EXIT_TERMINATED = 143  # SIGTERM (128 + 15), stopped as Ctrl-C stops


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch system's stop, ``kill``), raised in the main thread: handled as Ctrl-C is."""


def _terminate(signum, frame):
    from . import runtime

    runtime.stop(Terminated)


def _interrupt(signum, frame):
    from . import runtime

    runtime.stop(KeyboardInterrupt)


def _flag_error(e: ConfigError, key: str = "") -> argparse.ArgumentTypeError:
    """argparse names the flag; the message keeps what follows the field's own name."""
    text = str(e)
    return argparse.ArgumentTypeError(text[len(key) + 2:] if key and text.startswith(f"{key}: ") else text)


def _field(key: str):
    """The type of a flag that sets config field ``key``: the field's own type and bounds (config.check)."""
    kind = type(config.default(key))

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None
        try:
            return config.check(key, value)
        except ConfigError as e:
            raise _flag_error(e, key) from None

    parse.__name__ = kind.__name__  # argparse: "invalid int value: ..."
    return parse


def _bounded(kind: type, lo: float, hi: float = math.inf, lo_open: bool = False, unit: str = ""):
    """The type of a numeric flag with its range, [lo, hi] (lo excluded with ``lo_open``)."""
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None
        if isinstance(v, float) and math.isnan(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not a number")
        if not (v > lo if lo_open else v >= lo) or not v <= hi:
            show = (lambda x: str(int(x))) if kind is int else (lambda x: f"{x:g}")  # 1000000, not 1e+06
            top = "inf" if hi == math.inf else show(hi)
            raise argparse.ArgumentTypeError(f"{show(v)} is out of range {'(' if lo_open else '['}{show(lo)}, {top}]{unit}")
        return v

    parse.__name__ = kind.__name__
    return parse


def _setting(text: str) -> str:
    """A bench-physics solver setting, ``[IMPL:]ITERATIONS/LS_ITERATIONS`` (config.parse_setting)."""
    try:
        config.parse_setting(text)
    except ConfigError as e:
        raise _flag_error(e) from None
    return text


def _scale(text: str) -> str:
    from .studies.protocol import SCALES

    if text not in SCALES:
        raise argparse.ArgumentTypeError(f"{text!r} is not one of {', '.join(SCALES)}")
    return text


def _lane(text: str) -> tuple[str, ...]:
    from .studies.protocol import check_only

    try:
        return check_only(tuple(n.strip() for n in text.split(",") if n.strip()))
    except ConfigError as e:
        raise _flag_error(e, "--only") from None


def _path(text: str) -> str:
    """A path given on the command line: not empty (``--out ''`` would name the working directory, or fall
    back to the default without a word)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is an empty path (a file or directory name is needed)")
    return text


def _graph(text: str) -> str:
    """A Warp graph mode name (backend.GRAPH_MODES)."""
    from .physics import backend

    try:
        return backend.check_graph(text)
    except ConfigError as e:
        raise _flag_error(e) from None


def _capacity(text: str) -> tuple[int, int]:
    """``CONTACTS/ROWS``: MJX-Warp's per-world buffer capacity (backend.check_capacity)."""
    from .physics import backend

    try:
        c, r = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected CONTACTS/ROWS per world, e.g. 24/40") from None
    try:
        return backend.check_capacity((c, r))
    except ConfigError as e:
        raise _flag_error(e) from None


def _warp_flags(p: argparse.ArgumentParser, several: bool) -> None:
    """MJX-Warp's levers for an A/B of a benchmark (the runs keep MJX's defaults)."""
    p.add_argument("--warp-graph", type=_graph, nargs="+" if several else None, metavar="MODE",
                   help="warp-lang's graph capture of each Warp call: NONE, JAX, WARP, WARP_STAGED, WARP_STAGED_EX "
                        f"(default: MJX's, WARP on a GPU{'; several: one measurement each' if several else ''})")
    p.add_argument("--warp-capacity", type=_capacity, metavar="CONTACTS/ROWS",
                   help="MJX-Warp's buffers per world: contacts (a shared buffer of worlds x CONTACTS) and constraint "
                        "rows (default: twice MJX-JAX's static sizes; an overflow fails the measurement)")


# outputs.anatomy.PARTS, named here without importing JAX
ANATOMY_PARTS = ("bare", "position", "warp", "testspeed", "profile", "census")
SEED = _field("seed")
LIFETIME = _field("sim.lifetime")
COUNT = _bounded(int, 1)
UNROLL = _bounded(int, 1, 64)
STEPS = _bounded(int, 1, config.max_steps(), unit=" (the longest lifetime, sim.lifetime, at the shortest sim.timestep)")


def _time_flags(p: argparse.ArgumentParser, again: str = "continue with --resume") -> None:
    """--max-minutes and --stall-minutes of a command that checkpoints."""
    p.add_argument("--max-minutes", type=_bounded(float, 0, lo_open=True), metavar="M",
                   help=f"checkpoint and stop before a generation would end past M minutes (exit code 3; {again})")
    p.add_argument("--stall-minutes", type=_bounded(float, 0), default=DEFAULT_STALL_MINUTES, metavar="M",
                   help="end the run (exit code 75, checkpoint intact) if a generation makes no progress for M "
                        "minutes with the process idle (default %(default)g; 0: off)")


def _version() -> str:
    """This package's version and the installed versions of what it runs on (read without importing them)."""
    from importlib import metadata

    def v(dist: str) -> str:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return "not installed"

    deps = ", ".join(f"{d} {v(d)}" for d in ("mujoco", "mujoco-mjx", "jax", "jaxlib", "warp-lang"))
    return f"mjx-biped {v('mjx_biped')} ({deps})"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mjx-biped", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=_version())
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("evolve", help="evolve one condition (all its runs batched in one rollout)")
    e.add_argument("config", type=_path, help="experiment file, e.g. configs/def.toml")
    e.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set ga.population=30 (repeatable)")
    e.add_argument("--runs", type=_field("runs"), help="independent runs (overrides the file)")
    e.add_argument("--seed", type=SEED, help="random seed (overrides the file)")
    e.add_argument("--out", type=_path, help="experiment directory (default: runs/CONDITION)")
    e.add_argument("--resume", action="store_true", help="continue the experiment in --out from its checkpoint")
    e.add_argument("--preload", type=_path, metavar="DIR",
                   help="seed run r's controllers from winner r of this finished experiment")
    _time_flags(e)
    rs = sub.add_parser("resume", help="continue an experiment, sweep or protocol from its directory alone (its "
                        "config.json, sweep.json or parts.jsonl says how)")
    rs.add_argument("dir", type=_path, help="the --out of evolve, sweep or reproduce")
    rs.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help=f"an experiment: only {', '.join(config.RESUME_SETTABLE)} (e.g. --set ga.generations=N "
                         "extends the run to N); a sweep or protocol: as its own command's --set")
    _time_flags(rs, "resume again")
    r = sub.add_parser("reproduce", help="run the paper's protocol (7 conditions x 20 runs) and analyse it")
    r.add_argument("--out", type=_path, default="runs/reproduction", help="protocol directory (default runs/reproduction)")
    r.add_argument("--scale", type=_scale, default="paper", help="paper (150 x 500 x 60 s), smoke (CPU minutes) or tiny")
    r.add_argument("--resume", action="store_true", help="continue a stopped protocol in --out")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    r.add_argument("--only", type=_lane, metavar="COND,...",
                   help="evolve only these conditions (a lane: several processes can share one GPU, e.g. def | "
                        "sq,sq-r,sq-p | bt,bt-r,bt-p, each preloaded condition starting once its source is done)")
    _time_flags(r)
    w = sub.add_parser("sweep", help="evolve every point of a parameter grid (batched by compiled program) and analyse it")
    w.add_argument("config", type=_path, help="experiment file, e.g. configs/sq.toml")
    w.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a swept config field: values, or the range KEY=A:B:N (N values from A to B); "
                        "repeatable, the grid is their product")
    w.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field at every point (repeatable)")
    w.add_argument("--runs", type=_field("runs"), help="independent runs per point (overrides the file)")
    w.add_argument("--out", type=_path, help="sweep directory (default: runs/sweep-CONDITION)")
    w.add_argument("--resume", action="store_true", help="continue the sweep in --out from its checkpoints")
    w.add_argument("--baseline", metavar="KEY=V,...",
                   help="the point the others are tested against (default: the config's own values, if on the grid)")
    _time_flags(w)
    a = sub.add_parser("analyze", help="figures, tables, statistics and REPORT.md from stored runs")
    a.add_argument("dir", type=_path, help="one experiment directory (summary.json at the top), a protocol directory holding "
                   "one sub-directory per condition, or a sweep directory")
    a.add_argument("--baseline", metavar="KEY=V,...", help="sweep directories: the point the others are tested against")
    a.add_argument("--beside", metavar="FILE", type=_path,
                   help="a reference-curves file (another system's runs of the same conditions, e.g. "
                   "results/fidelity/original-ga.json): their best fitness per generation beside ours in REPORT.md")
    xb = sub.add_parser("export-body", help="write a run's winner body as a standalone MJCF (MuJoCo's viewer opens it)")
    xb.add_argument("run_dir", type=_path, help="a finished run directory, e.g. runs/def-morph/run_000")
    xb.add_argument("--out", type=_path, help="MJCF file to write (default RUN_DIR/body.xml)")
    v = sub.add_parser("render", help="replay a run's winner natively: gait filmstrip PNG and mp4")
    v.add_argument("run_dir", type=_path, help="a run directory, e.g. runs/reproduction/def/run_000; or a finished condition "
                   "directory: its best winners' bodies side by side (bodies.png)")
    v.add_argument("--top", type=_bounded(int, 1, 50), default=4, help="a condition's winners shown side by side (default 4)")
    v.add_argument("--seconds", type=LIFETIME, default=5.0, help="time span of the filmstrip (default 5 s)")
    v.add_argument("--frames", type=_bounded(int, 1, 1000), default=8, help="snapshots in the filmstrip (default 8)")
    v.add_argument("--no-video", action="store_true", help="skip the mp4")
    v.add_argument("--out", type=_path, help="output directory (default: the run directory)")
    pc = sub.add_parser("bench-physics", help="admissibility of fast solver settings: fitness ranks vs a reference")
    pc.add_argument("exp_dir", type=_path, help="a finished (short) evolution whose final populations supply the genomes")
    pc.add_argument("--settings", nargs="+", type=_setting, default=["2/4", "3/6", "4/8"],
                    help="iterations/ls_iterations to test, on MJX-JAX (3/6) or MJX-Warp (warp:3/6)")
    pc.add_argument("--reference", type=_setting, default="8/16", help="high-accuracy setting (default 8/16)")
    pc.add_argument("--floor", type=_setting, metavar="SETTING",
                    help="a more accurate setting (e.g. 16/32): admissible = rho within 0.05 of rho(reference, floor)")
    pc.add_argument("--top", type=COUNT, default=3, help="genomes taken per run (best first)")
    pc.add_argument("--lifetime", type=LIFETIME, help="episode length in s (default: the experiment's)")
    pc.add_argument("--out", type=_path, help="append JSON records to this file")
    ev = sub.add_parser("evaluate", help="fall rate of a run's winner (or every run's) under perturbed starts")
    ev.add_argument("run_dir", type=_path, help="a finished run directory (runs/def/run_000) or condition directory (runs/def)")
    ev.add_argument("--trials", type=_bounded(int, 2, 1_000_000), default=100, help="number of starts (default 100)")
    ev.add_argument("--noise", type=_bounded(float, 0, 3.2, unit=" rad"), default=0.05,
                    help="s.d. of the start joint-angle noise in rad (default 0.05)")
    ev.add_argument("--seed", type=SEED, default=0, help="seed of the start noise (default 0)")
    ev.add_argument("--lifetime", type=LIFETIME, help="episode length in s (default: the run's)")
    ev.add_argument("--out", type=_path, help="JSON result file (default RUN_DIR/fall_rate.json)")
    ev.add_argument("--terrain", choices=("flat", "rough"), help="ground to test on (default: the run's own)")
    ev.add_argument("--terrain-seed", type=SEED, default=10_000,
                    help="trial i walks on the rough terrain of seed S + i (default 10000: held out from evolution)")
    ev.add_argument("--impl", type=_field("sim.impl"),
                    help="physics implementation to evaluate on: auto, jax or warp (default: the run's own sim.impl)")
    sc = sub.add_parser("score", help="fitness of given genomes (text file of 114-number lines, .npy or .json)")
    sc.add_argument("genomes", type=_path, help="GENOMES: one genome per line (harness format), a .npy array or a JSON list")
    sc.add_argument("--body", required=True, choices=("def", "sq", "bt"), help="body topology")
    sc.add_argument("--leg", type=_field("body.leg_multiplier"), help="leg multiplier in [1, 2] (default 1)")
    sc.add_argument("--lifetime", type=LIFETIME, help="episode length in s (default 60)")
    sc.add_argument("--engine", default="mjx", choices=("mjx", "native"), help="MJX (batched) or native MuJoCo")
    sc.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config field, e.g. --set sim.friction_model=coulomb (repeatable)")
    sc.add_argument("--out", type=_path, help="CSV file: index,fitness,fell,steps,foot_share (default: stdout)")
    b = sub.add_parser("bench", help="time the batched rollout (MJX) against native MuJoCo")
    b.add_argument("--bodies", nargs="+", type=_field("body.morphology"), default=["def"], help="body topologies (default: def)")
    b.add_argument("--batches", nargs="+", type=COUNT, default=[150, 3000, 21000], help="worlds per batched step")
    b.add_argument("--steps", type=STEPS, default=1000, help="physics steps per timing (default 1000)")
    b.add_argument("--no-native", action="store_true", help="skip the native MuJoCo comparison")
    b.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    _warp_flags(b, several=True)
    b.add_argument("--unroll", nargs="+", type=UNROLL, default=[1], metavar="N",
                   help="steps per iteration of the episode's scan, in [1, 64] (default 1, the runs'; several: one "
                        "measurement each)")
    b.add_argument("--out", type=_path, help="append JSON records to this file")
    a = sub.add_parser("bench-anatomy", help="where a batched MJX-Warp step's time goes: bare step, pure Warp, profile, "
                                             "solver iterations")
    a.add_argument("--parts", nargs="+", choices=ANATOMY_PARTS, default=list(ANATOMY_PARTS),
                   help="bare: mjx.step alone; position: the episode's position stage, then mjx.step; "
                        "warp: pure MuJoCo Warp; testspeed: mujoco's own Warp benchmarks (GPU); profile: kernel "
                        "traces of the episode and the bare step; census: solver iterations, contacts and rows per "
                        "step (default: all)")
    a.add_argument("--bodies", nargs="+", type=_field("body.morphology"), default=["sq"], help="body topologies (default: sq)")
    a.add_argument("--batches", nargs="+", type=COUNT, default=[3000], help="worlds per batched step (default 3000)")
    a.add_argument("--steps", type=STEPS, default=500, help="physics steps per measurement (default 500)")
    a.add_argument("--seed", type=SEED, default=0, help="seed of the census's random genomes (default 0)")
    a.add_argument("--trace-dir", type=_path, default="anatomy-trace", help="profile: traces go to DIR/BODY-BATCH/{rollout,bare}")
    a.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    _warp_flags(a, several=False)
    a.add_argument("--out", type=_path, help="append JSON records to this file")
    return p


def _score(args) -> int:
    from .outputs import score
    from .physics import rollout

    overrides = {"body.morphology": args.body, **dict(parse_override(o) for o in args.overrides)}
    if args.leg is not None:
        overrides["body.leg_multiplier"] = args.leg
    if args.lifetime is not None:
        overrides["sim.lifetime"] = args.lifetime
    cfg = config.resolve(overrides=overrides)
    genomes = score.load_genomes(args.genomes, score.genome_size(cfg), cfg.morph.names)
    score.check(cfg, genomes)
    src = Path(args.genomes)
    run = src if src.is_dir() else src.parent
    if (src.is_dir() or src.name == runs.WINNER) and runs.is_finished_run(run):  # a winner: said where it is moved
        evolved = runs.read_run(run)[0].body.morphology
        if evolved != cfg.body.morphology:
            print(f"note: {args.genomes} was evolved on the {evolved} body; scored on {cfg.body.morphology}, as "
                  f"--body asks (--body {evolved}: its own)", file=sys.stderr)  # stdout may be the CSV
    if args.out:
        _out_file(args.out)
    from . import runtime

    runtime.configure()
    from .evolution import evaluator

    who = f"GENOMES {args.genomes} ({len(genomes)} genomes)"
    if args.engine == "native" and not evaluator.memory_check_off():
        import mujoco

        from .physics import model

        # Each genome gets its own MjModel copy and MjData: about 3x mj_sizeModel in resident memory (measured).
        need, avail = len(genomes) * 3 * mujoco.mj_sizeModel(model.build(cfg)[0]), evaluator.host_available()
        if need > avail:
            raise ConfigError(f"{who}: native MuJoCo needs about {need / evaluator.GiB:.1f} GiB of host memory (a "
                              f"model and its data per genome), the host has {avail / evaluator.GiB:.1f} GiB "
                              f"available: score fewer genomes per call (or set {evaluator.NO_MEMORY_CHECK}=1)")
    if args.engine == "mjx":
        evaluator.preflight([cfg], len(genomes), who=who, lower="the number of genomes per call")
        print(runtime.compiling(f"the rollout for {len(genomes)} worlds", rollout.compile_cost(cfg)), file=sys.stderr, flush=True)
    res = score.score(cfg, genomes, args.engine)
    score.write_csv(args.out or sys.stdout, res)
    print(score.summary(res, cfg, args.engine), file=sys.stderr if not args.out else sys.stdout)
    return 0


def _bench(args) -> int:
    overrides = dict(parse_override(s) for s in args.overrides)
    cfgs = _bench_configs(args.bodies, overrides, args.warp_graph and args.warp_graph[0])
    if args.out:
        _out_file(args.out, make_parent=True)
    from . import runtime

    runtime.configure()
    _bench_fits(args, cfgs)
    from .outputs import benchmark

    benchmark.run(args.bodies, args.batches, args.steps, args.out, native=not args.no_native, overrides=overrides,
                  graphs=args.warp_graph or (None,), capacity=args.warp_capacity, unrolls=args.unroll)
    return 0


def _bench_anatomy(args) -> int:
    overrides = dict(parse_override(s) for s in args.overrides)
    cfgs = _bench_configs(args.bodies, overrides, args.warp_graph)
    if any(cfg.morph.genes for cfg in cfgs.values()):
        raise ConfigError("bench-anatomy: morph.genes is not supported (one body for all worlds); "
                          "bench times the body-gene episode")
    if args.out:
        _out_file(args.out, make_parent=True)
    from . import runtime

    runtime.configure()
    from .evolution import evaluator

    for body, cfg in cfgs.items():  # the largest batch fits the device, or is refused naming --batches
        evaluator.preflight([cfg], max(args.batches), who=f"--batches ({body})", lower="--batches")
    from .outputs import anatomy

    anatomy.run(args.parts, args.bodies, args.batches, args.steps, args.out, overrides=overrides,
                graph=args.warp_graph, capacity=args.warp_capacity, trace_dir=args.trace_dir, seed=args.seed)
    return 0


def _bench_configs(bodies: list[str], overrides: dict, graph: str | None) -> dict[str, ExperimentConfig]:
    """Each benched body's config, resolved before compute: a bad --set, or a Warp graph mode where the
    implementation is MJX-JAX ("auto" is checked once resolved), is refused naming the field."""
    cfgs = {body: config.resolve(overrides={"body.morphology": body, **overrides}) for body in bodies}
    if graph:
        from .physics import backend

        for cfg in cfgs.values():
            if cfg.sim.impl == "jax":
                backend.check_graph(graph, "jax")
    return cfgs


def _bench_fits(args, cfgs: dict[str, ExperimentConfig]) -> None:
    """Refuse (ConfigError, naming the flags) a ``bench`` whose largest batch cannot fit: the batched rollout's
    worlds in device memory (:func:`~mjx_biped.evolution.evaluator.preflight`), and native MuJoCo's rollout
    (its controls, states and sensor values, every step of every world) in host memory."""
    import mujoco

    from .evolution import evaluator
    from .physics import model

    worlds = max(args.batches)
    for body, cfg in cfgs.items():
        evaluator.preflight([cfg], worlds, who=f"--batches ({body})", lower="--batches")
        if args.no_native or evaluator.memory_check_off():
            continue
        m, _ = model.build(cfg)
        per_step = m.nu + mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS) + m.nsensordata
        need, avail = 8 * worlds * args.steps * per_step, evaluator.host_available()
        if need > avail:
            raise ConfigError(f"--batches x --steps ({body}): native MuJoCo's rollout of {worlds} worlds x "
                              f"{args.steps} steps needs about {need / evaluator.GiB:.1f} GiB of host memory, the "
                              f"host has {avail / evaluator.GiB:.1f} GiB available: lower --batches or --steps, or "
                              f"pass --no-native (or set {evaluator.NO_MEMORY_CHECK}=1 to try anyway)")


def _seconds(minutes: float | None) -> float | None:
    return None if minutes is None else 60.0 * minutes


def _stall(args) -> Stall:
    """--stall-minutes (0: the check is off) and the command line that continues this one."""
    return Stall(60.0 * args.stall_minutes or None, hint=lambda: _continue_hint(args))


def _error(msg) -> int:
    print(f"mjx-biped: error: {msg}", file=sys.stderr)
    return 2


def _out_dir(flag_value: str | Path, flag: str = "--out") -> Path:
    """``flag``'s output directory (or file), refused (naming it) where the file system cannot hold or write
    it: it or a parent is a file, a name in it is too long, or the directory that would hold it is not writable."""
    out = Path(flag_value)
    base = next(p for p in (out, *out.parents) if os.path.exists(p))  # False, not an error, for a too-long name
    if not base.is_dir():
        raise ConfigError(f"{flag} {out}: is a file" if base == out else f"{flag} {out}: {base} is a file")
    name_max = _pathconf(base, "PC_NAME_MAX", 255)
    for part in out.relative_to(base).parts:
        if len(os.fsencode(part)) > name_max:
            shown = part if len(part) <= 40 else f"{part[:30]}... ({len(os.fsencode(part))} bytes)"
            raise ConfigError(f"{flag}: the name {shown} is longer than the {name_max} bytes the file system "
                              "allows in one path component")
    if len(os.fsencode(os.path.abspath(out))) >= _pathconf(base, "PC_PATH_MAX", 4096):
        raise ConfigError(f"{flag}: the path is longer than the file system allows")
    try:  # a probe, not os.access: read-only mounts and root's permissions count as they will
        fd, probe = tempfile.mkstemp(dir=base, prefix=".mjx-biped-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ConfigError(f"{flag} {out}: {base} is not writable ({e.strerror})") from None
    return out


def _pathconf(p: Path, name: str, default: int) -> int:
    try:
        return os.pathconf(p, name)
    except (OSError, ValueError):
        return default


def _out_file(flag_value: str | Path, flag: str = "--out", make_parent: bool = False) -> Path:
    """``flag``'s output file, refused (naming it) where it cannot be written (see :func:`_out_dir`)."""
    out = Path(flag_value)
    if os.path.isdir(out):
        raise ConfigError(f"{flag} {out}: is a directory (a file name is needed)")
    if not make_parent and not os.path.isdir(out.parent):
        raise ConfigError(f"{flag} {out}: its directory does not exist")
    if not os.path.exists(out):
        return _out_dir(out, flag)
    try:
        open(out, "ab").close()
    except OSError as e:
        raise ConfigError(f"{flag} {out}: not writable ({e.strerror})") from None
    return out


def _parts_file(out: Path) -> None:
    """A directory where reproduce or sweep appends its record (parts.jsonl): refused before compute, not when
    the part ends."""
    if (out / "parts.jsonl").is_dir():
        raise ConfigError(f"--out {out}: {out / 'parts.jsonl'} is a directory where each call's record is appended; "
                          "move it away")


def _reproduce(args) -> int:
    from .studies import protocol

    overrides = dict(parse_override(s) for s in args.overrides)
    out = _out_dir(args.out)
    _refuse_another_kind(out, "protocol", "reproduce", new=not args.resume)
    _parts_file(out)
    protocol.validate(out, args.scale, overrides=overrides)
    from . import runtime

    runtime.configure()
    with runtime.compile_events() as xla:
        result = protocol.reproduce(out, args.scale, resume=args.resume, overrides=overrides,
                                    time_limit=_seconds(args.max_minutes),
                                    stall=_stall(args), only=args.only)
    print(xla.summary())
    return 0 if result is not None else EXIT_STOPPED


def _sweep(args) -> int:
    from .studies import sweep

    if Path(args.config).is_dir():  # before the grid: `sweep DIR --resume` means the sweep in DIR
        more = f"; continue the sweep in it with mjx-biped resume {shlex.quote(str(args.config))}" \
            if sweep.is_sweep(args.config) else ""
        raise ConfigError(f"config: {str(args.config)!r} is a directory (a config file is needed){more}")
    overrides = dict(parse_override(s) for s in args.overrides)
    if args.runs is not None:
        overrides["runs"] = args.runs
    plan = sweep.plan(args.config, args.grid, overrides, args.baseline, log=print)
    out = args.out_dir = _out_dir(args.out or Path("runs") / f"sweep-{load(args.config, overrides).condition}")
    _refuse_another_kind(out, "sweep", "sweep", new=not args.resume)
    if args.resume and sweep.is_sweep(out):
        sweep.read_sweep(out)  # a damaged sweep.json is refused before compute
    _parts_file(out)
    limit = _seconds(args.max_minutes)
    from . import runtime

    runtime.configure()
    with runtime.compile_events() as xla:
        result = sweep.run(plan, out, resume=args.resume, time_limit=limit, stall=_stall(args))
    print(xla.summary())
    return 0 if result is not None else EXIT_STOPPED


def _analyze(args) -> int:
    from .outputs import analysis
    from .studies import sweep

    if not Path(args.dir).is_dir():
        return _error(f"analyze: {args.dir!r} is not a directory")
    _out_dir(args.dir, "analyze")  # the report is written there
    if sweep.is_sweep(args.dir):
        if args.beside is not None:
            return _error(f"--beside: {args.dir} is a sweep directory; --beside takes an experiment or protocol "
                          "directory")
        res = sweep.analyze(args.dir, args.baseline)
        _warn(res)
        print(f"sweep: {res['complete']} of {res['points']} points finished; baseline {res['baseline'] or 'none'}")
        print(f"wrote {Path(args.dir) / 'sweep.csv'}, sweep.json, REPORT.md and {len(res['figures'])} figures")
        return 0
    if args.baseline is not None:
        return _error(f"--baseline: {args.dir} is not a sweep directory (no sweep.json)")
    res = analysis.analyze(args.dir, args.beside)
    if args.beside is not None:
        side = res["beside"]
        print(f"beside {args.beside}: " + ("; ".join(
            f"{n} at generation(s) {', '.join(str(r['generation']) for r in side if r['condition'] == n)}"
            for n in dict.fromkeys(r["condition"] for r in side)) if side else "none of its conditions has runs here"))
    if "experiment" in res:  # one experiment directory
        status = "complete" if res["complete"] else "in progress"
        med = "" if res["winner_median"] is None else f", winner median {res['winner_median']:.3f}"
        print(f"experiment {res['experiment']}: {status}, generation {res['generation']} of {res['generations_target']}, "
              f"{res['runs']} run(s){med}")
        print(f"wrote {Path(args.dir) / 'REPORT.md'}, stats.json and {', '.join(res['figures'])}")
        return 0
    _warn(res)
    print(f"conditions: {', '.join(res['conditions']) or 'none'}; missing: {', '.join(res['missing']) or 'none'}")
    print(f"wrote {Path(args.dir) / 'REPORT.md'}, stats.json, weights.json and {len(res['figures'])} figures")
    return 0


def _run_files(run_dir: Path) -> None:
    """A run directory's winner.json and config.json, where a directory stands for one: called a directory; the
    run directory itself, where it is a file or missing: called so."""
    wanted = "a finished run's run_NNN, e.g. runs/def/run_000"
    if run_dir.is_file():
        raise ConfigError(f"{run_dir}: is a file, not a run directory ({wanted})")
    if not run_dir.exists():
        raise ConfigError(f"{run_dir}: no such directory ({wanted})")
    for name in (runs.WINNER, runs.CONFIG):
        runs.as_file(run_dir / name)


def _warn(res: dict) -> None:
    """An analysis's warnings (a damaged parts.jsonl, say), one line each on stderr: not only in REPORT.md."""
    for w in res.get("warnings", ()):
        print(f"mjx-biped: warning: {w}", file=sys.stderr)


def _render(args) -> int:
    run_dir = Path(args.run_dir)
    _run_files(run_dir)
    if runs.is_experiment(run_dir) and not runs.is_finished_run(run_dir):  # a condition: its winners side by side
        runs.read_winners(run_dir)  # finished, readable: refused before compute otherwise
        _out_dir(args.out or run_dir)
        from . import runtime

        runtime.configure(rendering=True)
        from .outputs import render

        try:
            render.bodies(run_dir, top=args.top, at=args.seconds, out_dir=args.out)
        except render.RenderError as e:
            return _error(e)
        return 0
    if not runs.is_finished_run(run_dir):
        return _error(f"render: {run_dir} has no winner.json/config.json (a finished run directory is needed)")
    runs.read_run(run_dir)  # a damaged winner or config is refused before compute
    _out_dir(args.out or run_dir)
    from . import runtime

    runtime.configure(rendering=True)
    from .outputs import render

    try:
        render.render(run_dir, seconds=args.seconds, frames=args.frames, video=not args.no_video, out_dir=args.out)
    except render.RenderError as e:
        return _error(e)
    return 0


def _export_body(args) -> int:
    run_dir = Path(args.run_dir)
    _run_files(run_dir)
    if not runs.is_finished_run(run_dir):
        return _error(f"export-body: {run_dir} has no winner.json/config.json (a finished run directory is needed)")
    cfg, winner = runs.read_run(run_dir)
    out = Path(args.out) if args.out else run_dir / "body.xml"
    if out.is_dir():
        return _error(f"--out {out}: is a directory (a file name is needed)")
    _out_dir(out.parent)
    out.parent.mkdir(parents=True, exist_ok=True)
    from .physics import body_genes
    from .storage import store

    store.atomic_write(out, body_genes.stored_mjcf(cfg, winner["body"]).encode())
    genes = winner.get("body_genes")
    print(f"{out}: the body of {run_dir}'s winner" + (f" ({', '.join(f'{k} {v:.3f}' for k, v in genes.items())})"
                                                     if genes else "")
          + "; ODE's row impedances are set after compiling (physics.model.finish)")
    return 0


def _evaluate(args) -> int:
    run_dir = Path(args.run_dir)
    for d in (run_dir, *sorted(run_dir.glob("run_*"))):
        _run_files(d)
    if not runs.finished_runs(run_dir):
        return _error(f"evaluate: {run_dir} is neither a finished run directory nor a condition holding one "
                      "(winner.json/config.json)")
    if not 0 <= args.terrain_seed <= 2**31 - 1 - args.trials:
        return _error(f"--terrain-seed: {args.terrain_seed} is out of range [0, {2**31 - 1 - args.trials}]")
    finished = runs.finished_runs(run_dir)
    for d in finished:  # a damaged winner or config is refused before compute
        runs.read_run(d)
    if args.out:
        _out_file(args.out)
    # Each run's result goes beside its winner, a condition's beside its runs; --out takes the one result.
    single = finished == [run_dir]
    suffix = "" if args.terrain is None else f"_{args.terrain}"  # robustness.fall_rate's file names
    for d in ([] if single and args.out else finished) + ([] if single or args.out else [run_dir]):
        _out_dir(d, "evaluate")
        dest = d / (f"fall_rates{suffix}.json" if d == run_dir and not single else f"fall_rate{suffix}.json")
        if dest.is_dir():  # every write of it would fail, after the trials
            raise ConfigError(f"evaluate: {dest} is a directory where the fall rates are written; move it away")
    from . import runtime

    runtime.configure()
    from .evolution import evaluator

    cfg = runs.read_run(finished[0])[0]
    cfg = config.resolve(cfg.to_dict(), {**({"sim.terrain": args.terrain} if args.terrain else {}),
                                         **({"sim.impl": args.impl} if args.impl else {})})
    evaluator.preflight([cfg.physics], len(finished) * args.trials, who=f"--trials x runs ({len(finished)} run(s))",
                        lower="--trials")
    from .outputs import robustness

    robustness.fall_rate(run_dir, args.trials, args.noise, args.seed, args.lifetime, out=args.out,
                         terrain=args.terrain, terrain_seed=args.terrain_seed, impl=args.impl)
    return 0


def _bench_physics(args) -> int:
    runs.as_file(Path(args.exp_dir) / runs.CONFIG)  # a directory in its place is called one
    if not runs.is_experiment(args.exp_dir):
        return _error(f"bench-physics: {args.exp_dir} is not an experiment directory")
    from .outputs import benchmark

    benchmark.check_settings([args.reference, *args.settings, *([args.floor] if args.floor else [])])
    runs.read_populations(args.exp_dir, args.top)  # damaged populations are refused before compute
    if args.out:
        _out_file(args.out, make_parent=True)
    from . import runtime

    runtime.configure()
    benchmark.physics_check(args.exp_dir, args.settings, args.reference, args.top, args.out, args.lifetime,
                            floor=args.floor)
    return 0


def _evolve(args) -> int:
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
    out = args.out_dir = _out_dir(args.out or Path("runs") / cfg.condition)  # args.out_dir: _continue_hint
    _refuse_another_kind(out, "experiment", "evolve")  # another process's lock first
    evolved = runs.holds_experiment(out)
    stopped_early = runs.is_experiment(out) and not evolved  # its config.json, no checkpoint yet
    if not args.resume and evolved:
        raise ConfigError(f"--out {out}: already holds an experiment; continue it with mjx-biped resume "
                          f"{shlex.quote(str(out))} (or this command with --resume), or give evolve another --out")
    if not args.resume and stopped_early:  # said, not silently replaced (nothing evolved is in it)
        print(f"--out {out}: holds only the {runs.CONFIG} of a run stopped before its first checkpoint: "
              f"replaced by this one")
    if args.resume and runs.is_experiment(out):
        # The experiment's own config.json is the config. The file (and --set) may change what a resume
        # may change (config.RESUME_SETTABLE: a longer ga.generations, say); without --set, a file that
        # differs in more is the base config the run was started from, with --set values not repeated.
        saved = runs.read_config(out)
        diff = config.differences(saved, cfg, ignore=config.RESUME_SETTABLE)
        if diff and overrides:
            raise ConfigError(f"--resume: {out} was run with another config ({args.config} with these --set values "
                              f"differs in {', '.join(diff)}); resume needs only the directory: mjx-biped resume {out}")
        if diff:
            print(f"resume: {out / runs.CONFIG} is the config (the one {out} was started with; "
                  f"mjx-biped resume {out} does the same)")
            cfg = saved
    if args.resume and stopped_early:
        args.resume = _from_the_start(out)  # as resume DIR does
    return _run_evolve(cfg, out, args)


def _directory_kind(d: Path) -> tuple[str, str] | None:
    """What ``d`` holds, as (kind, the file that says so): a sweep (sweep.json), an experiment (config.json
    at the top), a protocol (parts.jsonl), or None."""
    from .outputs.analysis import PARTS
    from .studies.sweep.grid import SWEEP

    if (d / SWEEP).exists():
        return "sweep", SWEEP
    if runs.is_experiment(d):
        return "experiment", runs.CONFIG
    if (d / PARTS).is_file():  # written by every call that evolved something (a directory there: _parts_file)
        return "protocol", PARTS
    return None


def _refuse_another_kind(out: Path, kind: str, command: str, new: bool = False) -> None:
    """Refuse ``command``'s ``--out`` where it holds a directory of another kind (each command would write
    its own files over the other's), pointing at the command that continues what is there. Another process's
    lock on it is said first: what the directory holds may be changing. ``new``: a sweep or protocol started
    afresh, which needs an empty directory: one of its own kind continues with ``resume``, other files are left
    alone."""
    runs.refuse_if_held(out)
    found = _directory_kind(out)
    q = shlex.quote(str(out))
    if found is not None and found[0] != kind:
        a = "an" if found[0] == "experiment" else "a"
        raise ConfigError(f"--out {out}: {a} {found[0]} directory ({found[1]}), not {'an' if kind == 'experiment' else 'a'} "
                          f"{kind}; continue it with mjx-biped resume {q}, or give {command} a new --out")
    if not new or not (out.is_dir() and any(out.iterdir())):
        return
    if found is not None:
        raise ConfigError(f"--out {out}: holds a {kind} already; continue it with mjx-biped resume {q} (or this "
                          f"command with --resume), or give {command} a new --out")
    raise ConfigError(f"--out {out}: not empty, and not a {kind} directory; give {command} a new or empty --out")


def _from_the_start(out: Path) -> bool:
    """Say that ``out``, stopped before its first checkpoint, starts again from generation 0 (nothing evolved is
    lost: its config.json is the config), and return the resume flag that does so (False)."""
    print(f"resume: {out} holds no checkpoint yet (stopped before the first): starting it from generation 0 "
          f"with its {runs.CONFIG}")
    return False


def _resume(args) -> int:
    if Path(args.dir).is_file():
        raise ConfigError(f"resume {args.dir}: is a file (resume takes the --out directory of evolve, sweep or "
                          f"reproduce; a config file starts a run: mjx-biped evolve {shlex.quote(str(args.dir))})")
    if not Path(args.dir).exists():
        raise ConfigError(f"resume {args.dir}: no such directory (resume takes the --out of evolve, sweep or "
                          "reproduce)")
    out = _out_dir(args.dir, "resume")
    if (out / runs.CONFIG).is_dir():
        raise ConfigError(f"resume: {out / runs.CONFIG} is a directory (an experiment's {runs.CONFIG} is a file)")
    kind = _directory_kind(out)
    if kind is None:
        raise ConfigError(f"resume: {out} holds no {runs.CONFIG}, sweep.json or parts.jsonl (not an experiment, "
                          "sweep or protocol directory)")
    if kind[0] == "sweep":
        return _resume_sweep(args, out)
    if kind[0] == "protocol":
        return _resume_protocol(args, out)
    runs.refuse_if_held(out)
    overrides = dict(parse_override(s) for s in args.overrides)
    for key in overrides:
        if key not in config.RESUME_SETTABLE:
            raise ConfigError(f"--set {key}: resume may change only {', '.join(config.RESUME_SETTABLE)} (the other "
                              "fields change the results: evolve a new experiment into another --out)")
    cfg = config.resolve(config.flatten(runs.read_config(out).to_dict()), overrides)
    # Stopped before its first checkpoint (the stop's own hint is this command): nothing evolved is lost
    # by starting again from generation 0 with the same config.
    args.resume = runs.holds_experiment(out) or _from_the_start(out)
    return _run_evolve(cfg, out, args)


def _resume_sweep(args, out: Path) -> int:
    """``resume`` of a sweep directory: the sweep command that made it (sweep.json's config, grid, --set,
    --runs and baseline) with ``--resume`` and this call's own flags, said, then run."""
    from .studies import sweep

    meta = sweep.read_sweep(out)  # a damaged sweep.json is refused here, naming it
    over = dict(meta["overrides"])
    n_runs = over.pop("runs", None)
    grid = [f"{a['key']}={','.join(config.override_text(v) for v in a['values'])}" for a in meta["grid"]]
    base = next((p["values"] for p in meta["points"] if p["name"] == meta.get("baseline")), None)
    # command stays "resume": a stop's hint is this command again (_continue_hint)
    ns = argparse.Namespace(**{**vars(args), "config": meta["config"], "grid": grid,
                               "overrides": _assignments(over) + args.overrides,
                               "runs": n_runs, "out": out, "resume": True,
                               "baseline": None if base is None else ",".join(_assignments(base))})
    if not Path(ns.config).is_file():
        raise ConfigError(f"resume: {out} is a sweep of {ns.config!r}, which is not a file from here (a path "
                          f"relative to where the sweep started): run resume from there")
    print(f"resume: {out} is a sweep: continuing it as {_command_line('sweep', ns)}")
    return _sweep(ns)


def _resume_protocol(args, out: Path) -> int:
    """``resume`` of a protocol directory: ``reproduce --resume`` at the scale and with the settings of its
    last compute part (parts.jsonl), then this call's own --set (reproduce checks them as it always does)."""
    from .outputs.analysis import read_parts, parts_warning
    from .studies.protocol import SCALES

    parts, _, _ = read_parts(out)
    if not parts:
        raise ConfigError(f"resume: {parts_warning(out) or f'{out}: parts.jsonl holds no compute part'}; "
                          f"continue it with mjx-biped reproduce --out {shlex.quote(str(out))} --scale S --resume, S the "
                          f"scale it was started at ({', '.join(SCALES)})")
    last = parts[-1]
    ns = argparse.Namespace(**{**vars(args), "out": out, "resume": True, "only": None,
                               "scale": last.get("scale", "paper"),
                               "overrides": _assignments(last["overrides"]) + args.overrides})
    print(f"resume: {out} is a protocol: continuing it as {_command_line('reproduce', ns)}")
    return _reproduce(ns)


def _assignments(values: dict) -> list[str]:
    """``KEY=VALUE`` texts that ``--set`` (or ``--baseline``) reads back as ``values``."""
    return [f"{k}={config.override_text(v)}" for k, v in values.items()]


def _command_line(command: str, ns: argparse.Namespace) -> str:
    """The ``sweep`` or ``reproduce`` command ``ns`` stands for, as the user can type it."""
    words = ["mjx-biped", command]
    if command == "sweep":
        words += [str(ns.config)] + [w for g in ns.grid for w in ("--grid", g)]
        words += [] if ns.runs is None else ["--runs", str(ns.runs)]
        words += [] if ns.baseline is None else ["--baseline", ns.baseline]
    else:
        words += ["--scale", ns.scale]
    words += [w for o in ns.overrides for w in ("--set", o)] + ["--out", str(ns.out), "--resume"]
    words += [] if ns.max_minutes is None else ["--max-minutes", f"{ns.max_minutes:g}"]
    return shlex.join(words)


def _run_evolve(cfg: ExperimentConfig, out: Path, args) -> int:
    """Evolve (or continue) ``cfg`` into ``out``; exit code 0 when finished, EXIT_STOPPED when stopped."""
    if args.resume and _finished(out, cfg):
        print(f"{out}: already complete (generation {cfg.ga.generations} of {cfg.ga.generations}); nothing to do")
        return 0
    from . import runtime

    runtime.configure()
    from .evolution.experiment import evolve

    with runtime.compile_events() as xla:
        evolve(cfg, out, resume=args.resume, time_limit=_seconds(args.max_minutes),
               stall=_stall(args))
    print(xla.summary())
    return 0 if runs.read_summary(out).get("complete") else EXIT_STOPPED


def _finished(out: Path, cfg: ExperimentConfig) -> bool:
    """Whether ``out`` holds the finished results of ``cfg``'s end, every final file intact (a resume has
    nothing to do; results lost after the end are rebuilt from the checkpoint by the resume)."""
    return runs.finished(out, cfg.ga.generations)


def _continue_hint(args) -> str:
    """The command, as the user can type it, that continues ``args``'s stopped command: ``resume DIR`` for an
    experiment (evolve's --out, its default too), else the same command line with ``--resume``; where the
    command stopped before it wrote anything (no config.json, no sweep.json), the same command line."""
    if args.command == "resume":
        return f"mjx-biped resume {shlex.quote(str(args.dir))}"
    out = getattr(args, "out_dir", None)
    if args.command == "evolve" and out is not None:
        if runs.is_experiment(out):
            return f"mjx-biped resume {shlex.quote(str(out))}"
        return "mjx-biped " + shlex.join(args.argv)  # stopped before it wrote anything: the same command again
    if args.command == "sweep" and out is not None:
        from .studies import sweep

        if not sweep.is_sweep(out):  # nothing written yet, and --resume wants a sweep.json
            return "mjx-biped " + shlex.join([a for a in args.argv if a != "--resume"])
    return "mjx-biped " + shlex.join(args.argv + ([] if "--resume" in args.argv else ["--resume"]))


COMMANDS = {"evolve": _evolve, "resume": _resume, "reproduce": _reproduce, "sweep": _sweep, "analyze": _analyze,
            "render": _render, "export-body": _export_body,
            "evaluate": _evaluate, "bench": _bench, "bench-anatomy": _bench_anatomy, "bench-physics": _bench_physics,
            "score": _score}
# What a user's input or the file system can refuse a command with: one line, exit code 2, no traceback
# (runs.StorageError: a write failed after compute started; the line says what was kept).
USER_ERRORS = (ConfigError, runs.RunsError, runs.CheckpointError, OSError)
RESUMABLE = ("evolve", "resume", "reproduce", "sweep")  # the commands that checkpoint
NO_COMPUTE = ("analyze", "export-body")  # the commands that compile nothing (no compilation cache)
# The commands that import MuJoCo only after runtime.configure: render picks its OpenGL back-end before MuJoCo's
# first import (configure(rendering=True)), analyze needs no MJX.
NO_MJX = ("analyze", "render")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command line, for _continue_hint
    with contextlib.suppress(ValueError, AttributeError):  # not in the main thread; no such signal
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a file-size limit then fails the write (EFBIG): reported
        signal.signal(signal.SIGTERM, _terminate)
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not where it is ignored (a `cmd &`)
            signal.signal(signal.SIGINT, _interrupt)
    try:
        from . import runtime

        runtime.multihost()  # the multi-host variables, checked together before anything starts
        runtime.check_gl_variable()
        if args.command not in NO_MJX:  # before any module imports MJX: its 'Failed to import warp' lines held back
            runtime.import_mjx()
        if args.command not in NO_COMPUTE:
            runtime.cache_path()  # MJX_BIPED_CACHE: a directory (or none yet), not a file
        code = COMMANDS[args.command](args)
        if code == EXIT_STOPPED and args.command in RESUMABLE:
            print(f"continue with: {_continue_hint(args)}", flush=True)
        return runtime.leave_together(code)  # multi-host: the processes end together
    except USER_ERRORS as e:
        if isinstance(e, runs.StorageError) and e.resumable and args.command in RESUMABLE:
            return _error(f"{e}; make room, then continue with {_continue_hint(args)}")
        if isinstance(e, OSError) and e.filename and e.strerror:
            return _error(f"{e.filename}: {e.strerror}")
        return _error(e)
    except MemoryError as e:  # past the estimates (or with them off): one line, not numpy's traceback
        more = f"; continue with {_continue_hint(args)}" if args.command in RESUMABLE else ""
        return _error(f"out of memory ({type(e).__name__}{': ' + str(e) if str(e) else ''}); lower the batch "
                      f"(worlds, genomes or trials){more}")
    except KeyboardInterrupt as e:
        from . import runtime

        held = runtime.hold_stops()  # the same stop again (timeout signals the process and its group) is this one
        runtime.stop_handled()
        try:
            more = f"; continue with {_continue_hint(args)}" if args.command in RESUMABLE else ""
            term = isinstance(e, Terminated)
            print(f"\nmjx-biped: stopped{' (SIGTERM)' if term else ''}{more}", file=sys.stderr, flush=True)
            code = EXIT_TERMINATED if term else EXIT_INTERRUPTED
            # A compile or episode still runs in its thread (a second stop during the first's unwinding can replace
            # the exception that says so): do not wait for it.
            if getattr(e, "abandoned", False) or runtime.computing():
                runtime.leave(code)
            return code
        finally:
            runtime.release_stops(held)


if __name__ == "__main__":
    sys.exit(main())
