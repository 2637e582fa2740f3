"""Parameter sweeps: the product of a few config axes, each point a full condition, batched by program.

``mjx-biped sweep CONFIG --grid KEY=V1,V2 [--grid KEY=A:B:N] ...`` expands the grid (every point
resolved and validated like ``--set`` before any compute), groups the points into batches that one
compiled rollout can take (points that differ only in GA settings, the seed, the number of runs,
the leg multiplier or the friction: :data:`BATCHED_KEYS`), evolves each batch with
:func:`~mjx_biped.experiment.evolve_group` (one directory per point, resumable), and writes
``sweep.csv``, ``sweep.json``, the figures and REPORT.md (:func:`analyze`, which needs no simulator).

Layout of a sweep directory::

    DIR/sweep.json      the plan (grid, points, batches, baseline) and, once analysed, results and tests
    DIR/sweep.csv       one row per point
    DIR/REPORT.md       the table, exact two-tailed Mann-Whitney tests against the baseline, figures
    DIR/parts.jsonl     one record per sweep call (as reproduce writes it)
    DIR/p000/ ...       each point's experiment directory (summary.json, run_NNN/, checkpoint.npz), by
                        the point's index; sweep.json and sweep.csv give its name and values (sweeps made
                        before this scheme named the directory by the point's name: they resume and analyse)
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import re
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import analysis, config, protocol
from .config import ConfigError, ExperimentConfig, flatten, parse_override
from .runs import RunsError
from .watchdog import DEFAULT_STALL_SECONDS

SWEEP_FORMAT = "mjx_biped.sweep/1"
SWEEP = "sweep.json"
# Fields a batched rollout takes per world or per condition (GA state, seeds, run counts, the leg
# multiplier through model.LegFields, the friction coefficient through the model's geom_friction):
# points differing only in these share one compiled program. Every other field (morphology,
# lifetime, solver settings, ...) is compiled into the program.
BATCHED_KEYS = ("seed", "runs", "condition", "checkpoint_every", "body.leg_multiplier", "body.leg_gene",
                *(f"sim.{f}" for f in config.PER_WORLD_SIM))
BATCHED_PREFIXES = ("ga.", "es.")  # the optimiser (ga.strategy) and its parameters: per condition
UNBATCHED_GA = ("ga.generations",)  # evolve_group steps its members in lockstep
CSV_COLUMNS = ("point", "complete", "runs", "generations", "winner_median", "winner_mean", "winner_min",
               "winner_max", "curve_final", "fall_rate", "leg_multiplier")
_SAFE = re.compile(r"^[A-Za-z0-9_.+-]+$")
# Not sweepable: the label the sweep gives each point, and the fields that change no result.
UNSWEPT = ("condition", *config.RESULT_NEUTRAL)


@dataclass(frozen=True)
class Axis:
    """One ``--grid`` axis: a config key and its values (as TOML parses them, before validation)."""

    key: str
    values: tuple


@dataclass(frozen=True)
class Point:
    """One grid point: its name, swept values (validated, as the config holds them), resolved config and
    directory (a short index: a name of many axes could pass the file system's 255 bytes)."""

    name: str
    values: tuple[tuple[str, Any], ...]
    cfg: ExperimentConfig
    dir: str


@dataclass(frozen=True)
class Plan:
    """A validated sweep: the grid, its points, how they batch, and the baseline point (or None)."""

    config: str
    overrides: tuple[tuple[str, Any], ...]
    axes: tuple[Axis, ...]
    points: tuple[Point, ...]
    batches: tuple[tuple[int, ...], ...]
    base_values: tuple[tuple[str, Any], ...]  # the config's own value of every swept key
    baseline: str | None

    def to_dict(self) -> dict:
        """The plan part of sweep.json (compared on --resume)."""
        return {"format": SWEEP_FORMAT, "config": self.config, "overrides": dict(self.overrides),
                "grid": [{"key": a.key, "values": _axis_values(self, a)} for a in self.axes],
                "config_values": dict(self.base_values),
                "points": [{"name": p.name, "dir": p.dir, "values": dict(p.values), "batch": _batch_of(self, i)}
                           for i, p in enumerate(self.points)],
                "batches": [[self.points[i].name for i in b] for b in self.batches],
                "baseline": self.baseline}


def _axis_values(plan: Plan, axis: Axis) -> list:
    """The validated values of one axis, in grid order."""
    seen = []
    for p in plan.points:
        v = dict(p.values)[axis.key]
        if v not in seen:
            seen.append(v)
    return seen


def _batch_of(plan: Plan, i: int) -> int:
    return next(k for k, b in enumerate(plan.batches) if i in b)


def parse_axis(text: str) -> Axis:
    """``KEY=V1,V2,...`` or the range ``KEY=A:B:N`` (N evenly spaced values from A to B) -> :class:`Axis`.

    Values are read as ``--set`` reads them (TOML, else a bare string); validation against the
    field's type and range happens in :func:`plan` through :func:`~mjx_biped.config.resolve`.
    """
    if "=" not in text:
        raise ConfigError(f"--grid {text!r}: expected KEY=V1,V2,... or KEY=A:B:N")
    key, raw = (s.strip() for s in text.split("=", 1))
    parts = [s.strip() for s in raw.split(",")]
    if not key or not raw or any(not s for s in parts):
        raise ConfigError(f"--grid {text!r}: the axis {key or '?'} has an empty value (every axis needs >= 1 value)")
    if len(parts) == 1 and raw.count(":") == 2:
        return Axis(key, _range(key, raw))
    values = tuple(parse_override(f"{key}={s}")[1] for s in parts)
    if len(set(map(repr, values))) != len(values):
        raise ConfigError(f"--grid {key}: repeated values in {raw!r}")
    return Axis(key, values)


def _range(key: str, raw: str) -> tuple:
    """``A:B:N`` -> N evenly spaced values from A to B inclusive (integers when A, B and the step are)."""
    a, b, n = (parse_override(f"{key}={s}")[1] for s in raw.split(":"))
    num = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)
    if not (num(a) and num(b) and isinstance(n, int) and not isinstance(n, bool)) or n < 1 or (n == 1 and a != b):
        raise ConfigError(f"--grid {key}={raw}: a range is A:B:N with numbers A, B and a count N >= 2 "
                          "(N = 1 only with A = B)")
    if n == 1:
        return (a,)
    step = (b - a) / (n - 1)
    if isinstance(a, int) and isinstance(b, int) and float(step).is_integer():
        return tuple(int(a + k * int(step)) for k in range(n))
    return tuple(float(f"{a + k * step:.12g}") for k in range(n))


