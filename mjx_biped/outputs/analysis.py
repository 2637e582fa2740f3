"""From stored runs to the paper's outputs: statistics, figures, tables and REPORT.md.

Regenerates, for the conditions present in an experiment directory (one sub-directory per
condition, as ``mjx-biped reproduce`` writes them): box plots of the winners (paper Fig. 5, 7),
mean best-fitness curves with a spread band (Fig. 6, 8), the mean absolute input-weight table of
the six controllers (Fig. 12), the winners' leg multipliers, and the paper's 14 one-tailed
Mann-Whitney U comparisons with exact p-values and Vargha-Delaney A12 beside the paper's numbers.
Any other condition directory (e.g. the lateral-joint and rough-terrain conditions) is reported in
a section of its own: winners, fall rates where ``mjx-biped evaluate`` wrote them, a two-tailed
comparison against ``def``, its weight table (seven controllers with the lateral hip; the
cross-joint weights of fully connected controllers), and figures.

Every file is made in memory first and written whole or not at all (:func:`store.atomic_write
<mjx_biped.storage.store.atomic_write>`: a temporary file beside it, fsync, rename), figures first and
REPORT.md last: a full disk or a refused write is a :class:`~mjx_biped.storage.runs.StorageError` naming
the file, and the files of the last analysis that it would have replaced stay as they were.
"""

from __future__ import annotations

import io
import json
import math
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from .. import genotype
from ..physics import controller as ctl
from ..storage import reference as reference_store
from ..storage import runs as runs_store
from ..storage import store

CONDITIONS = ("def", "sq", "bt", "sq-p", "sq-r", "bt-p", "bt-r")

# (comparison id, condition, baseline, quantity, paper U, paper p). Quantity "fitness" or
# (controller index, "angle" | "derivative"): |weight| of the 20 winners. All one-tailed, cond > base.
PAPER_COMPARISONS = (
    ("sq > def", "sq", "def", "fitness", 10, 1.008e-09),
    ("bt > def", "bt", "def", "fitness", 0, 7.254e-12),
    ("sq-p > def", "sq-p", "def", "fitness", 0, 7.254e-12),
    ("sq-r > def", "sq-r", "def", "fitness", 0, 7.254e-12),
    ("bt-p > def", "bt-p", "def", "fitness", 36, 6.835e-07),
    ("bt-r > def", "bt-r", "def", "fitness", 0, 7.254e-12),
    ("sq-r > sq-p", "sq-r", "sq-p", "fitness", 14, 3.685e-09),
    ("bt-r > bt-p", "bt-r", "bt-p", "fitness", 0, 7.254e-12),
    ("weight: sq-r upper-body angle > def", "sq-r", "def", (ctl.UB, "angle"), 1, 1.451e-11),
    ("weight: sq-r upper-body derivative > def", "sq-r", "def", (ctl.UB, "derivative"), 0, 7.254e-12),
    ("weight: bt-r upper-body angle > def", "bt-r", "def", (ctl.UB, "angle"), 1, 1.451e-11),
    ("weight: bt-r upper-body derivative > def", "bt-r", "def", (ctl.UB, "derivative"), 8, 4.86e-10),
    ("weight: bt-r swing-knee angle > def", "bt-r", "def", (ctl.SWK, "angle"), 48, 5.68e-06),
    ("weight: bt-r swing-knee derivative > def", "bt-r", "def", (ctl.SWK, "derivative"), 48, 5.68e-06),
)

# Paper Fig. 12: mean |input weight| of the 20 winners, (angle, derivative) per controller.
PAPER_WEIGHTS = {
    "def": ((0.03898, 0.02870), (0.03702, 0.03346), (0.02128, 0.02921),
            (0.03908, 0.03335), (0.02491, 0.02218), (0.03216, 0.03402)),
    "sq-r": ((0.08215, 0.07830), (0.03332, 0.03472), (0.03051, 0.04352),
             (0.01694, 0.02955), (0.02696, 0.03952), (0.03133, 0.02963)),
    "bt-r": ((0.08375, 0.07212), (0.03602, 0.03871), (0.03818, 0.01666),
             (0.05347, 0.05171), (0.03068, 0.03504), (0.02830, 0.02282)),
}


# The paper's other claims that are numbers (its curves, Figs. 6 and 8, are figures only), each as
# (claim in the paper's words, the conditions it needs, a test on their winners -> (holds, our figures)).
# "About three times" is read as a ratio in [2, 4]; "much higher" as a ratio of medians of at least 2.
def _ratio(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.median(a) / np.median(b)) if np.median(b) > 0 else math.inf


def _spread(w: np.ndarray) -> float:
    return float(w.max() - w.min())


