"""End to end: the evolve command writes real results, checkpoints, and resumes bit for bit."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from conftest import TINY
from mjx_biped import cli, config, evaluator, experiment, store


def _toml(tmp_path, body=""):
    p = tmp_path / "tiny.toml"
    p.write_text('condition = "tiny"\nruns = 2\ncheckpoint_every = 1\n[ga]\npopulation = 10\ngenerations = 3\n'
                 '[sim]\nlifetime = 1.0\nchunk_steps = 50\n' + body)
    return p


def test_evolve_command_end_to_end(tmp_path, capsys):
    out = tmp_path / "exp"
    assert cli.main(["evolve", str(_toml(tmp_path)), "--out", str(out), "--seed", "3"]) == 0
    log = capsys.readouterr().out
    assert "gen    3/3" in log and "s/gen" in log and "ETA" in log
    summary = json.loads((out / "summary.json").read_text())
    assert summary["condition"] == "tiny" and summary["preset"] == "paper" and summary["seed"] == 3
    assert summary["complete"] and [r["run"] for r in summary["runs"]] == [0, 1]
    for r in summary["runs"]:
        run = out / f"run_{r['run']:03d}"
        rows = list(csv.DictReader((run / "curve.csv").open()))
        assert [int(x["generation"]) for x in rows] == [0, 1, 2, 3]
        assert {"best", "mean"} <= set(rows[0])
        best = [float(x["best"]) for x in rows]
        assert np.isclose(r["winner_fitness"], best[-1], atol=1e-5)  # winner from the last 10 % (gen 3)
        assert r["generations"] == 3
        winner = json.loads((run / "winner.json").read_text())
        assert len(winner["genome"]) == 114 and winner["fitness"] == r["winner_fitness"]
        pop = np.load(run / "population.npz")
        assert pop["genomes"].shape == (10, 114) and np.all(np.diff(pop["fitness"]) <= 0)
        meta = json.loads((run / "config.json").read_text())
        assert meta["config"]["ga"]["population"] == 10 and "jax" in meta["versions"] and "device" in meta["versions"]
    # The run directory is not overwritten by accident.
    assert cli.main(["evolve", str(_toml(tmp_path)), "--out", str(out)]) == 2


def test_stop_and_resume_is_bit_identical(tmp_path):
    cfg = config.resolve(overrides={**TINY, "seed": 7})
    lines: list[str] = []
    experiment.evolve(cfg, tmp_path / "a", log=lines.append)
    _check_compile_message_and_eta(lines, cfg)
    experiment.evolve(cfg, tmp_path / "b", log=lambda s: None, stop_after=1)
    assert not (tmp_path / "b" / "run_000" / "winner.json").exists()
    experiment.evolve(cfg, tmp_path / "b", resume=True, log=lambda s: None)
    for r in range(cfg.runs):
        a, b = (np.load(tmp_path / x / f"run_{r:03d}" / "population.npz") for x in "ab")
        for k in ("genomes", "body", "fitness"):
            assert np.array_equal(a[k], b[k])
        ca, cb = ((tmp_path / x / f"run_{r:03d}" / "curve.csv").read_text() for x in "ab")
        assert ca == cb
    assert json.loads((tmp_path / "a/summary.json").read_text())["runs"] == \
        json.loads((tmp_path / "b/summary.json").read_text())["runs"]


def _check_compile_message_and_eta(lines: list[str], cfg) -> None:
    """The compile is announced before the first generation, whose line has no ETA (it includes the
    compile); later ETAs come from the generations that compiled nothing."""
    import re

    gens = [i for i, line in enumerate(lines) if line.startswith("gen ")]
    worlds = cfg.runs * cfg.ga.population
    announce = [i for i, line in enumerate(lines) if line.startswith(f"compiling the rollout for {worlds} worlds")]
    assert announce and announce[0] < gens[0]
    assert lines[gens[0]].endswith("ETA after the next generation")
    m = re.search(r"(\d+\.\d+) s/gen  ETA (\d+):(\d\d):(\d\d)$", lines[gens[1]])
    dt, eta = float(m.group(1)), 3600 * int(m.group(2)) + 60 * int(m.group(3)) + int(m.group(4))
    assert abs(eta - dt * (cfg.ga.generations - 1)) <= 1.0  # generation 1's own time, not the compile's


def test_resume_rejects_a_checkpoint_of_another_config(tmp_path):
    cfg = config.resolve(overrides={**TINY, "ga.generations": 1})
    experiment.evolve(cfg, tmp_path / "a", log=lambda s: None)
    other = config.resolve(overrides={**TINY, "ga.generations": 1, "ga.mutation_scale": 0.1})
    with pytest.raises(store.CheckpointError, match="ga.mutation_scale"):
        experiment.evolve(other, tmp_path / "a", resume=True, log=lambda s: None)


def test_max_minutes_checkpoints_and_stops_then_resumes(tmp_path, capsys):
    out = tmp_path / "exp"
    # A limit shorter than one generation: generation 0 runs, then the command checkpoints and stops.
    assert cli.main(["evolve", str(_toml(tmp_path)), "--out", str(out), "--max-minutes", "0.0001"]) == cli.EXIT_STOPPED
    assert "time limit reached after generation 0" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["complete"] and summary["runs"][0]["generations"] == 0
    assert cli.main(["evolve", str(_toml(tmp_path)), "--out", str(out), "--resume"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["runs"][0]["generations"] == 3
    assert cli.main(["evolve", str(_toml(tmp_path)), "--out", str(tmp_path / "x"), "--max-minutes", "-1"]) == 2
    assert "--max-minutes" in capsys.readouterr().err


def test_elites_keep_their_outcome_instead_of_a_second_simulation(tmp_path, monkeypatch):
    shapes = []
    call = evaluator.Evaluator.__call__

    def spy(self, genomes, bodies, *a, **k):
        shapes.append(tuple(genomes[0].shape[:2]))
        return call(self, genomes, bodies, *a, **k)

    monkeypatch.setattr(evaluator.Evaluator, "__call__", spy)
    cfg = config.resolve(overrides={**TINY, "ga.generations": 2, "ga.reevaluate_elites": False})
    experiment.evolve(cfg, tmp_path / "skip", log=lambda s: None)
    assert shapes == [(2, 10), (2, 8), (2, 8)]  # 2 elites of 10 per run are not simulated again
    # The elites' outcomes travel in the checkpoint: a stop and --resume changes nothing.
    experiment.evolve(cfg, tmp_path / "stopped", log=lambda s: None, stop_after=1)
    experiment.evolve(cfg, tmp_path / "stopped", resume=True, log=lambda s: None)
    assert shapes[3:] == [(2, 10), (2, 8), (2, 8)]
    for r in range(2):
        a, b = (np.load(tmp_path / x / f"run_{r:03d}" / "population.npz") for x in ("skip", "stopped"))
        assert all(np.array_equal(a[k], b[k]) for k in ("genomes", "body", "fitness"))
    shapes.clear()
    full = config.resolve(overrides={**TINY, "ga.generations": 2, "ga.reevaluate_elites": True})
    experiment.evolve(full, tmp_path / "full", log=lambda s: None)
    assert shapes == [(2, 10)] * 3
    for r in range(2):
        a, b = (np.load(tmp_path / x / f"run_{r:03d}" / "population.npz") for x in ("skip", "full"))
        # Same GA trajectory; re-simulated elites differ only by float rounding of the batch layout.
        assert np.array_equal(a["genomes"], b["genomes"])
        assert np.allclose(a["fitness"], b["fitness"], atol=1e-3)


def test_second_run_with_a_warm_cache_compiles_nothing(tmp_path):
    """The persistent compilation cache: a second evolution of the same shapes loads every program."""
    import os
    import re
    import subprocess
    import sys

    env = {**os.environ, "MJX_BIPED_CACHE": str(tmp_path / "cache")}
    counts = []
    for i in range(2):
        r = subprocess.run([sys.executable, "-m", "mjx_biped.cli", "evolve", "configs/quick.toml",
                            "--set", "runs=2", "--set", "ga.population=10", "--set", "ga.generations=1",
                            "--set", "sim.lifetime=0.25", "--out", str(tmp_path / f"run{i}")],
                           env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        m = re.search(r"XLA: (\d+) program\(s\) compiled, (\d+) loaded", r.stdout)
        assert m, r.stdout
        counts.append((int(m.group(1)), int(m.group(2))))
    (built_1, loaded_1), (built_2, loaded_2) = counts
    assert built_1 > 0 and loaded_1 == 0
    assert built_2 == 0 and loaded_2 == built_1


_KILL_AT_THE_END = """
import os, signal, sys
from mjx_biped import runtime
runtime.configure(sys.argv[2])
from mjx_biped import config, evaluator, experiment, store
real = store.atomic_write
def write(path, data):  # kill -9 the moment the final results start, after the last checkpoint
    if path.name == "winner.json":
        os.kill(os.getpid(), signal.SIGKILL)
    real(path, data)
store.atomic_write = write
experiment.evolve(config.resolve(overrides={overrides!r}), sys.argv[1])
"""


def test_a_kill_after_the_last_checkpoint_is_finished_by_resume(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    over = {**TINY, "seed": 11}
    out = tmp_path / "exp"
    cache = os.environ.get("MJX_BIPED_CACHE") or str(root / ".jax_cache")
    r = subprocess.run([sys.executable, "-c", _KILL_AT_THE_END.format(overrides=over), str(out), cache],
                       capture_output=True, text=True, timeout=600, cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
    assert r.returncode == -9, r.stderr[-2000:]
    assert not (out / "run_000" / "winner.json").exists()
    assert not json.loads((out / "summary.json").read_text())["complete"]
    cfg = config.resolve(overrides=over)
    assert int(store.load_checkpoint(out / "checkpoint.npz", cfg)[1].generation) == cfg.ga.generations
    experiment.evolve(cfg, out, resume=True, log=lambda s: None)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and all(r["winner_fitness"] is not None for r in summary["runs"])
    for run in ("run_000", "run_001"):
        assert json.loads((out / run / "winner.json").read_text())["generation"] >= 0
        assert np.load(out / run / "population.npz")["genomes"].shape == (10, 114)
