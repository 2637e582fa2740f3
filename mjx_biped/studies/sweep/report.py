"""Reading a sweep back: sweep.json checked, each point's results, the Mann-Whitney tests against the
baseline, sweep.csv, the figures and REPORT.md (no simulator needed).

Every file is made in memory first and then written whole or not at all (:func:`store.atomic_write
<mjx_biped.storage.store.atomic_write>`), figures first, then sweep.csv, sweep.json and REPORT.md: a full
disk or a refused write is a :class:`~mjx_biped.storage.runs.StorageError` naming the file, and every file of
the last analysis it would have replaced stays as it was (never a truncated or empty one, no temporary file).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ...outputs import analysis
from ...storage import store
from ...storage.runs import RunsError
from .grid import SWEEP, SWEEP_FORMAT, find_baseline, fmt_value, same_value


CSV_COLUMNS = ("point", "complete", "runs", "generations", "winner_median", "winner_mean", "winner_min",
               "winner_max", "curve_final", "fall_rate", "leg_multiplier")


def write_text(path: Path, text: str) -> None:
    """``text`` into ``path``, whole or not at all (:func:`store.atomic_write <mjx_biped.storage.store.atomic_write>`;
    a refused write raises :class:`~mjx_biped.storage.runs.StorageError` naming ``path``)."""
    store.atomic_write(path, text.encode())


def point_dirs(meta: dict) -> list[str]:
    """Each point's directory, in grid order: sweep.json's ``dir``, or its name (sweeps before the index scheme)."""
    return [pt.get("dir", pt["name"]) for pt in meta["points"]]


def is_sweep(d: str | Path) -> bool:
    """Whether ``d`` is a sweep directory (a sweep.json at the top: :func:`read_sweep` checks it)."""
    return (Path(d) / SWEEP).exists()  # a directory in its place too: read_sweep names it


def read_sweep(d: str | Path) -> dict:
    """The sweep.json of a sweep directory, checked; :class:`~mjx_biped.storage.runs.RunsError` naming the file
    if it is unreadable (truncated, say) or not a sweep's."""
    p = Path(d) / SWEEP
    if p.is_dir():
        raise RunsError(f"{p}: is a directory (a sweep's {SWEEP} is a file)")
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


def _csv(keys: list[str], recs: list[dict]) -> bytes:
    """sweep.csv's bytes: one row per point."""
    cols = ["point", "dir", *keys, *CSV_COLUMNS[1:]]
    s = io.StringIO()
    w = csv.writer(s, lineterminator="\n")
    w.writerow(cols)
    for r in recs:
        w.writerow(["" if r[c] is None else (f"{r[c]:.6g}" if isinstance(r[c], float) else r[c]) for c in cols])
    return s.getvalue().encode()


def analyze(exp_dir: str | Path, baseline: str | None = None) -> dict:
    """(Re)write sweep.csv, sweep.json (plan + results + tests), the figures and REPORT.md.

    ``baseline`` (``KEY=V,...``) replaces the baseline stored in sweep.json. Every file is made before any
    is written, and each is written whole or not at all (a refused one: a
    :class:`~mjx_biped.storage.runs.StorageError` naming it; the files not yet rewritten stay as they were).
    """
    exp = Path(exp_dir)
    meta = read_sweep(exp)
    base = find_baseline(meta, baseline) if baseline is not None else meta.get("baseline")
    keys = [a["key"] for a in meta["grid"]]
    conds = _conditions(exp, meta)
    recs = rows(meta, conds)
    mw = tests(meta, conds, base)
    meta = {**meta, "baseline": base, "results": recs, "tests": mw}
    pngs = _figures(meta, recs, conds)
    files = {**pngs, "sweep.csv": _csv(keys, recs),
             SWEEP: (json.dumps(meta, indent=2, allow_nan=True) + "\n").encode(),
             "REPORT.md": _report(exp, meta, recs, mw, list(pngs))}
    for name, data in files.items():  # figures first, REPORT.md (which shows them) last
        store.atomic_write(exp / name, data)
    return {"points": len(recs), "complete": sum(r["complete"] for r in recs), "baseline": base,
            "figures": list(pngs), "tests": mw, "warnings": [w for w in (analysis.parts_warning(exp),) if w]}


def _fixed(meta: dict, recs: list[dict], free: list[str]) -> tuple[dict, list[dict]]:
    """The records whose non-``free`` axes sit at the baseline's values (else each axis's first)."""
    base = next((r for r in recs if r["point"] == meta.get("baseline")), None)
    fixed = {a["key"]: (base[a["key"]] if base else a["values"][0]) for a in meta["grid"] if a["key"] not in free}
    return fixed, [r for r in recs if all(same_value(r[k], v) for k, v in fixed.items())]