PAPER_CLAIMS = (
    ("def winners travel up to about 30 m (Fig. 5; 'distances as high as 30')", ("def",),
     lambda c: (20 <= c["def"].winners.max() <= 45, f"def max {c['def'].winners.max():.1f} m")),
    ("sq has a much higher median than def, and a larger range (Fig. 5)", ("sq", "def"),
     lambda c: (_ratio(c["sq"].winners, c["def"].winners) >= 2 and _spread(c["sq"].winners) > _spread(c["def"].winners),
                f"median ratio {_ratio(c['sq'].winners, c['def'].winners):.2f}, range {_spread(c['sq'].winners):.1f} "
                f"against {_spread(c['def'].winners):.1f} m")),
    ("bt has a slightly larger median than sq, and a shorter range (Fig. 5)", ("bt", "sq"),
     lambda c: (np.median(c["bt"].winners) > np.median(c["sq"].winners) and _spread(c["bt"].winners) < _spread(c["sq"].winners),
                f"medians {np.median(c['bt'].winners):.1f} against {np.median(c['sq'].winners):.1f} m, ranges "
                f"{_spread(c['bt'].winners):.1f} against {_spread(c['sq'].winners):.1f} m")),
    ("sq and bt finish around three times higher than def (Fig. 6)", ("sq", "bt", "def"),
     lambda c: (all(2 <= _ratio(c[n].winners, c["def"].winners) <= 4 for n in ("sq", "bt")),
                ", ".join(f"{n}/def {_ratio(c[n].winners, c['def'].winners):.2f}" for n in ("sq", "bt")))),
    ("sq-r has a higher median than sq-p, and a larger range (Fig. 7)", ("sq-r", "sq-p"),
     lambda c: (np.median(c["sq-r"].winners) > np.median(c["sq-p"].winners)
                and _spread(c["sq-r"].winners) > _spread(c["sq-p"].winners),
                f"medians {np.median(c['sq-r'].winners):.1f} against {np.median(c['sq-p'].winners):.1f} m, ranges "
                f"{_spread(c['sq-r'].winners):.1f} against {_spread(c['sq-p'].winners):.1f} m")),
    ("bt-r's median is more than three times bt-p's and more than four times def's (Fig. 7)", ("bt-r", "bt-p", "def"),
     lambda c: (_ratio(c["bt-r"].winners, c["bt-p"].winners) > 3 and _ratio(c["bt-r"].winners, c["def"].winners) > 4,
                f"bt-r/bt-p {_ratio(c['bt-r'].winners, c['bt-p'].winners):.2f}, "
                f"bt-r/def {_ratio(c['bt-r'].winners, c['def'].winners):.2f}")),
    ("bt-r evolved much longer legs than bt's, closer to the default's (Fig. 11)", ("bt-r",),
     lambda c: (np.median(c["bt-r"].legs) > 1.25, f"bt-r leg multiplier median {np.median(c['bt-r'].legs):.3f}")),
    ("sq-r's body has not moved away from the standard sq body (Fig. 10)", ("sq-r",),
     lambda c: (abs(np.median(c["sq-r"].legs) - 1) < 0.25, f"sq-r leg multiplier median {np.median(c['sq-r'].legs):.3f}")),
)

# A paper result is reproduced where ours points the same way at this one-tailed level.
ALPHA = 0.05


def verdict(rec: dict) -> str:
    """Reproduced, not reproduced, or not yet testable: one of the 14 comparisons (a record of :func:`compare`)."""
    if rec.get("U") is None:
        return f"not yet testable ({', '.join(rec['missing'])} not finished)"
    return "reproduced" if rec["p"] < ALPHA else f"not reproduced (p {rec['p']:.3g} >= {ALPHA})"


def check_claims(conds: dict) -> list[dict]:
    """Each of :data:`PAPER_CLAIMS` against the finished conditions: claim, verdict, our figures."""
    out = []
    for claim, needs, test in PAPER_CLAIMS:
        missing = [n for n in needs if n not in conds]
        if missing:
            out.append({"claim": claim, "verdict": f"not yet testable ({', '.join(missing)} not finished)", "ours": ""})
            continue
        holds, ours = test(conds)
        out.append({"claim": claim, "verdict": "reproduced" if holds else "not reproduced", "ours": ours})
    return out


def _in_progress_section(exp: Path, names: list[str]) -> list[str]:
    """Conditions still evolving: each run's best so far (not yet winners: those come from the last 10 %)."""
    rows = []
    for n in names:
        try:
            curves = runs_store.read_curves(exp / n)
        except runs_store.RunsError:
            continue
        best = curves.max(axis=1)
        rows.append(f"| {n} | {curves.shape[1] - 1} | {np.median(best):.2f} | {best.min():.2f} | {best.max():.2f} |")
    if not rows:
        return []
    return ["", "## In progress: best so far", "",
            "Each run's best distance over the generations evolved so far (m); the winners, chosen from the last "
            "10 % of generations, exist only when a condition has finished.", "",
            "| condition | generation | best so far, median over runs | min | max |", "|---|---|---|---|---|"] + rows


@dataclass(frozen=True)
class Condition:
    """The stored results of one condition."""

    name: str
    winners: np.ndarray      # (runs,) winner fitness
    genomes: np.ndarray      # (runs, 114)
    legs: np.ndarray         # (runs,) winner leg multiplier (1 for fixed bodies... as stored)
    curves: np.ndarray       # (runs, generations + 1) best of generation
    leg_gene: bool
    summary: dict
    layout: genotype.Layout
    fall_rates: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per evaluated run
    # per run whose winner ``evaluate`` re-ran (all runs, or none: see reevaluated), the median distance of its trials
    reevaluated: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reevaluation: str = ""  # how: trials, joint noise, implementation


def reevaluations(recs: list[dict], n_runs: int) -> tuple[np.ndarray, str]:
    """Each run's re-evaluated winner distance, the median of its ``evaluate`` trials (a non-finite trial counts
    as the least distance), and how they were made; empty unless every run has trials, all made alike.

    Why: a stored winner distance is the one evaluation the GA kept. On MJX-Warp, which is not bit-deterministic,
    and with chaotic gaits, selection keeps the walkers whose one evaluation drew high: the protocol's stored
    distances stand above all 8 of their own re-evaluations for 97 of 100 winners
    (results/fidelity/paper-winners-chaos-gpu-tf32.md). The paper's distances, on the original's deterministic ODE,
    are what each genome does every time; re-evaluated ones are the fair comparison."""
    with_trials = [r for r in recs if r.get("fitness_per_trial")]
    how = {(r["trials"], r["noise_rad"], r.get("impl"), r["lifetime"]) for r in with_trials}
    if len(with_trials) != n_runs or len(how) != 1:
        return np.zeros(0), ""
    trials, noise, impl, life = how.pop()
    med = [float(np.median([-np.inf if t is None else t for t in r["fitness_per_trial"]])) for r in with_trials]
    return np.array(med), f"{trials} starts, joint noise {noise:g} rad, {life:g} s" + (f", {impl}" if impl else "")


