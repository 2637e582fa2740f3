"""Evolution against evolution counts each generation-0 population once (scripts/evidence/fidelity_evolution.py)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast  # make test-fast: this module's tests are all quick

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "results" / "fidelity" / "evolution.json"


def _script():
    spec = importlib.util.spec_from_file_location("fidelity_evolution", ROOT / "scripts/evidence/fidelity_evolution.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(source, seed, backend, g0):
    return {"source": source, "seed": seed, "backend": backend, "best": [g0, g0 + 1], "median": 1.0}


def test_same_seed_runs_on_two_backends_count_once_preferring_warp():
    runs = [_run("jax/run_000", "config seed 0, run 0", "jax", 2.8759),
            _run("jax/run_001", "config seed 0, run 1", "jax", 3.58),
            _run("warp/run_000", "config seed 0, run 0", "warp", 2.8656),
            _run("warp/run_001", "config seed 0, run 1", "warp", 3.57)]
    kept = _script().counted(runs)
    assert [r["source"] for r in kept] == ["warp/run_000", "warp/run_001"]
    assert [r["counted"] for r in runs] == [False, False, True, True]


def test_a_run_without_a_seed_or_a_seed_named_wrongly_is_refused():
    mod = _script()
    with pytest.raises(SystemExit, match="names no seed"):
        mod.counted([_run("a/run_000", "", "warp", 1.0)])
    with pytest.raises(SystemExit, match="share their generation-0 best: a/run_000, b/run_000"):
        mod.counted([_run("a/run_000", "config seed 0, run 0", "warp", 1.0),
                     _run("b/run_000", "config seed 5, run 0", "jax", 1.0)])


def test_the_committed_comparison_counts_each_generation_0_population_once():
    d = json.loads(RESULT.read_text())
    for body, row in d["bodies"].items():
        for side, n in (("project", row["runs_project"]), ("original", row["runs_original"])):
            runs = d[side][body]
            assert all(r.get("seed") and r.get("backend") for r in runs), f"{body} {side}: a run names no seed/backend"
            kept = [r for r in runs if r["counted"]]
            assert len(kept) == n and len({r["seed"] for r in kept}) == n, (body, side)
            assert len({round(r["best"][0], 6) for r in kept}) == n, f"{body} {side}: counted runs share a generation 0"
            assert {r["seed"] for r in runs} == {r["seed"] for r in kept}  # every seed is counted, once
        assert row["best_project"] == [r["best"][d["generations"]] for r in d["project"][body] if r["counted"]]


def test_the_original_ga_curves_file_counts_each_run_once_long_runs_first(tmp_path):
    """scripts/evidence/original_ga_curves.py: a short run that is the start of a long one is that run."""
    spec = importlib.util.spec_from_file_location("original_ga_curves", ROOT / "scripts/evidence/original_ga_curves.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    long_def = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
    (tmp_path / "evolution.json").write_text(json.dumps({
        "original": {"def": [{"source": "all/def_7", "best": long_def[:5]},  # the long run's first generations
                             {"source": "all/def_1", "best": [1.5, 2.5, 3.5, 4.5, 5.5]},
                             {"source": "all/def_2", "best": [0.5] * 5, "counted": False}],
                     "bt": [{"source": "all/bt_5", "best": [2.0] * 5}]},
        "long": {"original_curves": [long_def]}}))
    for r, best in ((2, [3.0, 4.0]), (1, [1.0, 9.0])):
        d = tmp_path / "ode-long-bt" / f"bt_{r}"
        d.mkdir(parents=True)
        (d / "curves.csv").write_text("generation,best,median\n" + "".join(f"{g},{b},0\n" for g, b in enumerate(best)))
    runs = mod.gather(tmp_path)
    assert [(r.source, r.best) for r in runs["def"]] == [("evolution.json long run 1", tuple(long_def)),
                                                         ("evolution.json all/def_1", (1.5, 2.5, 3.5, 4.5, 5.5))]
    assert [r.source for r in runs["bt"]] == ["ode-long-bt/bt_1", "ode-long-bt/bt_2", "evolution.json all/bt_5"]
    assert runs["bt"][0].best == (1.0, 9.0) and "sq" not in runs
