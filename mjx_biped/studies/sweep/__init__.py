"""Parameter sweeps: the product of a few config axes, each point a full condition, batched by program.

``mjx-biped sweep CONFIG --grid KEY=V1,V2 [--grid KEY=A:B:N] ...`` expands the grid (every point
resolved and validated like ``--set`` before any compute), groups the points into batches that one
compiled rollout can take (points that differ only in GA settings, the seed, the number of runs,
the leg multiplier or the friction: :data:`BATCHED_KEYS`), evolves each batch with
:func:`~mjx_biped.evolution.experiment.evolve_group` (one directory per point, resumable), and writes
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

from .grid import BATCHED_KEYS, SWEEP, SWEEP_FORMAT, Axis, Plan, Point, batch_key, describe, parse_axis, plan
from .report import CSV_COLUMNS, analyze, is_sweep, point_dirs, read_sweep
from .run import run

__all__ = ["BATCHED_KEYS", "CSV_COLUMNS", "SWEEP", "SWEEP_FORMAT", "Axis", "Plan", "Point", "analyze", "batch_key",
           "describe", "is_sweep", "parse_axis", "plan", "point_dirs", "read_sweep", "run"]
