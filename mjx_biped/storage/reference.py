"""Reference curves: another system's runs of the same conditions, set beside ours by ``analyze --beside``.

One JSON file (:func:`write` writes it, :func:`read` reads and checks it)::

    {"format": "mjx-biped reference curves", "version": 1,
     "label": "the original program's own GA (C++/ODE)",
     "source": "where the runs come from and how they were made",
     "conditions": {"def": [{"source": "def_1", "best": [4.1, 4.1, 4.5, ...]}, ...], ...}}

``best`` is one run's best fitness of each generation from generation 0 on (m along +x, the ``best``
column of this project's ``curve.csv``). The runs of one condition may have evolved for different
numbers of generations: a comparison at generation g uses the runs that reached it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from . import store
from .runs import RunsError, as_file

FORMAT, VERSION = "mjx-biped reference curves", 1


@dataclass(frozen=True)
class Run:
    """One reference run: where it comes from and its best fitness per generation."""

    source: str
    best: tuple[float, ...]


@dataclass(frozen=True)
class Reference:
    """Another system's runs, condition by condition."""

    label: str
    source: str
    conditions: dict[str, tuple[Run, ...]]


def _bad(path: Path, field: str, why: str) -> RunsError:
    return RunsError(f"{path}: {field}: {why} (a reference-curves file, {FORMAT} {VERSION}; "
                     "mjx_biped.storage.reference describes it)")


def read(path: str | Path) -> Reference:
    """The reference curves in ``path``; RunsError naming the file and the field where it is not one."""
    p = as_file(path)
    try:
        rec = json.loads(p.read_text())
    except FileNotFoundError as e:
        raise RunsError(f"{p}: not found (a reference-curves file is expected)") from e
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RunsError(f"{p}: not readable JSON ({e})") from e
    if not isinstance(rec, dict):
        raise _bad(p, "the file", f"holds a JSON {type(rec).__name__}, not an object")
    if rec.get("format") != FORMAT or rec.get("version") != VERSION:
        raise _bad(p, "format, version", f"{rec.get('format')!r} {rec.get('version')!r}, "
                   f"expected {FORMAT!r} {VERSION}")
    for key in ("label", "source"):
        if not isinstance(rec.get(key), str) or not rec[key].strip():
            raise _bad(p, key, "missing or not a non-empty string")
    conds = rec.get("conditions")
    if not isinstance(conds, dict) or not conds:
        raise _bad(p, "conditions", "missing or not a non-empty object of condition name -> runs")
    out = {}
    for name, runs in conds.items():
        if not isinstance(runs, list) or not runs:
            raise _bad(p, f"conditions.{name}", "not a non-empty list of runs")
        got = []
        for i, r in enumerate(runs):
            where = f"conditions.{name}[{i}]"
            if not isinstance(r, dict) or not isinstance(r.get("source"), str):
                raise _bad(p, where, "not an object with a string 'source'")
            best = r.get("best")
            if (not isinstance(best, list) or not best
                    or not all(isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b)
                               for b in best)):
                raise _bad(p, f"{where}.best", "not a non-empty list of finite numbers (best fitness per "
                           "generation from 0)")
            got.append(Run(r["source"], tuple(float(b) for b in best)))
        out[str(name)] = tuple(got)
    return Reference(rec["label"], rec["source"], out)


def write(path: str | Path, ref: Reference) -> None:
    """``ref`` as a reference-curves file at ``path``, whole or not at all."""
    rec = {"format": FORMAT, "version": VERSION, "label": ref.label, "source": ref.source,
           "conditions": {n: [{"source": r.source, "best": list(r.best)} for r in runs]
                          for n, runs in ref.conditions.items()}}
    store.atomic_write(Path(path), (json.dumps(rec, indent=1) + "\n").encode())
