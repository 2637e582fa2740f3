"""The paper's protocol: seven conditions x 20 runs, in dependency order, batched by topology.

Stage 1 evolves def, {sq, sq-r} and {bt, bt-r} (each group of one body topology in one batched
rollout); stage 2 evolves the preloaded conditions sq-p and bt-p from stage 1's sq and bt winners.
Every group resumes from its checkpoints, so the protocol can be stopped at any point. The physics is
frozen at the first condition's (:func:`frozen_physics`): a condition started in a later part, by a
later version of the tool, still runs the model the protocol began with.

``only`` restricts a call to some conditions (a *lane*), so that several processes can share one GPU,
each evolving its own lane of the same protocol directory: e.g. ``def`` beside ``sq,sq-r,sq-p`` beside
``bt,bt-r,bt-p``, where each preloaded condition starts the moment its source has finished. Every
condition keeps its own directory, lock and checkpoints, so a part stopped in one layout continues in
any other.
"""

from __future__ import annotations

import json
import sys
import tomllib
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from .. import config, runtime
from ..config import ExperimentConfig
from ..storage import runs as runs_store
from ..storage import store
from ..evolution.watchdog import Stall
from ..outputs import analysis

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"  # package data (configs/ at the root links here)

STAGES = ((("def",), ("sq", "sq-r"), ("bt", "bt-r")), (("sq-p",), ("bt-p",)))
PRELOAD_SOURCE = {"sq-p": "sq", "bt-p": "bt"}
CONDITIONS_IN_ORDER = tuple(n for stage in STAGES for group in stage for n in group)

SCALES = {
    # The paper: 20 runs x 150 walkers x 500 generations x 60 s (as in configs/*.toml).
    "paper": {},
    # Statistically complete (20 runs per condition) but tiny: a few minutes on a 2-core CPU. At these
    # sizes compiling a second batch shape costs more than re-simulating the elites, so they are.
    "smoke": {"runs": 20, "ga.population": 10, "ga.generations": 3, "sim.lifetime": 1.0, "checkpoint_every": 1,
              "ga.reevaluate_elites": True},
    # The smallest that exercises every step (used by the tests).
    "tiny": {"runs": 2, "ga.population": 10, "ga.generations": 1, "sim.lifetime": 1.0, "sim.chunk_steps": 50,
             "checkpoint_every": 1, "ga.reevaluate_elites": True},
}


# The physics of a protocol in progress is its first condition's: the sections a model is built from.
# The implementation (sim.impl, Warp's determinism and its speed-only settings) is each part's own choice,
# recorded in parts.jsonl.
PHYSICS_SECTIONS = ("body.", "sim.", "controller.")
PART_CHOICES = ("sim.impl", "sim.warp_deterministic", *config.SPEED_ONLY)


def frozen_physics(name: str, exp_dir: Path, config_dir: Path = CONFIG_DIR, own: set[str] = frozenset()) -> dict:
    """The physics settings condition ``name`` takes from the protocol's first condition (``def``'s stored
    config.json), where its own file and ``own`` (this call's overrides) do not set them: so that a change
    of the tool's defaults between parts cannot change the physics of the conditions still to start.
    Empty before the first condition has started, and for the first condition itself."""
    first = exp_dir / CONDITIONS_IN_ORDER[0]
    if name == CONDITIONS_IN_ORDER[0] or not (first / runs_store.CONFIG).is_file():
        return {}
    stored = config.flatten(runs_store.read_config(first).to_dict())
    with open(config_dir / f"{name}.toml", "rb") as f:
        mine = set(config.flatten(tomllib.load(f))) | set(own)
    return {k: v for k, v in stored.items() if k.startswith(PHYSICS_SECTIONS) and k not in mine
            and k not in PART_CHOICES}


def condition_config(name: str, exp_dir: Path, scale: str, config_dir: Path = CONFIG_DIR,
                     overrides: dict | None = None) -> ExperimentConfig:
    over = {**SCALES[scale], **(overrides or {})}
    if name in PRELOAD_SOURCE:
        over["preload"] = str(exp_dir / PRELOAD_SOURCE[name])
    over = {**frozen_physics(name, Path(exp_dir), config_dir, set(over)), **over}
    return config.load(config_dir / f"{name}.toml", over)