def mann_whitney(x: np.ndarray, y: np.ndarray) -> dict:
    """One-tailed test that x is stochastically greater than y, exact null distribution.

    Returns U = min(U1, U2) (the paper's convention: U = 0 is full separation), the exact
    one-tailed p (scipy ``method='exact'``) and Vargha-Delaney A12 = P(X > Y) + P(X = Y)/2.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    res = stats.mannwhitneyu(x, y, alternative="greater", method="exact")
    u1 = float(res.statistic)
    return {"U": min(u1, x.size * y.size - u1), "U1": u1, "p": float(res.pvalue), "A12": u1 / (x.size * y.size),
            "n1": int(x.size), "n2": int(y.size)}


def local_weights(genomes: np.ndarray, layout: genotype.Layout) -> np.ndarray:
    """(runs, C, 2) weights of each controller's own joint angle and derivative."""
    w = genotype.weights(np.asarray(genomes), layout).reshape(-1, layout.n_controllers, layout.n_inputs)
    c, li = np.arange(layout.n_controllers), layout.local_inputs
    return np.stack([w[:, c, li[:, 0]], w[:, c, li[:, 1]]], axis=-1)


def cross_weights(genomes: np.ndarray, layout: genotype.Layout) -> np.ndarray:
    """(runs, C) mean |weight| of the other joints' inputs each controller reads (0 when local)."""
    w = np.abs(genotype.weights(np.asarray(genomes), layout)).reshape(-1, layout.n_controllers, layout.n_inputs)
    mask = layout.mask()[:, :layout.n_sensors].copy()
    mask[np.arange(layout.n_controllers)[:, None], layout.local_inputs] = 0.0
    n = np.maximum(mask.sum(1), 1.0)
    return (w[..., :layout.n_sensors] * mask).sum(-1) / n


def load_condition(exp_dir: Path, name: str) -> Condition | None:
    """The finished condition ``exp_dir/name``; None if it is absent (no summary.json) or still in progress.

    A condition that is there but cannot be read (a truncated summary.json, a run's curve.csv missing
    or unparsable, a finished run's winner.json unreadable) raises :class:`~mjx_biped.storage.runs.RunsError`
    naming the file: it is not reported as missing.
    """
    d = exp_dir / name
    if not (d / runs_store.SUMMARY).is_file():
        return None
    summary = runs_store.read_summary(d)
    curves = runs_store.read_curves(d)  # an in-progress condition has its curves too
    if not summary.get("complete"):
        return None
    winners = runs_store.read_winners(d)
    cfg = runs_store.read_config(d)
    evaluated = runs_store.read_evaluations(d)
    re, how = reevaluations(evaluated, len(winners))
    return Condition(
        name=name,
        winners=np.array([w["fitness"] for w in winners], float),
        genomes=np.array([w["genome"] for w in winners], float),
        legs=np.array([w["body"][genotype.LEG_MULTIPLIER] for w in winners], float),
        curves=curves, leg_gene=cfg.body.leg_gene, summary=summary,
        layout=runs_store.layout(d), fall_rates=runs_store.read_fall_rates(d), reevaluated=re, reevaluation=how,
    )


def other_conditions(exp: Path) -> list[str]:
    """Condition directories beyond the paper's seven, sorted by name."""
    if not exp.is_dir():
        return []
    return sorted(p.name for p in exp.iterdir() if p.is_dir() and p.name not in CONDITIONS
                  and (p / runs_store.SUMMARY).is_file())


def two_tailed(x: np.ndarray, y: np.ndarray) -> dict:
    """Exact two-tailed Mann-Whitney U test and A12 of x against y (for conditions beyond the paper)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    res = stats.mannwhitneyu(x, y, alternative="two-sided", method="exact")
    u1 = float(res.statistic)
    return {"U": min(u1, x.size * y.size - u1), "p": float(res.pvalue), "A12": u1 / (x.size * y.size),
            "n1": int(x.size), "n2": int(y.size)}


def compare(conds: dict[str, Condition]) -> list[dict]:
    """The paper's 14 comparisons for the conditions present (missing ones are marked), each with its
    :func:`verdict`."""
    out = []
    for cid, a, b, qty, pu, pp in PAPER_COMPARISONS:
        rec = {"comparison": cid, "condition": a, "baseline": b, "paper_U": pu, "paper_p": pp}
        if a not in conds or b not in conds:
            rec.update({"U": None, "p": None, "A12": None, "missing": [c for c in (a, b) if c not in conds]})
        else:
            if qty == "fitness":
                x, y = conds[a].winners, conds[b].winners
                if conds[a].reevaluated.size and conds[b].reevaluated.size:  # the fair comparison (reevaluations)
                    re = mann_whitney(conds[a].reevaluated, conds[b].reevaluated)
                    rec["reevaluated"] = {**re, "verdict": verdict(re)}
            else:
                c, kind = qty
                k = 0 if kind == "angle" else 1
                x = np.abs(local_weights(conds[a].genomes, conds[a].layout)[:, c, k])
                y = np.abs(local_weights(conds[b].genomes, conds[b].layout)[:, c, k])
            rec.update(mann_whitney(x, y))
        rec["verdict"] = verdict(rec)
        out.append(rec)
    return out


def _png(fig) -> bytes:
    """The figure as PNG bytes (written by :func:`_write`), closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _write(exp: Path, files: dict[str, bytes]) -> None:
    """Each of ``files`` (name -> bytes, in order) into ``exp``, whole or not at all."""
    for name, data in files.items():
        store.atomic_write(exp / name, data)


def _json(obj) -> bytes:
    return (json.dumps(obj, indent=2) + "\n").encode()


