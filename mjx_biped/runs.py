"""Reading stored experiment directories (no JAX): summaries, curves, winners.

Used by the preloaded conditions (seeding from another experiment's winners) and the analysis.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np


class RunsError(ValueError):
    """A stored experiment is missing, incomplete or unreadable; the message says which."""


def read_summary(exp_dir: str | Path) -> dict:
    p = Path(exp_dir) / "summary.json"
    if not p.is_file():
        raise RunsError(f"{exp_dir}: no summary.json (not an mjx_biped experiment directory)")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise RunsError(f"{p}: unreadable ({e})") from e


def progress(exp_dir: str | Path) -> tuple[int, int]:
    """(last generation evaluated, generations target) of an experiment, finished or not."""
    s = read_summary(exp_dir)
    try:
        return max((r["generations"] for r in s["runs"]), default=0), int(s["generations_target"])
    except (KeyError, TypeError, ValueError) as e:
        raise RunsError(f"{exp_dir}: summary.json lacks runs/generations ({e})") from e


def layout(exp_dir: str | Path):
    """The experiment's :class:`~mjx_biped.controller.Layout`, from its config.json (the paper's if absent)."""
    from .controller import Layout

    p = Path(exp_dir) / "config.json"
    try:
        cfg = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return Layout()
    return Layout(lateral=bool(cfg.get("body", {}).get("lateral", False)),
                  inputs=cfg.get("controller", {}).get("inputs", "local"))


def read_winners(exp_dir: str | Path, n_runs: int | None = None) -> list[dict]:
    """Winner records (genome, body, fitness, ...) of a finished experiment, run by run."""
    s = read_summary(exp_dir)
    if not s.get("complete"):
        gen, target = progress(exp_dir)
        raise RunsError(f"{exp_dir}: experiment is not finished (generation {gen} of {target})")
    runs = sorted(s["runs"], key=lambda r: r["run"])
    if n_runs is not None and len(runs) < n_runs:
        raise RunsError(f"{exp_dir}: has {len(runs)} runs, {n_runs} needed (one winner per run)")
    expected = layout(exp_dir).genome_size
    out = []
    for r in runs[:n_runs]:
        p = Path(exp_dir) / f"run_{r['run']:03d}" / "winner.json"
        try:
            w = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise RunsError(f"{p}: missing or unreadable ({e})") from e
        if len(w.get("genome", [])) != expected:
            raise RunsError(f"{p}: genome has {len(w.get('genome', []))} genes, expected {expected}")
        out.append(w)
    return out


def read_curves(exp_dir: str | Path) -> np.ndarray:
    """(runs, generations+1) best-of-generation fitness of every run."""
    s = read_summary(exp_dir)
    curves = []
    for r in sorted(s["runs"], key=lambda r: r["run"]):
        with open(Path(exp_dir) / f"run_{r['run']:03d}" / "curve.csv") as f:
            curves.append([float(row["best"]) for row in csv.DictReader(f)])
    n = min(len(c) for c in curves)
    return np.array([c[:n] for c in curves])