def physics_changes(exp_dir: Path, scale: str, config_dir: Path = CONFIG_DIR, overrides: dict | None = None) -> list[str]:
    """The settings in which the protocol's frozen physics differs from what today's defaults would give
    the conditions still to start (``reproduce --resume`` says them): ``condition: key (stored, today)``."""
    out = []
    for n in CONDITIONS_IN_ORDER:
        if runs_store.has_checkpoint(Path(exp_dir) / n) or (Path(exp_dir) / n / runs_store.SUMMARY).is_file():
            continue  # started conditions resume with their own stored config
        today = config.flatten(config.load(config_dir / f"{n}.toml", {**SCALES[scale], **(overrides or {})}).to_dict())
        for k, v in frozen_physics(n, Path(exp_dir), config_dir, set(overrides or {}) | set(SCALES[scale])).items():
            if today.get(k) != v:
                out.append(f"{n}: {k} ({v!r} as the protocol started; today's default {today.get(k)!r})")
    return out


def validate(exp_dir: Path, scale: str, config_dir: Path = CONFIG_DIR, overrides: dict | None = None) -> None:
    """Resolve every condition's config before any compute; raises ConfigError naming the field.

    (The preloaded conditions' sources are only checked when their stage starts.)
    """
    if scale not in SCALES:
        raise config.ConfigError(f"--scale: {scale!r} is not one of {', '.join(SCALES)}")
    from ..evolution import evaluator

    for stage in STAGES:
        for group in stage:
            cfgs = [condition_config(n, Path(exp_dir), scale, config_dir, overrides) for n in group]
            for n, cfg in zip(group, cfgs):
                _check_scale(Path(exp_dir) / n, cfg, scale)
            evaluator.preflight(cfgs, sum(c.runs * c.ga.population for c in cfgs))  # fits the device


SCALE_KEYS = tuple(dict.fromkeys(k for over in SCALES.values() for k in over))  # the fields a scale sets


def _check_scale(d: Path, cfg: ExperimentConfig, scale: str) -> None:
    """Refuse a condition started at another scale (or sizes by --set) than ``cfg``'s: a finished one was
    reported 'already complete' at any scale, and the part recorded as this one. A longer ga.generations
    extends a condition still evolving (as resume --set does); a finished one is not extended here."""
    if not (d / runs_store.CONFIG).is_file():
        return
    stored, want = config.flatten(runs_store.read_config(d).to_dict()), config.flatten(cfg.to_dict())
    keys = [k for k in SCALE_KEYS if k != "ga.generations" or _complete(d)]
    diff = [f"{k} {stored.get(k)!r}, not {want.get(k)!r}" for k in keys if stored.get(k) != want.get(k)]
    if diff:
        raise config.ConfigError(
            f"--scale {scale}: {d} was evolved with {', '.join(diff)}: continue the protocol at its own scale "
            f"(mjx-biped resume {d.parent} reads it from parts.jsonl), or give reproduce a new --out")


def _complete(d: Path) -> bool:
    """Whether condition (or sweep point) ``d`` is finished with every final file intact: one whose results
    were lost after its end is not, and its resume rebuilds them from the checkpoint (runs.finished)."""
    try:
        s = runs_store.read_summary(d)
    except runs_store.RunsError:
        return False
    return bool(s.get("complete")) and runs_store.finished(d, s.get("generations_target", -1))


def check_only(only: tuple[str, ...] | None) -> tuple[str, ...] | None:
    """The conditions of a lane, validated: known names, each once; None for the whole protocol."""
    if only is None:
        return None
    if not only:
        raise config.ConfigError(f"--only: empty; name conditions from {', '.join(CONDITIONS_IN_ORDER)}")
    for n in only:
        if n not in CONDITIONS_IN_ORDER:
            raise config.ConfigError(f"--only: {n!r} is not a condition ({', '.join(CONDITIONS_IN_ORDER)})")
    if len(set(only)) != len(only):
        raise config.ConfigError(f"--only: a condition named twice in {','.join(only)}")
    return tuple(only)


