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
