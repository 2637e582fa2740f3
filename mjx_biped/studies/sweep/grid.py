"""The grid of a sweep: axes parsed, expanded into points, validated, grouped into batches that one
compiled rollout can take, and the baseline point found."""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ... import config
from ...config import ConfigError, ExperimentConfig, flatten, parse_override


SWEEP_FORMAT = "mjx_biped.sweep/1"


SWEEP = "sweep.json"


# Fields a batched rollout takes per world or per condition (GA state, seeds, run counts, the leg
# multiplier through model.LegFields, the friction coefficient through the model's geom_friction):
# points differing only in these share one compiled program. Every other field (morphology,
# lifetime, solver settings, ...) is compiled into the program.
BATCHED_KEYS = ("seed", "runs", "condition", "checkpoint_every", "body.leg_multiplier", "body.leg_gene",
                *(f"sim.{f}" for f in config.PER_WORLD_SIM))


BATCHED_PREFIXES = ("ga.", "es.")  # the optimiser (ga.strategy) and its parameters: per condition
# Body genes: their ranges, start values, init and freezing are the GA's (one body map serves them all).
BATCHED_MORPH = ("morph.init", "morph.frozen", "morph.init_sigma")


@functools.lru_cache(maxsize=None)
def _batched(key: str) -> bool:
    return (key in BATCHED_KEYS or key.startswith(BATCHED_PREFIXES) or key in BATCHED_MORPH
            or bool(config.GENE_KEY.fullmatch(key)))


# The most points one sweep takes: each is a full condition (runs x population walkers evolved), and a grid
# beyond this is a typing slip (a range's N given as 100000), not a study; split one into several sweeps.
MAX_POINTS = 10_000

UNBATCHED_GA = ("ga.generations",)  # evolve_group steps its members in lockstep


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
        batch = _batch_index(self.batches)
        return {"format": SWEEP_FORMAT, "config": self.config, "overrides": dict(self.overrides),
                "grid": [{"key": a.key, "values": _axis_values(self, a)} for a in self.axes],
                "config_values": dict(self.base_values),
                "points": [{"name": p.name, "dir": p.dir, "values": dict(p.values), "batch": batch[i]}
                           for i, p in enumerate(self.points)],
                "batches": [[self.points[i].name for i in b] for b in self.batches],
                "baseline": self.baseline}


def _axis_values(plan: Plan, axis: Axis) -> list:
    """The validated values of one axis, in grid order."""
    seen: dict[Any, Any] = {}  # one pass: a dict keeps the first of equal values, as `not in` a list did
    for p in plan.points:
        seen.setdefault(dict(p.values)[axis.key], dict(p.values)[axis.key])
    return list(seen.values())


def _batch_of(plan: Plan, i: int) -> int:
    return _batch_index(plan.batches)[i]


def _batch_index(batches: tuple[tuple[int, ...], ...]) -> dict[int, int]:
    """Point index -> its batch's index (one pass, not a search per point)."""
    return {i: k for k, b in enumerate(batches) for i in b}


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
    if isinstance(a, int) and isinstance(b, int) and _integer_field(key):
        # A whole-number field (ga.population): the evenly spaced values rounded, as np.linspace(...).round()
        values = tuple(int(round(a + k * step)) for k in range(n))
        if len(set(values)) < n:
            raise ConfigError(f"--grid {key}={raw}: {key} is a whole number, and {n} values from {a} to {b} repeat "
                              f"once rounded: at most {abs(b - a) + 1} values")
        return values
    return tuple(float(f"{a + k * step:.12g}") for k in range(n))


def _integer_field(key: str) -> bool:
    """Whether config field ``key`` holds a whole number (False for a key that is not a field: refused later)."""
    try:
        v = config.default(key)
    except (ConfigError, KeyError):
        return False
    return isinstance(v, int) and not isinstance(v, bool)


def fmt_value(v: Any) -> str:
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
    return ",".join(f"{t if tails.count(t) == 1 else k}={fmt_value(v)}" for t, (k, v) in zip(tails, values))