def reproduce(exp_dir: str | Path, scale: str = "paper", resume: bool = False, config_dir: Path = CONFIG_DIR,
              overrides: dict | None = None, log: Callable[[str], None] = print,
              stop_after_groups: int | None = None, time_limit: float | None = None,
              stall: Stall = Stall(), only: tuple[str, ...] | None = None) -> dict | None:
    """Run (or continue) the protocol into ``exp_dir`` and finish with the analysis.

    ``stop_after_groups`` stops after that many groups have been evolved in this call (to test
    resumption); ``time_limit`` (seconds) stops with checkpoints when the next generation would
    likely end past it. Either way the function then returns None. ``stall``: see
    :func:`~mjx_biped.evolution.experiment.evolve_group`. ``only``: evolve just these conditions (a
    lane; see the module's docstring); a lane that has finished returns ``{"lane": names}`` without
    the analysis, which needs every condition (``mjx-biped analyze`` reports a partial protocol).
    A preloaded condition whose source is in no lane of this call and not finished waits (None).
    """
    import time

    exp = Path(exp_dir)
    if exp.exists() and any(exp.iterdir()) and not resume:
        raise FileExistsError(f"--out {exp}: not empty; use --resume to continue it")
    only = check_only(only)
    validate(exp, scale, config_dir, overrides)
    for line in physics_changes(exp, scale, config_dir, overrides):
        log(f"frozen physics: {line}")
    if resume and (damaged := analysis.parts_warning(exp)):  # said now, not only inside REPORT.md at the end
        log(f"warning: {damaged}")
    exp.mkdir(parents=True, exist_ok=True)
    started = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    names = only or CONDITIONS_IN_ORDER
    before = _progress(exp, names)
    try:
        finished = _run_stages(exp, scale, config_dir, overrides, log, stop_after_groups, time_limit, t0,
                               stall, only)
    except BaseException:
        # A call that failed or was stopped is a part where it evolved something; one refused before any
        # generation (a checkpoint of another config, say) leaves no record: `resume` continues a protocol
        # with its last part's settings.
        if _progress(exp, names) != before:
            _log_part(exp, scale, overrides, started, time.perf_counter() - t0, names)
        raise
    _log_part(exp, scale, overrides, started, time.perf_counter() - t0, names)
    if not finished:
        return None
    if only is not None and not all(_complete(exp / n) for n in CONDITIONS_IN_ORDER):
        log(f"lane {','.join(only)} complete")
        return {"lane": list(only)}
    result = analysis.analyze(exp)
    log(f"analysis written to {exp / 'REPORT.md'}")
    return result


def _progress(exp: Path, names: tuple[str, ...]) -> dict[str, int]:
    """How far each condition of ``names`` has got (those whose summary can be read; a part's record)."""
    gens = {}
    for n in names:
        try:
            gens[n] = runs_store.progress(exp / n)[0]
        except runs_store.RunsError:
            continue
    return gens


def _log_part(exp: Path, scale: str, overrides: dict | None, started: datetime, wall_s: float,
              names: tuple[str, ...] = CONDITIONS_IN_ORDER) -> None:
    """Append this call's record to ``parts.jsonl``: when, how long, on what, and how far each condition
    (sub-directory ``names``) got (a full-scale protocol or sweep spans many machine sessions; REPORT.md lists them)."""
    from .. import runtime

    v = runtime.versions()
    gens = _progress(exp, names)
    rec = {"started": started.isoformat(timespec="seconds"), "wall_s": round(wall_s, 1), "scale": scale,
           "overrides": overrides or {}, "device": v["device"], "jax": v["jax"], "mujoco": v["mujoco"],
           "generations": gens}
    if names != CONDITIONS_IN_ORDER:
        rec["lane"] = list(names)  # one of several processes side by side (their wall times overlap)
    try:
        store.append_lines(exp / analysis.PARTS, [json.dumps(rec)])
    except runs_store.StorageError as e:
        # A log of the sessions: its loss is said, not raised over the error that stopped the run.
        print(f"mjx-biped: warning: {e}; this call's record not written, the file kept as it was", file=sys.stderr)