def _png(fig) -> bytes:
    """The figure as PNG bytes (as ``savefig(path, dpi=120)`` wrote it), closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return buf.getvalue()


def _figures(meta: dict, recs: list[dict], conds: dict) -> dict[str, bytes]:
    """Heatmap of the winners' median over the first two axes, lines with an interquartile band over the
    first axis (one line per value of the second), and every point's mean best-fitness curve: file name ->
    PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = meta["grid"]
    made: dict[str, bytes] = {}
    winners = {name: c.winners for name, c in conds.items() if c is not None}
    note = lambda fixed: ("; " + ", ".join(f"{k}={fmt_value(v)}" for k, v in fixed.items())) if fixed else ""
    if len(axes) >= 2:
        (ka, va), (kb, vb) = ((a["key"], a["values"]) for a in axes[:2])
        fixed, sel = _fixed(meta, recs, [ka, kb])
        grid = np.full((len(vb), len(va)), np.nan)
        for r in sel:
            if r["complete"]:
                row = [same_value(r[kb], v) for v in vb].index(True)
                grid[row, [same_value(r[ka], v) for v in va].index(True)] = r["winner_median"]
        fig, ax = plt.subplots(figsize=(1.5 + 1.2 * len(va), 1.2 + 0.9 * len(vb)))
        im = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto")
        for (i, j), v in np.ndenumerate(grid):
            if np.isfinite(v):
                ax.text(j, i, f"{v:.2f}", ha="center", va="center", color="w", fontsize=9)
        ax.set_xticks(range(len(va)), [fmt_value(v) for v in va])
        ax.set_yticks(range(len(vb)), [fmt_value(v) for v in vb])
        ax.set_xlabel(ka)
        ax.set_ylabel(kb)
        fig.colorbar(im, ax=ax, label="winner fitness, median over runs (m)")
        ax.set_title("Winners' median" + note(fixed), fontsize=9)
        fig.tight_layout()
        made["sweep_heatmap.png"] = _png(fig)
    ka, va = axes[0]["key"], axes[0]["values"]
    kb, vb = (axes[1]["key"], axes[1]["values"]) if len(axes) > 1 else (None, [None])
    fixed, sel = _fixed(meta, recs, [ka] + ([kb] if kb else []))
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in va)
    xs = np.array(va, float) if numeric else np.arange(len(va))
    fig, ax = plt.subplots(figsize=(6, 4))
    for b in vb:
        line = [(x, winners.get(r["point"])) for x, v in zip(xs, va)
                for r in sel if same_value(r[ka], v) and (kb is None or same_value(r[kb], b)) and r["point"] in winners]
        if not line:
            continue
        x = np.array([p for p, _ in line])
        q = np.array([np.percentile(w, [25, 50, 75]) for _, w in line])
        ax.plot(x, q[:, 1], marker="o", label=None if kb is None else f"{kb}={fmt_value(b)}")
        ax.fill_between(x, q[:, 0], q[:, 2], alpha=0.2)
    if not numeric:
        ax.set_xticks(xs, [fmt_value(v) for v in va])
    ax.set_xlabel(ka)
    ax.set_ylabel("winner fitness (m): median, band = quartiles")
    ax.set_title("Winners along " + ka + note(fixed), fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    made["sweep_lines.png"] = _png(fig)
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
    made["sweep_curves.png"] = _png(fig)
    return made


def _report(exp: Path, meta: dict, recs: list[dict], mw: list[dict], figures: list[str]) -> bytes:
    """REPORT.md's bytes."""
    keys = [a["key"] for a in meta["grid"]]
    f = lambda x, spec=".3f": "–" if x is None else format(x, spec)
    t = {r["point"]: r for r in mw}
    base = meta.get("baseline")
    lines = ["# Sweep report", "",
             f"Sweep directory: `{exp}`; config `{meta['config']}`"
             + (f", --set {', '.join(f'{k}={v}' for k, v in meta['overrides'].items())}" if meta["overrides"] else "")
             + f". Regenerate with `mjx-biped analyze {exp}`.", "",
             "Grid: " + " x ".join(f"`{a['key']}` in {{{', '.join(fmt_value(v) for v in a['values'])}}}" for a in meta["grid"])
             + f" = {len(recs)} points, evolved in {len(meta['batches'])} batch(es) (one compiled rollout each).", "",
             (f"Baseline: `{base}`; every other point's winners against its winners: exact two-tailed "
              "Mann-Whitney U, A12 = P(point > baseline), no correction for multiple tests." if base else
              "No baseline point (the config's own values are not on the grid; name one with `--baseline KEY=V,...`)."),
             "", "| dir | " + " | ".join(keys) + " | runs | generations | winner median | mean | min | max | "
             "final best (mean) | fall rate | legs | U | p | A12 |",
             "|" + "---|" * (len(keys) + 13)]
    for r in recs:
        vals = f"{r['dir']} | " + " | ".join(fmt_value(r[k]) for k in keys)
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
    return ("\n".join(lines) + "\n").encode()