def _plots(conds: dict[str, Condition]) -> dict[str, bytes]:
    """The figures of ``conds``: file name -> PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = {}
    extra = tuple(n for n in conds if n not in CONDITIONS)
    beyond = (("def",) + extra) if extra else ()
    for fig_id, names, title in (("fig5_box", ("def", "sq", "bt"), "Winners: default vs albatross bodies (Fig. 5)"),
                                 ("fig7_box", ("def", "sq-p", "sq-r", "bt-p", "bt-r"),
                                  "Winners: incremental conditions (Fig. 7)"),
                                 ("beyond_box", beyond, "Winners: conditions beyond the paper")):
        present = [n for n in names if n in conds]
        if not present:
            continue
        width = max(4.0, 1.6 + 1.3 * len(present))
        fig, ax = plt.subplots(figsize=(width, 4))
        ax.boxplot([conds[n].winners for n in present], tick_labels=present)
        ax.set_ylabel("winner fitness: distance along +x (m)")
        ax.set_title(textwrap.fill(title, 30), fontsize=10)  # two lines where the figure is narrow
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        made[f"{fig_id}.png"] = _png(fig)
    for fig_id, names, title in (("fig6_curves", ("def", "sq", "bt"), "Mean best fitness over generations (Fig. 6)"),
                                 ("fig8_curves", ("def", "sq-p", "sq-r", "bt-p", "bt-r"), "Incremental conditions (Fig. 8)"),
                                 ("beyond_curves", beyond, "Conditions beyond the paper")):
        present = [n for n in names if n in conds]
        if not present:
            continue
        fig, ax = plt.subplots(figsize=(6, 4))
        for n in present:
            c = conds[n].curves
            mean = c.mean(0)
            se = c.std(0, ddof=1) / math.sqrt(c.shape[0]) if c.shape[0] > 1 else np.zeros_like(mean)
            g = np.arange(c.shape[1])
            ax.plot(g, mean, label=n)
            ax.fill_between(g, mean - se, mean + se, alpha=0.25)
        ax.set_xlabel("generation")
        ax.set_ylabel("best fitness (m), mean over runs ± SE")
        ax.set_title(title, fontsize=10)
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        made[f"{fig_id}.png"] = _png(fig)
    return made


def _beyond_section(conds: dict, extras: dict, beyond: list, weights: dict, cross: dict) -> list[str]:
    """REPORT.md lines for the conditions beyond the paper's seven."""
    lines = ["## Beyond the paper", "",
             "Conditions found besides the paper's seven (lateral joints, terrain, controller inputs, ...), "
             "against `def`: exact two-tailed Mann-Whitney U and A12 = P(condition > def). Fall rate: the "
             "share of `mjx-biped evaluate` trials that fell, median over the runs evaluated.", "",
             "| condition | body | ground | inputs | runs | generations | winner median | winner max | fall rate "
             "| U vs def | p | A12 |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    tests = {r["condition"]: r for r in beyond}
    rows = ({"def": conds["def"]} if "def" in conds else {}) | extras  # def first: the baseline
    for n, c in rows.items():
        cfg = c.summary
        t = tests.get(n, {})
        body = ("lateral " if c.layout.lateral else "") + str(cfg.get("morphology", "?"))
        fr = f"{np.median(c.fall_rates):.2f} ({c.fall_rates.size} runs)" if c.fall_rates.size else "–"
        lines.append(f"| {n} | {body} | {cfg.get('terrain', 'flat')} | {c.layout.inputs} | {c.winners.size} | "
                     f"{c.curves.shape[1] - 1} | {np.median(c.winners):.3f} | {c.winners.max():.3f} | {fr} | "
                     f"{_fmt(t.get('U'), 'g')} | {_fmt(t.get('p'))} | {_fmt(t.get('A12'), '.3f')} |")
    names = list(extras)
    n_ctl = max(c.layout.n_controllers for c in extras.values())
    lines += ["", "Mean absolute weight of each controller's own joint angle / derivative"
              + (" and, for fully connected controllers, of the other joints' inputs" if cross else "") + ":", "",
              "| controller | " + " | ".join(f"{n} angle | {n} deriv." + (f" | {n} cross" if n in cross else "")
                                             for n in names) + " |",
              "|---|" + "".join("---|---|" + ("---|" if n in cross else "") for n in names)]
    for k in range(n_ctl):
        row = []
        for n in names:
            w = weights[n]
            row += [f"{w[k][0]:.4f}", f"{w[k][1]:.4f}"] if k < len(w) else ["", ""]
            if n in cross:
                row.append(f"{cross[n][k]:.4f}" if k < len(cross[n]) else "")
        name = (CONTROLLERS_ALL[k] if k < len(CONTROLLERS_ALL) else str(k))
        lines.append(f"| {name} | " + " | ".join(row) + " |")
    return lines + [""]


CONTROLLERS_ALL = genotype.Layout(lateral=True).controllers


# The generations at which ``analyze --beside`` sets our runs beside a reference's (those both reached),
# besides the last generation both reached.
BESIDE_MARKS = (4, 10, 20, 30, 50, 100, 200, 300, 400, 500)


def beside(ref: reference_store.Reference, ours: dict[str, np.ndarray]) -> list[dict]:
    """Our runs beside a reference's, condition by condition: at each generation of :data:`BESIDE_MARKS` that
    both sides reached, and at the last one, each side's best fitness of that generation with an exact
    two-tailed Mann-Whitney U test and A12 = P(ours > theirs).

    ``ours``: condition -> (runs, generations + 1) best of each generation (finished or still evolving).
    A reference run counts at the generations it reached.
    """
    recs = []
    for name, runs in ref.conditions.items():
        if name not in ours:
            continue
        c = ours[name]
        last = min(c.shape[1], max(len(r.best) for r in runs)) - 1
        for g in sorted({g for g in BESIDE_MARKS if g <= last} | {last}):
            theirs = np.array([r.best[g] for r in runs if len(r.best) > g])
            mine = c[:, g]
            recs.append({"comparison": f"{name} vs {ref.label}, generation {g} (two-tailed)", "condition": name,
                         "generation": g, "ours_last_generation": int(c.shape[1] - 1),
                         "ours": {"median": float(np.median(mine)), "min": float(mine.min()), "max": float(mine.max())},
                         "reference": {"runs": int(theirs.size), "median": float(np.median(theirs)),
                                       "min": float(theirs.min()), "max": float(theirs.max())},
                         **two_tailed(mine, theirs)})
    return recs


def _beside_section(ref: reference_store.Reference, recs: list[dict], ours: dict[str, np.ndarray],
                    what: str) -> list[str]:
    """REPORT.md lines of :func:`beside`'s records; ``what`` says which runs of ours (directory, preset)."""
    lines = ["", f"## Beside {ref.label}", "", ref.source, "",
             f"Best fitness of the generation (m along +x), each side's median over its runs (min-max); ours: {what}. "
             "Exact two-tailed Mann-Whitney U; A12 = P(ours > theirs). A reference run counts at the generations "
             "it reached.", ""]
    if not recs:
        return lines + [f"None of its conditions ({', '.join(ref.conditions)}) has runs here yet.", ""]
    lines += ["| condition | generation | theirs: runs | theirs: median (min-max) | ours: runs | ours: median (min-max) "
              "| U | p | A12 |", "|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        t, o = r["reference"], r["ours"]
        lines.append(f"| {r['condition']} | {r['generation']} | {t['runs']} | {t['median']:.2f} ({t['min']:.2f}-{t['max']:.2f})"
                     f" | {r['n1']} | {o['median']:.2f} ({o['min']:.2f}-{o['max']:.2f}) | {_fmt(r['U'], 'g')} | "
                     f"{r['p']:.3g} | {r['A12']:.3f} |")
    for name in dict.fromkeys(r["condition"] for r in recs):
        last = max(r["generation"] for r in recs if r["condition"] == name)
        c = ours[name]
        if c.shape[1] - 1 > last:
            b = c[:, -1]
            lines.append(f"\n{name}: the reference's runs end at generation {last}; ours go on to generation "
                         f"{c.shape[1] - 1}: median {np.median(b):.2f} ({b.min():.2f}-{b.max():.2f}) m.")
    return lines + [""]


def _beside_plot(ref: reference_store.Reference, ours: dict[str, np.ndarray]) -> bytes:
    """beside_curves.png (its PNG bytes): per condition our runs' median best of generation with their range,
    and each reference run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in ref.conditions if n in ours]
    fig, axes = plt.subplots(1, len(names), figsize=(5.5 * len(names), 4), squeeze=False)
    for ax, n in zip(axes[0], names):
        c = ours[n]
        g = np.arange(c.shape[1])
        ax.plot(g, np.median(c, 0), color="C0", label=f"ours ({c.shape[0]} runs): median, range")
        ax.fill_between(g, c.min(0), c.max(0), color="C0", alpha=0.2)
        for i, r in enumerate(ref.conditions[n]):
            ax.plot(np.arange(len(r.best)), r.best, color="C1", lw=0.8, alpha=0.7,
                    label=f"{ref.label} ({len(ref.conditions[n])} runs)" if i == 0 else None)
        ax.set_xlabel("generation")
        ax.set_ylabel("best fitness of the generation (m)")
        ax.set_title(n, fontsize=10)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def _regenerate(exp: Path, beside_path: str | Path | None) -> str:
    """The command that regenerates a report, as REPORT.md prints it."""
    return f"mjx-biped analyze {exp}" + (f" --beside {beside_path}" if beside_path else "")


def _fmt(x, spec=".4g"):
    return "–" if x is None else format(x, spec)


def _wall_hours(parts: list[dict]) -> float:
    """Hours of wall time of ``parts``: the union of their intervals, so that lanes side by side count once
    (a record without a readable start counts whole)."""
    from datetime import datetime

    spans, loose = [], 0.0
    for r in parts:
        try:
            t = datetime.fromisoformat(str(r["started"])).timestamp()
            spans.append((t, t + r["wall_s"]))
        except (KeyError, ValueError):
            loose += r["wall_s"]
    total, end = 0.0, -math.inf
    for a, b in sorted(spans):
        total += max(0.0, b - max(a, end))
        end = max(end, b)
    return (total + loose) / 3600


PARTS = "parts.jsonl"


def read_parts(exp: Path) -> tuple[list[dict], list[int], str | None]:
    """``parts.jsonl``'s readable records, the numbers of its damaged lines, and what is wrong with the file
    as a whole (None: nothing; a directory in its place, or a file that cannot be read)."""
    p = exp / PARTS
    if p.is_dir():
        return [], [], "is a directory, not the file of compute parts"
    if not p.is_file():
        return [], [], None
    try:
        text = p.read_text(errors="replace")
    except OSError as e:
        return [], [], f"cannot be read ({e.strerror or e})"
    parts, damaged = [], []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            ok = isinstance(rec, dict) and isinstance(rec.get("wall_s"), (int, float)) and all(
                isinstance(rec.get(k, {}), dict) for k in ("overrides", "generations"))
        except ValueError:
            ok = False
        if ok:
            parts.append(rec)
        else:  # a record cut short by a kill or a full disk: said, not fatal
            damaged.append(n)
    return parts, damaged, None


def parts_warning(exp: Path) -> str | None:
    """The line ``analyze`` prints where ``parts.jsonl`` is damaged (its report lists the parts it could read)."""
    _, damaged, problem = read_parts(Path(exp))
    p = Path(exp) / PARTS
    if problem:
        return f"{p}: {problem}; REPORT.md lists no compute parts"
    if damaged:
        lines = ", ".join(map(str, damaged[:20])) + (f" and {len(damaged) - 20} more" if len(damaged) > 20 else "")
        return f"{p}: line(s) {lines} unreadable (cut short?), left out of REPORT.md's compute parts"
    return None


def _parts_section(exp: Path, command: str = "reproduce") -> list[str]:
    """The compute sessions that made the experiment (``parts.jsonl``, one line per ``command`` call)."""
    p = exp / PARTS
    parts, damaged, problem = read_parts(exp)
    if not (p.is_file() or problem):
        return []
    lines = ["", "## Compute parts", "", f"Each `mjx-biped {command}` call, with the generation each condition had reached "
             "when it ended.", "", "| started (UTC) | wall time | device | jax / mujoco | settings | generations reached |",
             "|---|---|---|---|---|---|"]
    for r in parts:
        over = ", ".join(f"{k}={v}" for k, v in r.get("overrides", {}).items()) or "preset defaults"
        gens = ", ".join(f"{k} {v}" for k, v in r.get("generations", {}).items()) or "none"
        lines.append(f"| {r.get('started', '?')} | {r['wall_s'] / 60:.1f} min | {r.get('device', '?')} | "
                     f"{r.get('jax', '?')} / {r.get('mujoco', '?')} | "
                     + (f"{r.get('scale', '?')} scale; " if command == "reproduce" else "") + f"{over} | {gens} |")
    lines.append(f"\nTotal: {len(parts)} part(s), {_wall_hours(parts):.2f} h of wall time"
                 + (" (lanes run side by side counted once)." if any("lane" in r for r in parts) else ".")
                 + (f" Unreadable and left out: {p.name} line(s) {', '.join(map(str, damaged))}." if damaged else "")
                 + (f" {p.name} {problem}." if problem else ""))
    return lines


def _experiment_curves(curves: np.ndarray, name: str) -> bytes:
    """curves.png (its PNG bytes): each run's best-of-generation curve and their mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    g = np.arange(curves.shape[1])
    for r, c in enumerate(curves):
        ax.plot(g, c, lw=0.8, alpha=0.5, label="runs" if r == 0 else None)
    ax.plot(g, curves.mean(0), lw=2.0, color="black", label=f"mean of {curves.shape[0]} runs")
    ax.set_xlabel("generation")
    ax.set_ylabel("best fitness (m)")
    ax.set_title(f"{name}: best fitness over generations", fontsize=10)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def body_genes_figure(conds: dict[str, tuple[np.ndarray, np.ndarray]], names: tuple[str, ...]) -> bytes:
    """body.png: per body gene, the winners' values by condition (left) and the course of the population's
    mean and spread over generations, averaged over runs (right). ``conds``: name -> ((runs, K) winners'
    genes, (runs, G, 4K + 1) body curves, runs_store.read_body_curves)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(names)
    fig, axes = plt.subplots(k, 2, figsize=(9, 1.9 * k + 0.6), squeeze=False)
    n_stats = len(runs_store.BODY_STATS)
    for i, gene in enumerate(names):
        left, right = axes[i]
        for j, (cname, (w, bc)) in enumerate(conds.items()):
            x = np.full(len(w), j) + np.linspace(-0.15, 0.15, len(w))
            left.plot(x, w[:, i], "o", ms=3, alpha=0.7)
            left.plot([j - 0.25, j + 0.25], [np.median(w[:, i])] * 2, color="black", lw=1.5)
            g = np.arange(bc.shape[1])
            mean, sd = bc[:, :, n_stats * i].mean(0), bc[:, :, n_stats * i + 1].mean(0)
            right.plot(g, mean, label=cname)
            right.fill_between(g, mean - sd, mean + sd, alpha=0.2)
        left.set_xticks(range(len(conds)), list(conds), fontsize=8)
        left.set_ylabel(gene, fontsize=8)
        right.set_ylabel("population mean +- sd", fontsize=7)
        right.grid(alpha=0.3)
        left.grid(alpha=0.3)
    axes[0, 0].set_title("winners' body genes (scale of the table's value)", fontsize=9)
    axes[0, 1].set_title("over generations (mean of runs)", fontsize=9)
    axes[-1, 1].set_xlabel("generation")
    axes[0, 1].legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


def body_genes_table(winners: list[dict], names: tuple[str, ...]) -> list[str]:
    """Markdown rows of the winners' body genes (per run, then median / min / max)."""
    v = np.array([[w["body_genes"][n] for n in names] for w in winners], float)
    lines = ["| run | fitness | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for r, (w, row) in enumerate(zip(winners, v)):
        lines.append(f"| {r} | {w['fitness']:.3f} | " + " | ".join(f"{x:.3f}" for x in row) + " |")
    for what, f in (("median", np.median), ("min", np.min), ("max", np.max)):
        lines.append(f"| {what} | | " + " | ".join(f"{x:.3f}" for x in f(v, axis=0)) + " |")
    return lines


def analyze_experiment(exp_dir: str | Path, beside_path: str | Path | None = None) -> dict:
    """REPORT.md, stats.json and curves.png of one experiment directory (one condition, finished or not);
    with ``beside_path`` (a reference-curves file) its runs beside the reference's of the same condition."""
    exp = Path(exp_dir)
    ref = reference_store.read(beside_path) if beside_path else None
    s = runs_store.read_summary(exp)
    cfg = runs_store.read_config(exp)
    curves = runs_store.read_curves(exp)
    gen, target = runs_store.progress(exp)
    complete = bool(s.get("complete"))
    name = str(s.get("condition", cfg.condition))
    leg_gene = cfg.body.leg_gene
    winners = runs_store.read_winners(exp) if complete else []
    fit = np.array([w["fitness"] for w in winners], float)
    rec = {"condition": name, "complete": complete, "runs": len(runs_store.summary_runs(exp, s)),
           "generation": gen, "generations_target": target,
           "winners": [{"run": r, "fitness": w["fitness"], "generation": w.get("generation"),
                        **({"leg_multiplier": w["body"][genotype.LEG_MULTIPLIER]} if leg_gene else {})}
                       for r, w in enumerate(winners)],
           "winner_median": float(np.median(fit)) if fit.size else None,
           "winner_min": float(fit.min()) if fit.size else None, "winner_max": float(fit.max()) if fit.size else None,
           "curve_final_mean": float(curves[:, -1].mean())}
    figure = "curves.png"
    png = _experiment_curves(curves, name)
    v = s.get("versions", {})
    lines = [f"# Experiment report: {name}", "",
             f"Experiment directory: `{exp}`. Regenerate with `{_regenerate(exp, beside_path)}`.", "",
             f"Condition `{name}`: {'lateral ' if cfg.body.lateral else ''}{cfg.body.morphology} body"
             f"{' with the leg gene' if leg_gene else ''}, {cfg.sim.terrain} ground, {cfg.controller.inputs} inputs; "
             f"{cfg.ga.population} walkers x {target} generations x {cfg.sim.lifetime} s; {cfg.runs} run(s); "
             f"preset `{cfg.ga.preset}`; seed {cfg.seed}; device {v.get('device', '?')}; "
             f"jax {v.get('jax', '?')}, mujoco {v.get('mujoco', '?')}.", "",
             f"Status: {'complete' if complete else 'in progress'}, generation {gen} of {target}.", ""]
    if winners:
        lines += ["## Winners", "",
                  "| run | fitness | generation |" + (" leg multiplier |" if leg_gene else ""),
                  "|---|---|---|" + ("---|" if leg_gene else "")]
        for w in rec["winners"]:
            lines.append(f"| {w['run']} | {w['fitness']:.3f} | {_fmt(w['generation'], 'd')} |"
                         + (f" {w['leg_multiplier']:.3f} |" if leg_gene else ""))
        lines += ["", f"Winner fitness: median {rec['winner_median']:.3f}, min {rec['winner_min']:.3f}, "
                  f"max {rec['winner_max']:.3f} (m along +x).", ""]
    else:
        lines += ["No winners yet (the experiment is not finished); best fitness so far, run by run: "
                  + ", ".join(f"{c.max():.3f}" for c in curves) + ".", ""]
    files = {figure: png}
    names = cfg.morph.names
    if names:  # body genes: the winners' bodies, the genes' course and the population's spread
        bc = runs_store.read_body_curves(exp, names)
        if winners:
            lines += ["## Body genes", "", "Each gene a scale factor of the body table's value "
                      f"(ranges: {', '.join(f'{g.name} [{g.lo:g}, {g.hi:g}]' for g in cfg.morph.genes)}"
                      f"{'; frozen' if cfg.morph.frozen else ''}).", ""] + body_genes_table(winners, names) + [""]
            rec["body_genes"] = [w["body_genes"] for w in winners]
            files["body.png"] = body_genes_figure({name: (np.array([[w["body_genes"][n] for n in names]
                                                                     for w in winners]), bc)}, names)
        rec["body_spread_final"] = dict(zip(names, bc[:, -1, 1::len(runs_store.BODY_STATS)][:, :len(names)]
                                            .mean(0).round(5).tolist()))
        rec["body_repaired"] = int(bc[:, :, -1].sum())
    if ref:
        ours = {name: curves}
        rec["beside"] = beside(ref, ours)
        lines += _beside_section(ref, rec["beside"], ours, f"`{exp}`, preset `{cfg.ga.preset}`")[1:]
        if rec["beside"]:
            files["beside_curves.png"] = _beside_plot(ref, ours)
    lines += ["## Figures", ""] + [f"![{f}]({f})" for f in files] + [""]
    _write(exp, {**files, "stats.json": _json(rec), "REPORT.md": "\n".join(lines).encode()})
    return {"experiment": name, **rec, "figures": list(files)}


def _ours_beside(exp: Path, names: list[str], loaded: dict[str, Condition]) -> tuple[dict[str, np.ndarray], str]:
    """The best-of-generation curves of the conditions ``names`` in ``exp`` that have readable curves (finished
    or still evolving; the finished ones, ``loaded``, as already read), and which runs they are (directory and
    preset) in words."""
    ours, presets = {}, {}
    for n in names:
        try:
            ours[n] = loaded[n].curves if n in loaded else runs_store.read_curves(exp / n)
            presets.setdefault(runs_store.read_config(exp / n).ga.preset, []).append(n)
        except runs_store.RunsError:
            continue
    what = f"`{exp}`, " + "; ".join(f"preset `{k}` ({', '.join(v)})" for k, v in presets.items())
    return ours, what


def analyze(exp_dir: str | Path, beside_path: str | Path | None = None) -> dict:
    """Write REPORT.md, stats.json, weights.json and the figures into ``exp_dir``.

    ``exp_dir`` is a protocol directory (one sub-directory per condition) or one experiment (its
    summary.json at the top: :func:`analyze_experiment`). ``beside_path``: a reference-curves file
    (:mod:`mjx_biped.storage.reference`) whose runs are set beside ours (:func:`beside`).
    """
    exp = Path(exp_dir)
    if (exp / runs_store.SUMMARY).exists():
        return analyze_experiment(exp, beside_path)
    ref = reference_store.read(beside_path) if beside_path else None
    if runs_store.holds_experiment(exp):
        raise runs_store.RunsError(f"{exp}: an experiment without summary.json yet (nothing to analyze)")
    conds = {n: c for n in CONDITIONS if (c := load_condition(exp, n)) is not None}
    missing = [n for n in CONDITIONS if n not in conds]
    paper_conds = dict(conds)
    extras = {n: c for n in other_conditions(exp) if (c := load_condition(exp, n)) is not None}
    conds.update(extras)
    if not conds and not any((exp / n / runs_store.SUMMARY).is_file() for n in CONDITIONS):
        raise runs_store.RunsError(f"{exp}: no experiment, protocol condition or sweep found (no summary.json "
                                   "at the top or in a condition directory)")
    comparisons = compare(paper_conds)
    beyond = [{"comparison": f"{n} vs def (two-tailed)", "condition": n, "baseline": "def",
               **two_tailed(c.winners, conds["def"].winners)} for n, c in extras.items() if "def" in conds]
    weights = {n: np.abs(local_weights(c.genomes, c.layout)).mean(0).round(5).tolist() for n, c in conds.items()}
    cross = {n: np.abs(cross_weights(c.genomes, c.layout)).mean(0).round(5).tolist()
             for n, c in conds.items() if c.layout.inputs == "full"}
    pngs = _plots(conds) if conds else {}
    ours, what = _ours_beside(exp, list(CONDITIONS) + other_conditions(exp), conds) if ref else ({}, "")
    side = beside(ref, ours) if ref else []
    if side:
        pngs["beside_curves.png"] = _beside_plot(ref, ours)
    figures = list(pngs)

    lines = ["# Reproduction report", "",
             f"Experiment directory: `{exp}`. Regenerate with `{_regenerate(exp, beside_path)}`.", ""]
    if conds:
        any_c = next(iter(conds.values())).summary
        v = any_c.get("versions", {})
        lines += [f"Scale: {any_c.get('population')} walkers x {any_c.get('generations_target')} generations x "
                  f"{any_c.get('lifetime')} s; preset `{any_c.get('preset')}`; device {v.get('device', '?')}; "
                  f"jax {v.get('jax', '?')}, mujoco {v.get('mujoco', '?')}.", ""]
    lines += ["## Conditions", "",
              "Winner: the stored distance of each run's winner (the one evaluation the GA kept). Re-evaluated: the "
              "median of that winner's own `mjx-biped evaluate` trials, where every run has them (on MJX-Warp a kept "
              "distance is the lucky draw of a non-deterministic, chaotic evaluation: docs/physics-fidelity.md).", "",
              "| condition | runs | generations | winner median | winner min | winner max | re-evaluated median (min-max) "
              "| leg multiplier (median) |",
              "|---|---|---|---|---|---|---|---|"]
    progress = {}
    for n in CONDITIONS:
        if n in conds:
            c = conds[n]
            leg = f"{np.median(c.legs):.3f}" if c.leg_gene else "fixed"
            re = (f"{np.median(c.reevaluated):.3f} ({c.reevaluated.min():.3f}-{c.reevaluated.max():.3f}; "
                  f"{c.reevaluation})" if c.reevaluated.size else "–")
            lines.append(f"| {n} | {c.winners.size} | {c.curves.shape[1] - 1} | {np.median(c.winners):.3f} | "
                         f"{c.winners.min():.3f} | {c.winners.max():.3f} | {re} | {leg} |")
        else:
            try:
                progress[n] = runs_store.progress(exp / n)  # stopped mid-way: how far it got
                lines.append(f"| {n} | in progress | {progress[n][0]} of {progress[n][1]} | | | | | |")
            except runs_store.RunsError:
                lines.append(f"| {n} | missing | | | | | | |")
    if missing:
        absent = [n for n in missing if n not in progress]
        said = ([f"in progress {', '.join(f'{n} ({g} of {t})' for n, (g, t) in progress.items())}"] if progress else []) \
            + ([f"not found {', '.join(absent)}"] if absent else [])
        lines += ["", f"Missing conditions (not finished): {'; '.join(said)}."]
    lines += _in_progress_section(exp, [n for n in CONDITIONS if n not in conds])
    lines += _parts_section(exp)
    lines += ["", "## Mann-Whitney U tests (one-tailed, exact, no correction)", "",
              f"Reproduced: our one-tailed p below {ALPHA} in the paper's direction. A distance comparison is made on "
              "the stored winners and, where both conditions' winners were re-evaluated, on those too (the fair "
              "one: see Conditions).", "",
              "| comparison | n1, n2 | U | p | A12 | paper U | paper p | verdict | re-evaluated: U, p, verdict |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in comparisons:
        n = f"{r.get('n1', '–')}, {r.get('n2', '–')}"
        re = r.get("reevaluated")
        re = f"{_fmt(re['U'], 'g')}, {_fmt(re['p'], '.4g')}, {re['verdict']}" if re else "–"
        lines.append(f"| {r['comparison']} | {n} | {_fmt(r['U'], 'g')} | {_fmt(r['p'], '.4g')} | {_fmt(r['A12'], '.3f')} | "
                     f"{r['paper_U']} | {r['paper_p']:.4g} | {r['verdict']} | {re} |")
    lines += ["", "## The paper's other numbers", "",
              "The paper's curves (Figs. 6, 8) are figures only; these are the claims its text makes in numbers.", "",
              "| claim | ours | verdict |", "|---|---|---|"]
    lines += [f"| {c['claim']} | {c['ours']} | {c['verdict']} |" for c in check_claims(paper_conds)]
    if ref:
        lines += _beside_section(ref, side, ours, what)
    lines += ["", "## Mean absolute input weights of the winners (Fig. 12)", "",
              "| controller | " + " | ".join(f"{n} angle | {n} deriv." for n in paper_conds) + " |",
              "|---|" + "---|---|" * len(paper_conds)]
    for c in range(genotype.N_CONTROLLERS):
        row = []
        for n in paper_conds:
            a, d = weights[n][c]
            pa = PAPER_WEIGHTS.get(n)
            row += [f"{a:.4f}" + (f" ({pa[c][0]:.4f})" if pa else ""), f"{d:.4f}" + (f" ({pa[c][1]:.4f})" if pa else "")]
        lines.append(f"| {genotype.CONTROLLERS[c]} | " + " | ".join(row) + " |")
    lines += ["", "Paper values in parentheses.", ""]
    if extras:
        lines += _beyond_section(conds, extras, beyond, weights, cross)
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    _write(exp, {**pngs, "stats.json": _json(comparisons + beyond + side),
                 "weights.json": _json({**weights, **{f"{n} (cross-joint)": v for n, v in cross.items()}}),
                 "REPORT.md": "\n".join(lines).encode()})
    return {"conditions": list(conds), "missing": missing, "comparisons": comparisons, "figures": figures, "beside": side,
            "warnings": [w for w in (parts_warning(exp),) if w]}