def _run_stages(exp: Path, scale: str, config_dir: Path, overrides: dict | None, log: Callable[[str], None],
                stop_after_groups: int | None, time_limit: float | None, t0: float,
                stall: Stall = Stall(), only: tuple[str, ...] | None = None) -> bool:
    """Evolve the groups (of lane ``only``) still to do; True when each of their conditions is complete."""
    import time
    from ..evolution import experiment

    done_groups = 0
    for stage in STAGES:
        for group in stage:
            group = tuple(n for n in group if only is None or n in only)
            if not group:
                continue
            todo = [n for n in group if not _complete(exp / n)]
            if not todo:
                log(f"[{', '.join(group)}] already complete")
                continue
            waiting = [n for n in todo if n in PRELOAD_SOURCE and not _complete(exp / PRELOAD_SOURCE[n])]
            if waiting:  # only a lane meets this: its source is evolved by another process (or call)
                sources = ", ".join(PRELOAD_SOURCE[n] for n in waiting)
                log(f"{', '.join(waiting)} waits for {sources} to finish (it starts from {sources}'s winners): "
                    f"evolve {sources} in a lane of its own beside this one, or in this one "
                    f"(--only {','.join([PRELOAD_SOURCE[n] for n in waiting] + waiting)})")
                return False
            cfgs = [condition_config(n, exp, scale, config_dir, overrides) for n in todo]
            started = any(runs_store.has_checkpoint(exp / n) for n in todo)
            log(f"== {'resuming' if started else 'evolving'} {', '.join(todo)} ==")
            left = None if time_limit is None else time_limit - (time.perf_counter() - t0)
            if left is not None and left <= 0:
                log("time limit reached")
                return False
            experiment.evolve_group(cfgs, [exp / n for n in todo], resume="auto", log=log, time_limit=left,
                                    stall=stall)
            runtime.release_programs()  # the next group builds its own programs (runtime.release_programs)
            if not all(_complete(exp / n) for n in todo):
                return False
            done_groups += 1
            if stop_after_groups is not None and done_groups >= stop_after_groups:
                log("stopping early (stop_after_groups)")
                return False
    return True


def _part_lines(exp: Path) -> list[str]:
    """``parts.jsonl``'s records (analysis.read_parts) as canonical JSON text (key order and spacing do not
    count); RunsError naming the file where a line or the file is damaged (no prefix can be judged)."""
    parts, damaged, problem = analysis.read_parts(exp)
    if problem or damaged:
        raise runs_store.RunsError(f"{exp / analysis.PARTS}: " + (problem or f"line(s) {damaged} unreadable"))
    return [json.dumps(r, sort_keys=True) for r in parts]


def _generations(exp: Path) -> dict[str, int]:
    """Each started condition's last evaluated generation (from its summary.json)."""
    out = {}
    for n in CONDITIONS_IN_ORDER:
        if (exp / n / runs_store.SUMMARY).is_file():
            out[n] = runs_store.progress(exp / n)[0]
    return out


def part_ahead(ours: str | Path, theirs: str | Path) -> tuple[bool, str]:
    """Whether protocol directory ``theirs`` (a part run elsewhere) continues ``ours``: our parts.jsonl is
    a prefix of its own, and every condition we have started it has too, at least as far; and it is
    further (more parts or a later generation). Returns (ahead, the reason in words)."""
    ours, theirs = Path(ours), Path(theirs)
    mine, other = _part_lines(ours), _part_lines(theirs)
    if other[:len(mine)] != mine:
        first = next(i for i, (a, b) in enumerate(zip(mine + [None], other + [None]), 1) if a != b)
        return False, f"parts.jsonl: ours is not a prefix of {theirs}'s (they differ at record {first})"
    g_mine, g_other = _generations(ours), _generations(theirs)
    behind = [f"{n} {g} > {g_other.get(n, 'not started')}" for n, g in g_mine.items() if g_other.get(n, -1) < g]
    if behind:
        return False, f"{theirs} is behind ours in {', '.join(behind)}"
    if len(other) == len(mine) and g_other == g_mine:
        return False, f"{theirs} is the same part as ours ({len(mine)} parts)"
    gains = ", ".join(f"{n} {g_mine.get(n, 0)} -> {g}" for n, g in g_other.items() if g != g_mine.get(n))
    return True, f"{len(other) - len(mine)} more part(s); {gains or 'the same generations'}"


def take_in(ours: str | Path, theirs: str | Path) -> str:
    """Replace protocol directory ``ours`` by ``theirs`` if it is ahead (:func:`part_ahead`), leaving out
    the writing machine's own files (``storage.runs.MACHINE_LOCAL``). Raises RunsError, naming why, if it is not."""
    ahead, why = part_ahead(ours, theirs)
    if not ahead:
        raise runs_store.RunsError(f"not taken in: {why}")
    store.replace_tree(Path(ours), Path(theirs), ignore=runs_store.MACHINE_LOCAL)
    return why
