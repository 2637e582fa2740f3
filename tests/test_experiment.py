"""End to end: the evolve command writes real results, checkpoints, and resumes bit for bit."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest

from conftest import TINY
from mjx_biped.evolution import checkpoint, evaluator, experiment
from mjx_biped import cli, config, runtime
from mjx_biped.storage import store


def _toml(tmp_path, body=""):
    p = tmp_path / "tiny.toml"
    p.write_text('condition = "tiny"\nruns = 2\ncheckpoint_every = 1\n[ga]\npopulation = 10\ngenerations = 3\n'
                 '[sim]\nlifetime = 1.0\nchunk_steps = 50\n' + body)
    return p


@pytest.mark.fast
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
    compile), nor has any generation that built or loaded a program (an XLA line before it, e.g. the
    GA's ask at generation 1); the first ETA is the first generation that compiled nothing's own time."""
    import re

    gens = [i for i, line in enumerate(lines) if line.startswith("gen ")]
    worlds = cfg.runs * cfg.ga.population
    announce = [i for i, line in enumerate(lines) if line.startswith(f"compiling the rollout for {worlds} worlds")]
    assert announce and announce[0] < gens[0]
    assert lines[gens[0]].endswith("ETA after the next generation")
    first = next(i for i in gens if not lines[i].endswith("ETA after the next generation"))
    assert all("XLA:" in lines[i - 1] for i in gens if i < first)
    m = re.search(r"gen +(\d+)/.* (\d+\.\d+) s/gen  ETA (\d+):(\d\d):(\d\d)$", lines[first])
    gen, dt = int(m.group(1)), float(m.group(2))
    eta = 3600 * int(m.group(3)) + 60 * int(m.group(4)) + int(m.group(5))
    assert abs(eta - dt * (cfg.ga.generations - gen)) <= 1.0  # that generation's own time, not a compile's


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
    log = capsys.readouterr().out
    # the stop names the command that continues it, as typed (resume takes no --resume)
    assert "time limit reached after generation 0" in log and f"continue with: mjx-biped resume {out}\n" in log
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["complete"] and summary["runs"][0]["generations"] == 0
    assert cli.main(["resume", str(out), "--max-minutes", "0.0001"]) == cli.EXIT_STOPPED
    log = capsys.readouterr().out
    assert "time limit reached after generation 1" in log and f"continue with: mjx-biped resume {out}\n" in log
    assert "--resume" not in log
    assert cli.main(["evolve", str(_toml(tmp_path)), "--out", str(out), "--resume"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["runs"][0]["generations"] == 3
    with pytest.raises(SystemExit) as e:
        cli.main(["evolve", str(_toml(tmp_path)), "--out", str(tmp_path / "x"), "--max-minutes", "-1"])
    assert e.value.code == 2 and "argument --max-minutes" in capsys.readouterr().err


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.skipif(runtime.memory_maps() is None, reason="counts /proc/self/maps (Linux)")
def test_the_programs_of_a_finished_evolution_can_be_freed(tmp_path):
    """runtime.release_programs frees what an evolution compiled: XLA:CPU maps each program's code in
    thousands of pieces, and a process that keeps every program it built (a test worker over many files)
    runs out of Linux's memory maps. Nothing in the project (a module-level cache, a global) may keep them."""
    runtime.release_programs()
    before = runtime.memory_maps()
    experiment.evolve(config.resolve(overrides={**TINY, "ga.generations": 1}), tmp_path / "e", log=lambda s: None)
    grown = runtime.memory_maps() - before
    runtime.release_programs()
    left = runtime.memory_maps() - before
    assert grown > 200 and left < 0.2 * grown, (grown, left)  # 567 and 73 here


_KILL_AT_THE_END = """
import os, signal, sys
from mjx_biped import runtime
runtime.configure(sys.argv[2])
from mjx_biped import config
from mjx_biped.evolution import evaluator, experiment
from mjx_biped.storage import store
real = store.atomic_write
def write(path, data, **kw):  # kill -9 the moment the final results start, after the last checkpoint
    if path.name == "winner.json":
        os.kill(os.getpid(), signal.SIGKILL)
    real(path, data, **kw)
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
    assert int(checkpoint.load_checkpoint(out / "checkpoint.npz", cfg)[1].generation) == cfg.ga.generations
    experiment.evolve(cfg, out, resume=True, log=lambda s: None)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and all(r["winner_fitness"] is not None for r in summary["runs"])
    for run in ("run_000", "run_001"):
        assert json.loads((out / run / "winner.json").read_text())["generation"] >= 0
        assert np.load(out / run / "population.npz")["genomes"].shape == (10, 114)


def _same_results(a, b, runs=2):
    """Whether two experiment directories hold the same final populations, curves, winners and summary runs."""
    for r in range(runs):
        pa, pb = (np.load(x / f"run_{r:03d}" / "population.npz") for x in (a, b))
        assert all(np.array_equal(pa[k], pb[k]) for k in ("genomes", "body", "fitness"))
        for f in ("curve.csv", "winner.json"):
            assert (a / f"run_{r:03d}" / f).read_text() == (b / f"run_{r:03d}" / f).read_text(), f
    sa, sb = (json.loads((x / "summary.json").read_text()) for x in (a, b))
    assert sa["runs"] == sb["runs"] and sa["complete"] and sb["complete"]


def test_a_damaged_checkpoint_falls_back_to_the_one_before(tmp_path, capsys):
    import shutil

    cfg = config.resolve(overrides={**TINY, "seed": 7})
    experiment.evolve(cfg, tmp_path / "a", log=lambda s: None)
    b, c = tmp_path / "b", tmp_path / "c"
    experiment.evolve(cfg, b, log=lambda s: None, stop_after=1)  # checkpoints at 0 (now the previous) and 1
    shutil.copytree(b, c)
    ckpt, prev = b / "checkpoint.npz", b / "checkpoint.prev.npz"
    assert int(checkpoint.load_checkpoint(prev, cfg)[1].generation) == 0
    ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])  # truncated (a full disk)
    assert cli.main(["resume", str(b)]) == 0
    log = capsys.readouterr().out
    assert f"resume: {ckpt}: not a readable mjx_biped checkpoint" in log
    assert f"resuming from {prev} at generation 0" in log
    assert (b / "checkpoint.damaged.npz").exists()  # set aside: the next rotation keeps the good one
    _same_results(tmp_path / "a", b)
    # A flipped byte in the middle: refused too, the previous one taken.
    data = bytearray((c / "checkpoint.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (c / "checkpoint.npz").write_bytes(bytes(data))
    notes = []
    path, loaded, _ = checkpoint.resume_point(c, cfg, notes.append)
    assert path == c / "checkpoint.prev.npz" and int(loaded[1].generation) == 0
    assert "checkpoint.npz" in notes[0] and "at generation 0" in notes[0]
    # Contents changed in a way the archive itself cannot tell (its CRCs rewritten): the checksum does.
    with np.load(c / "checkpoint.prev.npz") as z:
        members = {k: np.array(z[k]) for k in z.files}
    # A checkpoint written before the checksum existed (same format name) still loads.
    np.savez(c / "old.npz", **{k: v for k, v in members.items() if k != "checksum"})
    assert int(checkpoint.load_checkpoint(c / "old.npz", cfg)[1].generation) == 0
    members["state.genomes"][0, 0, 0] += 0.01
    np.savez(c / "checkpoint.npz", **members)
    with pytest.raises(store.DamagedCheckpoint, match="checksum"):
        checkpoint.load_checkpoint(c / "checkpoint.npz", cfg)
    # Arrays whose shapes do not fit the config (a consistent archive, checksum and all): refused.
    _, st, curves, elapsed = checkpoint.load_checkpoint(c / "checkpoint.prev.npz", cfg)
    (tmp_path / "d").mkdir()
    checkpoint.save_checkpoint(tmp_path / "d", cfg, dataclasses.replace(st, genomes=st.genomes[:, :5]), curves, elapsed)
    with pytest.raises(store.DamagedCheckpoint, match=r"state.genomes \(2, 5, 114\) \(expected \(2, 10, 114\)\)"):
        checkpoint.load_checkpoint(tmp_path / "d" / "checkpoint.npz", cfg)
    # Both damaged: one clear line, exit code 2, no traceback, no hint to unpickle.
    (c / "checkpoint.prev.npz").write_bytes(b"PK\x03\x04" + bytes(50))
    assert cli.main(["resume", str(c)]) == 2
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.startswith("mjx-biped: error:")]
    assert len(lines) == 1 and lines[0].startswith("mjx-biped: error: --resume: no usable checkpoint")
    assert "checkpoint.npz" in err and "checkpoint.prev.npz" in err
    assert "Traceback" not in err and "allow_pickle" not in err and "pickle" not in err


def test_resume_needs_only_the_directory(tmp_path, capsys):
    toml = str(_toml(tmp_path))
    full, part = tmp_path / "full", tmp_path / "part"
    given = ["--seed", "3", "--set", "ga.mutation_scale=0.07"]
    assert cli.main(["evolve", toml, *given, "--out", str(full)]) == 0
    assert cli.main(["evolve", toml, *given, "--out", str(part), "--max-minutes", "0.0001"]) == cli.EXIT_STOPPED
    capsys.readouterr()
    # A --set that changes the results is refused, pointing at the directory-only command.
    assert cli.main(["evolve", toml, "--set", "ga.mutation_scale=0.08", "--out", str(part), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "ga.mutation_scale (0.07 -> 0.08)" in err and f"resume needs only the directory: mjx-biped resume {part}" in err
    assert cli.main(["resume", str(part), "--set", "ga.population=20"]) == 2
    err = capsys.readouterr().err
    assert ("--set ga.population: resume may change only checkpoint_every, sim.warp_step, sim.warp_solver_loop, "
            "sim.warp_graph, ga.generations") in err
    # The directory alone (checkpoint_every changed: it changes no result) continues bit for bit.
    assert cli.main(["resume", str(part), "--set", "checkpoint_every=2"]) == 0
    _same_results(full, part)
    assert json.loads((part / "config.json").read_text())["checkpoint_every"] == 2
    # The README's line: the config file without the --set values it was started with.
    assert cli.main(["evolve", toml, "--out", str(part), "--resume"]) == 0
    log = capsys.readouterr().out
    assert f"resume: {part / 'config.json'} is the config" in log and f"{part}: already complete" in log
    _same_results(full, part)


def test_a_run_is_extended_to_more_generations(tmp_path, capsys):
    from mjx_biped.evolution import ga

    short = config.resolve(overrides={**TINY, "seed": 9, "ga.generations": 2})
    long = config.resolve(overrides={**TINY, "seed": 9, "ga.generations": 4})
    x, y = tmp_path / "x", tmp_path / "y"
    experiment.evolve(short, x, log=lambda s: None)
    state = checkpoint.load_checkpoint(x / "checkpoint.npz", short)[1]
    same = ga.retarget(state, short.ga)  # an unchanged end changes nothing
    assert all(np.array_equal(getattr(state, k), getattr(same, k)) for k in vars(state))
    # A winner of generation 2 better than anything to come: outside the new end's window, it must go.
    ckpt = x / "checkpoint.npz"
    _, st, curves, elapsed = checkpoint.load_checkpoint(ckpt, short)
    checkpoint.save_checkpoint(x, short, dataclasses.replace(st, winner_fitness=st.winner_fitness + 1e6), curves,
                          elapsed, checkpoint.load_elites(ckpt))
    assert cli.main(["resume", str(x), "--set", "ga.generations=4"]) == 0
    assert "end moved from generation 2 to 4" in capsys.readouterr().out
    s = json.loads((x / "summary.json").read_text())
    assert s["complete"] and s["generations_target"] == 4 and all(r["generations"] == 4 for r in s["runs"])
    # 2 -> 4 moves the winner's window (the last 10 %: generation 4) past every generation evaluated
    # before, so the extended run is the uninterrupted 4-generation run, winners included.
    experiment.evolve(long, y, log=lambda s: None)
    _same_results(y, x)
    assert all(json.loads((x / f"run_{r:03d}" / "winner.json").read_text())["generation"] == 4 for r in range(2))
    # Not below what was evaluated.
    assert cli.main(["resume", str(x), "--set", "ga.generations=1"]) == 2
    assert f"ga.generations: 1 is below generation 4, which {x} has reached" in capsys.readouterr().err


def test_ctrl_c_between_the_checkpoint_moves_loses_nothing(tmp_path, capsys, monkeypatch):
    """Ctrl-C after the last checkpoint became the previous one, before the new one took its place:
    exit code 130 with the command that continues, which falls back to the previous one."""
    toml = str(_toml(tmp_path))
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert cli.main(["evolve", toml, "--seed", "4", "--out", str(full)]) == 0
    real, moves = store.os.replace, []

    def replace(src, dst):
        if str(dst).endswith("checkpoint.npz"):
            moves.append(dst)
            if len(moves) == 3:  # generation 2's checkpoint: generation 1's is already checkpoint.prev.npz
                raise KeyboardInterrupt
        real(src, dst)

    monkeypatch.setattr(store.os, "replace", replace)
    assert cli.main(["evolve", toml, "--seed", "4", "--out", str(cut)]) == cli.EXIT_INTERRUPTED
    monkeypatch.setattr(store.os, "replace", real)
    err = capsys.readouterr().err
    assert f"stopped; continue with mjx-biped resume {cut}" in err and "Traceback" not in err
    assert not (cut / "checkpoint.npz").exists()
    assert cli.main(["resume", str(cut)]) == 0
    assert f"{cut / 'checkpoint.npz'}: missing; resuming from {cut / 'checkpoint.prev.npz'} at generation 1" \
        in capsys.readouterr().out
    _same_results(full, cut)


def test_a_batch_that_cannot_fit_is_refused_before_compiling(tmp_path, capsys, monkeypatch):
    from mjx_biped.evolution import ga
    from mjx_biped.physics import rollout

    def reached(*a, **k):
        raise AssertionError("compiled or initialised a batch that cannot fit")

    for mod, name in ((rollout, "make_evaluate"), (evaluator, "Evaluator"), (experiment, "Evaluator"), (ga, "init")):
        if hasattr(mod, name):
            monkeypatch.setattr(mod, name, reached)
    monkeypatch.setattr(evaluator, "device_memory", lambda: (2 ** 20, "test device"))
    monkeypatch.setattr(evaluator, "host_available", lambda: 2 ** 20)
    out = tmp_path / "exp"
    assert cli.main(["evolve", str(_toml(tmp_path)), "--out", str(out), "--set", "ga.population=4000"]) == 2
    err = capsys.readouterr().err
    assert "ga.population x runs: 8000 worlds need about" in err and "the test device has 0.0 GiB" in err
    assert "worlds fit" in err and not (out / "summary.json").exists()
    # The protocol and a sweep check every group / batch before writing anything.
    assert cli.main(["reproduce", "--scale", "tiny", "--out", str(tmp_path / "rep")]) == 2
    assert "worlds need about" in capsys.readouterr().err and not (tmp_path / "rep").exists()
    assert cli.main(["sweep", str(_toml(tmp_path)), "--grid", "ga.mutation_scale=0.1,0.2", "--set", "ga.population=4000",
                     "--out", str(tmp_path / "sw")]) == 2
    err = capsys.readouterr().err  # named as the sweep's batch, and what to lower there
    assert "batch 1 (2 points x runs x ga.population): 16000 worlds need about" in err and \
        "lower the points of the grid (split it into several sweeps), runs or ga.population" in err, err
    assert not (tmp_path / "sw").exists()
    # What fits passes, and says its estimate.
    est = evaluator.preflight([config.resolve(overrides={"ga.population": 10})], 2)
    assert 0 < est["need"] < 2 ** 20 and est["worlds"] == 2


def test_a_refusal_after_the_lock_leaves_out_as_it_was(tmp_path):
    """A preload that cannot be read is refused once --out is locked: the lock file (and the directory, where
    the lock made it) go with the refusal."""
    cfg = config.resolve(overrides={**TINY, "preload": str(tmp_path / "nothing")})
    fresh, empty = tmp_path / "fresh", tmp_path / "empty"
    empty.mkdir()
    for out in (fresh, empty):
        with pytest.raises(config.ConfigError, match="preload"):
            experiment.evolve(cfg, out, log=lambda s: None)
    assert not fresh.exists() and list(empty.iterdir()) == []