def batch_key(cfg: ExperimentConfig, flat: dict[str, Any] | None = None) -> str:
    """What must be equal for two points to share one compiled rollout (everything not batched); ``flat``:
    ``flatten(cfg.to_dict())`` where the caller has it already."""
    flat = flatten(cfg.to_dict()) if flat is None else flat
    kept = {k: v for k, v in flat.items() if k in UNBATCHED_GA or not _batched(k)}
    return json.dumps(kept, sort_keys=True)


def group(points: tuple[Point, ...], keys: list[str] | None = None) -> tuple[tuple[int, ...], ...]:
    """Point indices grouped into as few batches as possible (one per distinct :func:`batch_key`; ``keys``:
    the points' keys where the caller has them already)."""
    batches: dict[str, list[int]] = {}
    for i, p in enumerate(points):
        batches.setdefault(batch_key(p.cfg) if keys is None else keys[i], []).append(i)
    return tuple(tuple(v) for v in batches.values())


def plan(config_path: str | Path, grid: list[str], overrides: dict | None = None,
         baseline: str | None = None, log=None) -> Plan:
    """Parse, expand and validate a sweep before any compute; raises ConfigError naming the field.

    Every point is ``config.load(config_path, {**overrides, **point})``: the same validation as
    ``--set``. ``baseline`` (``KEY=V,...``; keys left out take the config's own values) names the
    point the others are tested against; by default the config's own values if they are on the grid.
    At most :data:`MAX_POINTS` points; ``log`` is told how many are being planned where they are many.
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
    n_points = math.prod(len(a.values) for a in axes)
    if n_points > MAX_POINTS:  # before any point is resolved: a grid this size took minutes to plan
        shape = " x ".join(f"{len(a.values)} ({a.key})" for a in axes)
        raise ConfigError(f"--grid: {shape} = {n_points} points, more than the {MAX_POINTS} one sweep takes; "
                          "give fewer values, or split the grid into several sweeps")
    if log is not None and n_points >= 1000:  # about a millisecond a point
        log(f"planning the sweep's {n_points} points ...")
    file_values = config.read_file(config_path)  # parsed once, resolved per point
    flat_base = flatten(config.resolve(file_values, overrides).to_dict())  # the file's own errors first
    points, batch_keys = [], []
    width = max(3, len(str(n_points - 1)))
    for combo in itertools.product(*(a.values for a in axes)):
        over = dict(zip(keys, combo))
        try:
            cfg = config.resolve(file_values, {**overrides, **over})
        except ConfigError as e:
            raise ConfigError(f"--grid {e}") from e
        flat = config.flat(cfg)
        values = tuple((k, flat[k]) for k in keys)
        for k, v in values:
            if isinstance(v, str) and not _SAFE.match(v):
                raise ConfigError(f"--grid {k}: {v!r} cannot be part of a directory name (letters, digits, _.+-)")
        name, d = point_name(values), f"p{len(points):0{width}d}"
        points.append(Point(name, values, dataclasses.replace(cfg, condition=_label(name, d)), d))
        batch_keys.append(batch_key(cfg, flat))  # the condition label is batched: the key is the point's
    names = [p.name for p in points]
    if len(set(names)) != len(names):
        raise ConfigError("--grid: two points have the same values after validation (e.g. 1 and 1.0); "
                          "give each value once")
    points = tuple(points)
    p = Plan(str(config_path), tuple(overrides.items()), axes, points, group(points, batch_keys),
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
        if all(same_value(p["values"][k], v) for k, v in values.items()):
            return p["name"]
    if text is not None:
        raise ConfigError(f"--baseline {text}: not a point of the grid "
                          f"({', '.join(f'{k}={fmt_value(v)}' for k, v in values.items())})")
    return None


def same_value(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) and not isinstance(b, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


SHOWN_POINTS = 8  # points named per batch in the plan's lines (a 10,000-point batch was one line of 169,000 characters)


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
        shown = "; ".join(f"{p.points[i].dir} {p.points[i].name}" for i in b[:SHOWN_POINTS])
        more = f"; ... and {len(b) - SHOWN_POINTS} more ({SWEEP} lists every point)" if len(b) > SHOWN_POINTS else ""
        lines.append(f"  batch {k + 1}: {len(b)} point(s), {worlds} worlds per step{why}: {shown}{more}")
    return lines