def _fmt(v: Any) -> str:
    """A value as it appears in a point name."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.12g}"
    return str(v)


def point_name(values: tuple[tuple[str, Any], ...]) -> str:
    """``mutation_scale=0.05,leg_multiplier=1.5``: the last part of each key (the whole key where two
    axes share it) and its value."""
    tails = [k.split(".")[-1] for k, _ in values]
    return ",".join(f"{t if tails.count(t) == 1 else k}={_fmt(v)}" for t, (k, v) in zip(tails, values))


def batch_key(cfg: ExperimentConfig) -> str:
    """What must be equal for two points to share one compiled rollout (everything not batched)."""
    flat = flatten(cfg.to_dict())
    kept = {k: v for k, v in flat.items() if k in UNBATCHED_GA or not (
        k in BATCHED_KEYS or k.startswith(BATCHED_PREFIXES))}
    return json.dumps(kept, sort_keys=True)


def group(points: tuple[Point, ...]) -> tuple[tuple[int, ...], ...]:
    """Point indices grouped into as few batches as possible (one per distinct :func:`batch_key`)."""
    keys: dict[str, list[int]] = {}
    for i, p in enumerate(points):
        keys.setdefault(batch_key(p.cfg), []).append(i)
    return tuple(tuple(v) for v in keys.values())


def plan(config_path: str | Path, grid: list[str], overrides: dict | None = None,
         baseline: str | None = None) -> Plan:
    """Parse, expand and validate a sweep before any compute; raises ConfigError naming the field.

    Every point is ``config.load(config_path, {**overrides, **point})``: the same validation as
    ``--set``. ``baseline`` (``KEY=V,...``; keys left out take the config's own values) names the
    point the others are tested against; by default the config's own values if they are on the grid.
    """
    overrides = dict(overrides or {})
    if not grid:
        raise ConfigError("--grid: at least one axis KEY=V1,V2,... is needed")
    axes = tuple(parse_axis(g) for g in grid)
    keys = [a.key for a in axes]
    for k in keys:
        if keys.count(k) > 1:
            raise ConfigError(f"--grid {k}: given twice (one axis per key)")
        if k in UNSWEPT:
            why = "the sweep names each point itself" if k == "condition" else \
                "changes no result (every point would be the same run)"
            raise ConfigError(f"--grid {k}: {why}; sweepable: {_sweepable()}")
        if k in overrides:
            raise ConfigError(f"--grid {k}: also given with --set (choose one)")
    flat_base = flatten(config.load(config_path, overrides).to_dict())  # the file's own errors first
    points = []
    width = max(3, len(str(math.prod(len(a.values) for a in axes) - 1)))
    for combo in itertools.product(*(a.values for a in axes)):
        over = dict(zip(keys, combo))
        try:
            cfg = config.load(config_path, {**overrides, **over})
        except ConfigError as e:
            raise ConfigError(f"--grid {e}") from e
        flat = flatten(cfg.to_dict())
        values = tuple((k, flat[k]) for k in keys)
        for k, v in values:
            if isinstance(v, str) and not _SAFE.match(v):
                raise ConfigError(f"--grid {k}: {v!r} cannot be part of a directory name (letters, digits, _.+-)")
        name, d = point_name(values), f"p{len(points):0{width}d}"
        points.append(Point(name, values, dataclasses.replace(cfg, condition=_label(name, d)), d))
    names = [p.name for p in points]
    if len(set(names)) != len(names):
        raise ConfigError("--grid: two points have the same values after validation (e.g. 1 and 1.0); "
                          "give each value once")
    points = tuple(points)
    p = Plan(str(config_path), tuple(overrides.items()), axes, points, group(points),
             tuple((k, flat_base[k]) for k in keys), None)
    return dataclasses.replace(p, baseline=find_baseline(p.to_dict(), baseline))


def _label(name: str, d: str) -> str:
    """A point's condition label: its name, or its directory where the name is too long to be one."""
    try:
        return config.check("condition", name)
    except ConfigError:
        return d


def _sweepable() -> str:
    """The config fields a grid may sweep, in short."""
    flat = flatten(config.resolve().to_dict())
    top = [k for k in flat if "." not in k and k not in UNSWEPT]
    return ", ".join(top + sorted({f"{k.split('.')[0]}.*" for k in flat if "." in k}))


def find_baseline(meta: dict, text: str | None) -> str | None:
    """The name of the baseline point: ``text`` (``KEY=V,...``) or, when None, the config's own values
    (None if those are not on the grid). Works on sweep.json's plan, so ``analyze`` needs no config."""
    values = dict(meta["config_values"])
    if text is not None:
        for part in (s.strip() for s in text.split(",")):
            if "=" not in part:
                raise ConfigError(f"--baseline {text!r}: expected KEY=V,KEY=V,... (swept: {', '.join(values)})")
            k, v = parse_override(part)
            if k not in values:
                raise ConfigError(f"--baseline {k}: not a swept key (swept: {', '.join(values)})")
            values[k] = v
    for p in meta["points"]:
        if all(_same(p["values"][k], v) for k, v in values.items()):
            return p["name"]
    if text is not None:
        raise ConfigError(f"--baseline {text}: not a point of the grid "
                          f"({', '.join(f'{k}={_fmt(v)}' for k, v in values.items())})")
    return None


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) and not isinstance(b, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def describe(p: Plan) -> list[str]:
    """How the sweep is grouped into compiled programs, said before it starts."""
    shape = " x ".join(str(len(a.values)) for a in p.axes)
    lines = [f"sweep of {', '.join(a.key for a in p.axes)}: {shape} = {len(p.points)} points, "
             f"{len(p.batches)} batch(es) (one compiled rollout each)"]
    for k, b in enumerate(p.batches):
        worlds = sum(p.points[i].cfg.runs * p.points[i].cfg.ga.population for i in b)
        why = ""
        if len(p.batches) > 1:
            ref = flatten(p.points[p.batches[0][0]].cfg.to_dict())
            own = json.loads(batch_key(p.points[b[0]].cfg))
            diff = sorted(key for key, v in own.items() if ref.get(key) != v)
            why = f" [own program: {', '.join(diff)}]" if diff else ""
        lines.append(f"  batch {k + 1}: {len(b)} point(s), {worlds} worlds per step{why}: "
                     + "; ".join(f"{p.points[i].dir} {p.points[i].name}" for i in b))
    return lines


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def run(p: Plan, out_dir: str | Path, resume: bool = False, log: Callable[[str], None] = print,
        time_limit: float | None = None, stall_timeout: float | None = DEFAULT_STALL_SECONDS,
        stop_after_batches: int | None = None) -> dict | None:
    """Evolve (or continue) every point of ``p`` into ``out_dir``, then :func:`analyze` it.

    Returns the analysis, or None when stopped first (``time_limit`` seconds; ``stop_after_batches``
    batches done in this call, to test resumption); ``--resume`` continues from the checkpoints, in
    the point directories sweep.json names (an older sweep's too).
    """
    out = Path(out_dir)
    meta_path = out / SWEEP
    if out.exists() and any(out.iterdir()) and not resume:
        raise FileExistsError(f"--out {out}: not empty; use --resume to continue it")
    old = None
    if resume:
        if not meta_path.is_file():
            raise ConfigError(f"--resume: {out} holds no {SWEEP} (not a sweep directory)")
        old = read_sweep(out)
        if _plan_part(old) != _plan_part(json.loads(json.dumps(p.to_dict()))):
            raise ConfigError(f"--resume: {meta_path} holds another sweep (grid, config or --set differ)")
        p = dataclasses.replace(p, points=tuple(dataclasses.replace(pt, dir=d)
                                                for pt, d in zip(p.points, point_dirs(old))))
    plan_dict = json.loads(json.dumps(p.to_dict()))  # as sweep.json holds it
    from . import evaluator

    for batch in p.batches:  # every batch fits the device, before anything is written or compiled
        cfgs = [p.points[i].cfg for i in batch]
        evaluator.preflight(cfgs, sum(c.runs * c.ga.population for c in cfgs))
    out.mkdir(parents=True, exist_ok=True)
    if old is None or old.get("baseline") != p.baseline or "dir" not in old["points"][0]:
        _write_text(meta_path, json.dumps(plan_dict, indent=2) + "\n")
    for line in describe(p):
        log(line)
    started, t0 = datetime.now(timezone.utc), time.perf_counter()
    try:
        finished = _run_batches(p, out, log, time_limit, stall_timeout, stop_after_batches, t0)
    finally:
        protocol._log_part(out, "sweep", dict(p.overrides), started, time.perf_counter() - t0,
                           tuple(pt.dir for pt in p.points))
    if not finished:
        return None
    result = analyze(out)
    log(f"sweep written to {out / 'sweep.csv'}, {out / 'REPORT.md'}")
    return result


def _plan_part(meta: dict) -> dict:
    """What two sweeps must share for one to resume the other: the plan, less the baseline and the
    point directories (named by index now, by point name in older sweeps)."""
    keys = ("format", "config", "overrides", "grid", "config_values", "points", "batches")
    part = {k: meta.get(k) for k in keys}
    part["points"] = [{k: v for k, v in pt.items() if k != "dir"} for pt in part["points"] or []]
    return part


def point_dirs(meta: dict) -> list[str]:
    """Each point's directory, in grid order: sweep.json's ``dir``, or its name (sweeps before the index scheme)."""
    return [pt.get("dir", pt["name"]) for pt in meta["points"]]


def _run_batches(p: Plan, out: Path, log: Callable[[str], None], time_limit: float | None,
                 stall_timeout: float | None, stop_after_batches: int | None, t0: float) -> bool:
    """Evolve the batches still to do, one :func:`~mjx_biped.experiment.evolve_group` each, with the
    sweep's ETA (from the worlds x generations done so far); True when every point is complete."""
    from . import experiment

    work = lambda idx: sum(p.points[i].cfg.runs * p.points[i].cfg.ga.population * (p.points[i].cfg.ga.generations + 1)
                           for i in idx)
    todo = [[i for i in b if not protocol._complete(out / p.points[i].dir)] for b in p.batches]
    left_work, done_work, done_time, evolved = sum(map(work, todo)), 0, 0.0, 0
    for k, batch in enumerate(todo):
        if not batch:
            log(f"== batch {k + 1}/{len(todo)}: already complete ==")
            continue
        elapsed = time.perf_counter() - t0
        eta = f", sweep ETA {experiment._fmt_eta(done_time / done_work * left_work)}" if done_work else ""
        log(f"== batch {k + 1}/{len(todo)}: {len(batch)} point(s), elapsed {experiment._fmt_eta(elapsed)}{eta} ==")
        if stop_after_batches is not None and evolved >= stop_after_batches:
            log("stopping early (stop_after_batches); continue with --resume")
            return False
        left = None if time_limit is None else time_limit - elapsed
        if left is not None and left <= 0:
            log("time limit reached; continue with --resume")
            return False
        tb = time.perf_counter()
        experiment.evolve_group([p.points[i].cfg for i in batch], [out / p.points[i].dir for i in batch],
                                resume="auto", log=log, time_limit=left, stall_timeout=stall_timeout)
        if not all(protocol._complete(out / p.points[i].dir) for i in batch):
            return False
        done_time += time.perf_counter() - tb
        done_work += work(batch)
        left_work -= work(batch)
        evolved += 1
    return True


def is_sweep(d: str | Path) -> bool:
    """Whether ``d`` is a sweep directory (a sweep.json at the top: :func:`read_sweep` checks it)."""
    return (Path(d) / SWEEP).is_file()


def read_sweep(d: str | Path) -> dict:
    """The sweep.json of a sweep directory, checked; :class:`~mjx_biped.runs.RunsError` naming the file
    if it is unreadable (truncated, say) or not a sweep's."""
    p = Path(d) / SWEEP
    try:
        meta = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RunsError(f"{p}: missing or unreadable ({e})") from e
    problem = _sweep_problem(meta)
    if problem:
        raise RunsError(f"{p}: not a readable mjx_biped sweep ({problem})")
    return meta


def _sweep_problem(meta: Any) -> str | None:
    """What is wrong with a parsed sweep.json, or None."""
    if not isinstance(meta, dict):
        return "not a JSON object"
    if meta.get("format") != SWEEP_FORMAT:
        return f"format {meta.get('format')!r}, expected {SWEEP_FORMAT!r}"
    grid, points = meta.get("grid"), meta.get("points")
    if not (isinstance(grid, list) and grid and all(
            isinstance(a, dict) and isinstance(a.get("key"), str) and isinstance(a.get("values"), list) for a in grid)):
        return "its grid is not a list of axes (key, values)"
    keys = {a["key"] for a in grid}
    if not isinstance(points, list) or len(points) != math.prod(len(a["values"]) for a in grid):
        return "its points do not match its grid"
    for i, pt in enumerate(points):
        if not (isinstance(pt, dict) and isinstance(pt.get("name"), str) and isinstance(pt.get("values"), dict)
                and set(pt["values"]) == keys):
            return f"point {i} lacks its name or values"
        d = pt.get("dir", pt["name"])
        if not isinstance(d, str) or d in ("", ".", "..") or "/" in d:
            return f"point {i}: directory {d!r}"
    names = [pt["name"] for pt in points]
    if len(set(names)) != len(names) or len(set(point_dirs(meta))) != len(names):
        return "two points share a name or directory"
    if not isinstance(meta.get("config_values"), dict) or set(meta["config_values"]) != keys:
        return "config_values do not match its grid"
    if not isinstance(meta.get("batches"), list) or not isinstance(meta.get("overrides"), dict) \
            or not isinstance(meta.get("config"), str):
        return "lacks its batches, overrides or config"
    if meta.get("baseline") is not None and meta["baseline"] not in names:
        return f"baseline {meta['baseline']!r} is not one of its points"
    return None


def _conditions(exp: Path, meta: dict) -> dict[str, analysis.Condition | None]:
    """Each point's finished condition by point name (None where unfinished), read once."""
    return {pt["name"]: analysis.load_condition(exp, d) for pt, d in zip(meta["points"], point_dirs(meta))}


def rows(meta: dict, conds: dict) -> list[dict]:
    """One record per point: swept values and the statistics of its runs (None where unfinished)."""
    out = []
    for pt, d in zip(meta["points"], point_dirs(meta)):
        c = conds[pt["name"]]
        rec = {"point": pt["name"], "dir": d, **pt["values"], "complete": c is not None}
        if c is None:
            rec.update({k: None for k in CSV_COLUMNS[2:]})
        else:
            rec.update({"runs": int(c.winners.size), "generations": int(c.curves.shape[1] - 1),
                        "winner_median": float(np.median(c.winners)), "winner_mean": float(np.mean(c.winners)),
                        "winner_min": float(np.min(c.winners)), "winner_max": float(np.max(c.winners)),
                        "curve_final": float(np.mean(c.curves[:, -1])),
                        "fall_rate": float(np.median(c.fall_rates)) if c.fall_rates.size else None,
                        "leg_multiplier": float(np.median(c.legs)) if c.leg_gene else None})
        out.append(rec)
    return out


def tests(meta: dict, conds: dict, baseline: str | None) -> list[dict]:
    """Exact two-tailed Mann-Whitney U (and A12) of every finished point's winners against the baseline's."""
    if baseline is None or (b := conds.get(baseline)) is None:
        return []
    return [{"point": pt["name"], "baseline": baseline, **analysis.two_tailed(c.winners, b.winners)}
            for pt in meta["points"] if pt["name"] != baseline and (c := conds[pt["name"]]) is not None]


def _write_csv(path: Path, keys: list[str], recs: list[dict]) -> None:
    cols = ["point", "dir", *keys, *CSV_COLUMNS[1:]]
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        for r in recs:
            w.writerow(["" if r[c] is None else (f"{r[c]:.6g}" if isinstance(r[c], float) else r[c]) for c in cols])


def analyze(exp_dir: str | Path, baseline: str | None = None) -> dict:
    """(Re)write sweep.csv, sweep.json (plan + results + tests), the figures and REPORT.md.

    ``baseline`` (``KEY=V,...``) replaces the baseline stored in sweep.json.
    """
    exp = Path(exp_dir)
    meta = read_sweep(exp)
    base = find_baseline(meta, baseline) if baseline is not None else meta.get("baseline")
    keys = [a["key"] for a in meta["grid"]]
    conds = _conditions(exp, meta)
    recs = rows(meta, conds)
    mw = tests(meta, conds, base)
    _write_csv(exp / "sweep.csv", keys, recs)
    meta = {**meta, "baseline": base, "results": recs, "tests": mw}
    _write_text(exp / SWEEP, json.dumps(meta, indent=2, allow_nan=True) + "\n")
    figures = _figures(exp, meta, recs, conds)
    _report(exp, meta, recs, mw, figures)
    return {"points": len(recs), "complete": sum(r["complete"] for r in recs), "baseline": base,
            "figures": figures, "tests": mw}


def _fixed(meta: dict, recs: list[dict], free: list[str]) -> tuple[dict, list[dict]]:
    """The records whose non-``free`` axes sit at the baseline's values (else each axis's first)."""
    base = next((r for r in recs if r["point"] == meta.get("baseline")), None)
    fixed = {a["key"]: (base[a["key"]] if base else a["values"][0]) for a in meta["grid"] if a["key"] not in free}
    return fixed, [r for r in recs if all(_same(r[k], v) for k, v in fixed.items())]


def _figures(exp: Path, meta: dict, recs: list[dict], conds: dict) -> list[str]:
    """Heatmap of the winners' median over the first two axes, lines with an interquartile band over the
    first axis (one line per value of the second), and every point's mean best-fitness curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = meta["grid"]
    made = []
    winners = {name: c.winners for name, c in conds.items() if c is not None}
    note = lambda fixed: ("; " + ", ".join(f"{k}={_fmt(v)}" for k, v in fixed.items())) if fixed else ""
    if len(axes) >= 2:
        (ka, va), (kb, vb) = ((a["key"], a["values"]) for a in axes[:2])
        fixed, sel = _fixed(meta, recs, [ka, kb])
        grid = np.full((len(vb), len(va)), np.nan)
        for r in sel:
            if r["complete"]:
                grid[[_same(r[kb], v) for v in vb].index(True), [_same(r[ka], v) for v in va].index(True)] = r["winner_median"]
        fig, ax = plt.subplots(figsize=(1.5 + 1.2 * len(va), 1.2 + 0.9 * len(vb)))
        im = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto")
        for (i, j), v in np.ndenumerate(grid):
            if np.isfinite(v):
                ax.text(j, i, f"{v:.2f}", ha="center", va="center", color="w", fontsize=9)
        ax.set_xticks(range(len(va)), [_fmt(v) for v in va])
        ax.set_yticks(range(len(vb)), [_fmt(v) for v in vb])
        ax.set_xlabel(ka)
        ax.set_ylabel(kb)
        fig.colorbar(im, ax=ax, label="winner fitness, median over runs (m)")
        ax.set_title("Winners' median" + note(fixed), fontsize=9)
        fig.tight_layout()
        fig.savefig(exp / "sweep_heatmap.png", dpi=120)
        plt.close(fig)
        made.append("sweep_heatmap.png")
    ka, va = axes[0]["key"], axes[0]["values"]
    kb, vb = (axes[1]["key"], axes[1]["values"]) if len(axes) > 1 else (None, [None])
    fixed, sel = _fixed(meta, recs, [ka] + ([kb] if kb else []))
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in va)
    xs = np.array(va, float) if numeric else np.arange(len(va))
    fig, ax = plt.subplots(figsize=(6, 4))
    for b in vb:
        line = [(x, winners.get(r["point"])) for x, v in zip(xs, va)
                for r in sel if _same(r[ka], v) and (kb is None or _same(r[kb], b)) and r["point"] in winners]
        if not line:
            continue
        x = np.array([p for p, _ in line])
        q = np.array([np.percentile(w, [25, 50, 75]) for _, w in line])
        ax.plot(x, q[:, 1], marker="o", label=None if kb is None else f"{kb}={_fmt(b)}")
        ax.fill_between(x, q[:, 0], q[:, 2], alpha=0.2)
    if not numeric:
        ax.set_xticks(xs, [_fmt(v) for v in va])
    ax.set_xlabel(ka)
    ax.set_ylabel("winner fitness (m): median, band = quartiles")
    ax.set_title("Winners along " + ka + note(fixed), fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(exp / "sweep_lines.png", dpi=120)
    plt.close(fig)
    made.append("sweep_lines.png")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in recs:
        if r["complete"]:
            c = conds[r["point"]].curves
            ax.plot(np.arange(c.shape[1]), c.mean(0), label=r["point"])
    ax.set_xlabel("generation")
    ax.set_ylabel("best fitness (m), mean over runs")
    ax.set_title("Best-of-generation fitness per point", fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, ncol=2, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(exp / "sweep_curves.png", dpi=120)
    plt.close(fig)
    made.append("sweep_curves.png")
    return made


def _report(exp: Path, meta: dict, recs: list[dict], mw: list[dict], figures: list[str]) -> None:
    keys = [a["key"] for a in meta["grid"]]
    f = lambda x, spec=".3f": "–" if x is None else format(x, spec)
    t = {r["point"]: r for r in mw}
    base = meta.get("baseline")
    lines = ["# Sweep report", "",
             f"Sweep directory: `{exp}`; config `{meta['config']}`"
             + (f", --set {', '.join(f'{k}={v}' for k, v in meta['overrides'].items())}" if meta["overrides"] else "")
             + f". Regenerate with `mjx-biped analyze {exp}`.", "",
             "Grid: " + " x ".join(f"`{a['key']}` in {{{', '.join(_fmt(v) for v in a['values'])}}}" for a in meta["grid"])
             + f" = {len(recs)} points, evolved in {len(meta['batches'])} batch(es) (one compiled rollout each).", "",
             (f"Baseline: `{base}`; every other point's winners against its winners: exact two-tailed "
              "Mann-Whitney U, A12 = P(point > baseline), no correction for multiple tests." if base else
              "No baseline point (the config's own values are not on the grid; name one with `--baseline KEY=V,...`)."),
             "", "| dir | " + " | ".join(keys) + " | runs | generations | winner median | mean | min | max | "
             "final best (mean) | fall rate | legs | U | p | A12 |",
             "|" + "---|" * (len(keys) + 13)]
    for r in recs:
        vals = f"{r['dir']} | " + " | ".join(_fmt(r[k]) for k in keys)
        if not r["complete"]:
            lines.append(f"| {vals} | unfinished |" + " |" * 11)
            continue
        s = t.get(r["point"], {})
        mark = " (baseline)" if r["point"] == base else ""
        lines.append(f"| {vals}{mark} | {r['runs']} | {r['generations']} | {f(r['winner_median'])} | "
                     f"{f(r['winner_mean'])} | {f(r['winner_min'])} | {f(r['winner_max'])} | {f(r['curve_final'])} | "
                     f"{f(r['fall_rate'], '.2f')} | {f(r['leg_multiplier'])} | {f(s.get('U'), 'g')} | "
                     f"{f(s.get('p'), '.4g')} | {f(s.get('A12'))} |")
    lines += analysis._parts_section(exp, "sweep")
    if figures:
        lines += ["", "## Figures", ""] + [f"![{x}]({x})" for x in figures]
    _write_text(exp / "REPORT.md", "\n".join(lines) + "\n")
