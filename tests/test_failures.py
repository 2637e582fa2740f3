"""Failures the file system, damaged files or the machine cause: one clear line (exit code 2), nothing
misreported, nothing finished lost. The GA loop runs here with :class:`FakeEvaluator` (no simulation)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import types
from pathlib import Path

import numpy as np
import pytest

from mjx_biped.evolution import checkpoint
from mjx_biped import cli, config, runtime
from mjx_biped.storage import runs

ROOT = Path(__file__).resolve().parents[1]
# One run of 8 walkers; the fake evaluator makes the lifetime irrelevant.
SMALL = ["--runs", "1", "--set", "ga.population=8", "--set", "ga.generations=3", "--set", "checkpoint_every=1",
         "--set", "ga.reevaluate_elites=true"]


_jitted = {}
CONFIGURE = runtime.configure  # the real one (the no_compute fixture replaces it)


def _fitness(genomes):
    """The sum of each genome's genes, by a jitted program (built once per shape)."""
    import jax

    fn = _jitted.setdefault("sum", jax.jit(lambda g: g.sum(-1)))
    return fn(genomes)


class FakeEvaluator:
    """Scores without simulating (fitness: the sum of a genome's genes, one small program compiled per
    batch shape, as the rollout is), for tests of the loop around it."""

    impl = "jax"

    def __init__(self, cfgs, per_world_fields=None):
        self.shard = types.SimpleNamespace(n_devices=1)

    def __call__(self, genomes, bodies):
        from mjx_biped.physics import rollout

        out = []
        for g in genomes:
            f = np.asarray(_fitness(g), np.float32)
            no = np.zeros(f.shape, bool)
            out.append(rollout.Outcome(fitness=f, fell=no, nonfinite=no, steps=np.ones(f.shape, np.int32),
                                       foot_steps=np.zeros(f.shape, np.int32)))
        return out


@pytest.fixture
def no_compute(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("compute started before the input was validated")

    monkeypatch.setattr(runtime, "configure", boom)


def _writable(d: Path) -> bool:
    try:
        tempfile.TemporaryFile(dir=d).close()
        return True
    except OSError:
        return False


@pytest.fixture
def read_only(tmp_path):
    """A directory this process cannot write to (root writes through permissions: then /sys)."""
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    if not _writable(d):
        yield d
    elif Path("/sys").is_dir() and not _writable(Path("/sys")):
        yield Path("/sys")
    else:
        pytest.skip("no directory this process cannot write to")
    d.chmod(0o755)


def _fake_run(d: Path, genome=None, body=(1.0, 0.05)) -> Path:
    """A finished run directory of the paper's layout (no simulation)."""
    cfg = config.resolve(overrides={"ga.population": 8})
    d.mkdir(parents=True)
    (d / runs.CONFIG).write_text(json.dumps({"config": cfg.to_dict(), "run": 0}))
    (d / runs.WINNER).write_text(json.dumps({"run": 0, "fitness": 1.0, "generation": 3, "body": list(body),
                                             "genome": [0.01] * 114 if genome is None else genome}))
    return d


def test_unwritable_outputs_are_refused_before_compute(no_compute, read_only, tmp_path, capsys):
    run = _fake_run(tmp_path / "run_000")
    exp = tmp_path / "exp"
    exp.mkdir()
    (exp / runs.CONFIG).write_text(json.dumps(config.resolve().to_dict()))
    genomes = tmp_path / "g.txt"
    genomes.write_text(" ".join(["0.01"] * 114) + "\n")
    for args in (["evolve", "configs/def.toml", "--out", str(read_only / "x")],
                 ["sweep", "configs/sq.toml", "--grid", "ga.mutation_scale=0.1,0.2", "--out", str(read_only / "x")],
                 ["reproduce", "--scale", "tiny", "--out", str(read_only / "x")],
                 ["evaluate", str(run), "--out", str(read_only / "fall.json")],
                 ["score", str(genomes), "--body", "def", "--out", str(read_only / "s.csv")],
                 ["bench", "--out", str(read_only / "b.jsonl")]):
        assert cli.main(args) == 2, args
        err = capsys.readouterr().err
        assert f"{read_only} is not writable" in err and "Traceback" not in err, args
    if read_only.name == "ro":  # an experiment (or a run) that is there but cannot be written to
        for d in (exp, run):
            d.chmod(0o555)
        assert cli.main(["resume", str(exp)]) == 2
        assert f"resume {exp}: {exp} is not writable" in capsys.readouterr().err
        assert cli.main(["evaluate", str(run)]) == 2
        assert f"evaluate {run}: {run} is not writable" in capsys.readouterr().err
        for d in (exp, run):
            d.chmod(0o755)


def test_names_the_file_system_cannot_hold_are_refused_before_compute(no_compute, tmp_path, capsys):
    long = "x" * 300
    assert cli.main(["evolve", "configs/def.toml", "--out", str(tmp_path / long / "exp")]) == 2
    assert "is longer than the 255 bytes the file system allows" in capsys.readouterr().err
    assert cli.main(["evaluate", str(_fake_run(tmp_path / "run")), "--out", str(tmp_path / f"{long}.json")]) == 2
    assert "longer than" in capsys.readouterr().err
    # A condition names the default directory and leads every progress line: short, plain characters.
    for bad in ("c" * 20_000, "a b", "a/b", ""):
        assert cli.main(["evolve", "configs/def.toml", "--set", f"condition={bad!r}"]) == 2
        err = capsys.readouterr().err
        assert "condition: " in err and "is not 1-200 letters, digits or _.+,=-" in err and len(err) < 200
    assert cli.main(["sweep", "configs/sq.toml", "--grid", "ga.mutation_scale=0.1,0.2",
                     "--set", f"condition={'c' * 300}"]) == 2
    assert "condition: " in capsys.readouterr().err
    assert config.resolve(overrides={"condition": "mutation_scale=0.05,leg_multiplier=1.5"})  # a sweep point's


def test_a_cache_variable_naming_a_file_is_refused_naming_the_variable(no_compute, tmp_path, monkeypatch, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    for value, said in ((f, f"MJX_BIPED_CACHE={f}: names a file, not a directory"),
                        (f / "sub", f"MJX_BIPED_CACHE={f / 'sub'}: lies under {f}, a file"),
                        ("", "MJX_BIPED_CACHE is set but empty: name a directory, or unset it"),
                        (" ", "MJX_BIPED_CACHE is set but empty")):
        monkeypatch.setenv("MJX_BIPED_CACHE", str(value))
        for args in (["evolve", "configs/def.toml", "--out", str(tmp_path / "exp")],
                     ["bench", "--batches", "8", "--no-native"]):
            assert cli.main(args) == 2
            err = capsys.readouterr().err
            assert f"error: {said}" in err and err.count("\n") == 1, err
        with pytest.raises(config.ConfigError, match="MJX_BIPED_CACHE"):
            CONFIGURE()  # checked first, before any setting is made
    assert not (tmp_path / "exp").exists()
    monkeypatch.setenv("MJX_BIPED_CACHE", str(tmp_path / "new" / "cache"))  # one still to be made is fine
    assert runtime.cache_path() == tmp_path / "new" / "cache"


@pytest.fixture
def compute_refused(monkeypatch):
    """runtime.configure is a no-op (the session's is done) and every command's compute raises: the checks
    that follow configure (device memory) are reached, the simulation is not."""
    from mjx_biped.outputs import anatomy, benchmark, robustness, score

    def boom(*a, **k):
        raise AssertionError("compute started before the batch's size was checked")

    monkeypatch.setattr(runtime, "configure", lambda *a, **k: None)
    for mod, name in ((benchmark, "run"), (anatomy, "run"), (score, "score"), (robustness, "fall_rate")):
        monkeypatch.setattr(mod, name, boom)


def test_every_batch_size_is_bounded_before_work(compute_refused, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("MJX_BIPED_NO_MEMORY_CHECK", raising=False)
    # bench: numpy's _ArrayMemoryError traceback, after minutes, before this check.
    assert cli.main(["bench", "--bodies", "def", "--batches", "150", "99999999999", "--no-native"]) == 2
    err = capsys.readouterr().err
    assert "error: --batches (def): 99999999999 worlds need about" in err and "lower --batches" in err, err
    assert err.count("\n") == 1
    assert cli.main(["bench-anatomy", "--parts", "bare", "--bodies", "sq", "--batches", "99999999999"]) == 2
    err = capsys.readouterr().err  # it ran out of device memory in a JaxRuntimeError traceback
    assert "error: --batches (sq): 99999999999 worlds need about" in err and err.count("\n") == 1, err
    # Native MuJoCo's rollout holds every step of every world on the host.
    assert cli.main(["bench", "--batches", "100000", "--steps", "1200000"]) == 2
    err = capsys.readouterr().err
    assert "--batches x --steps (def): native MuJoCo's rollout of 100000 worlds x 1200000 steps" in err, err
    # score and evaluate, on a device with room for a few worlds only.
    from mjx_biped.evolution import evaluator

    monkeypatch.setattr(evaluator, "device_memory", lambda: (3 * evaluator.world_bytes(config.resolve())[0], "GPU x"))
    genomes = tmp_path / "g.txt"
    genomes.write_text((" ".join(["0.01"] * 114) + "\n") * 4)
    assert cli.main(["score", str(genomes), "--body", "def"]) == 2
    err = capsys.readouterr().err
    assert f"GENOMES {genomes} (4 genomes): 4 worlds need about" in err and "about 3 worlds fit" in err, err
    monkeypatch.setattr(evaluator, "host_available", lambda: 10**6)  # native MuJoCo: a model and data a genome
    assert cli.main(["score", str(genomes), "--body", "def", "--engine", "native"]) == 2
    err = capsys.readouterr().err
    assert f"GENOMES {genomes} (4 genomes): native MuJoCo needs about" in err, err
    run = _fake_run(tmp_path / "run_000")
    assert cli.main(["evaluate", str(run), "--trials", "4"]) == 2
    err = capsys.readouterr().err
    assert "--trials x runs (1 run(s)): 4 worlds need about" in err and "lower --trials" in err, err
    assert not (run / runs.FALL_RATE).exists()
    monkeypatch.setenv("MJX_BIPED_NO_MEMORY_CHECK", "true")  # neither 1 nor 0: it skipped nothing, silently
    for args in (["bench", "--bodies", "def", "--batches", "8", "--no-native"], ["evaluate", str(run), "--trials", "4"],
                 ["score", str(genomes), "--body", "def", "--engine", "native"]):
        assert cli.main(args) == 2
        err = capsys.readouterr().err
        assert "error: MJX_BIPED_NO_MEMORY_CHECK=true: 1 skips the memory checks, 0 or unset keeps them" in err, err
        assert err.count("\n") == 1, err


def test_a_full_disk_stops_with_one_line_the_checkpoint_kept_and_the_resume_command(tmp_path, monkeypatch, capsys):
    """From generation 2 on no file may grow past 2 kB (RLIMIT_FSIZE, as a full disk): the checkpoint of
    generation 2 cannot be written; the one of generation 1 stays, and resume finishes the run."""
    out = tmp_path / "exp"
    child = f"""
import resource, sys
sys.path.insert(0, {str(ROOT / 'tests')!r})
from test_failures import FakeEvaluator
from mjx_biped import cli
from mjx_biped.evolution import evaluator

class Limited(FakeEvaluator):
    calls = 0

    def __call__(self, genomes, bodies):
        Limited.calls += 1
        if Limited.calls == 3:
            resource.setrlimit(resource.RLIMIT_FSIZE, (2048, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
        return super().__call__(genomes, bodies)

evaluator.Evaluator = Limited
sys.exit(cli.main(sys.argv[1:]))
"""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MJX_BIPED_NO_MEMORY_CHECK": "1",
           "MJX_BIPED_CACHE": os.environ.get("MJX_BIPED_CACHE") or str(ROOT / ".jax_cache")}
    r = subprocess.run([sys.executable, "-c", child, "evolve", "configs/def.toml", *SMALL, "--out", str(out)],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"{out / runs.CHECKPOINT}: cannot be written (File too large)" in r.stderr
    assert f"{out / runs.CHECKPOINT} at generation 1); those checkpoints are intact" in r.stderr
    assert r.stderr.strip().endswith(f"continue with mjx-biped resume {out}")
    assert not list(out.rglob("*.tmp"))
    from mjx_biped.evolution import experiment

    assert int(checkpoint.load_checkpoint(out / runs.CHECKPOINT)[1].generation) == 1
    monkeypatch.setattr(experiment.evaluator, "Evaluator", FakeEvaluator)
    assert cli.main(["resume", str(out)]) == 0
    assert runs.read_summary(out)["complete"] and "gen    3/3" in capsys.readouterr().out


@pytest.mark.parametrize("damage, needle", [
    ({"genome": [0.01] * 113 + [float("nan")]}, "gene 113 of its genome is nan"),
    ({"genome": [0.01] * 100}, "genome has 100 genes, expected 114"),
    ({"genome": ["a"] * 114}, "its genome is not a list of numbers"),
    ({"body": [1.0]}, "its body is not the body genotype"),
    ({"fitness": float("nan")}, "not a winner record"),
])
def test_a_damaged_winner_is_refused_naming_it(no_compute, tmp_path, capsys, damage, needle):
    run = _fake_run(tmp_path / "run_000")
    w = {**json.loads((run / runs.WINNER).read_text()), **damage}
    (run / runs.WINNER).write_text(json.dumps(w))
    with pytest.raises(runs.RunsError, match=needle):
        runs.read_run(run)
    for args in (["evaluate", str(run), "--trials", "4"], ["render", str(run)]):
        assert cli.main(args) == 2
        err = capsys.readouterr().err
        assert f"{run / runs.WINNER}: " in err and needle in err and "Traceback" not in err


def test_every_file_read_back_is_checked_naming_it(tmp_path):
    import shutil

    exp = tmp_path / "exp"
    exp.mkdir()
    cfg = config.resolve(overrides={"runs": 1, "ga.population": 8, "ga.generations": 1})
    (exp / runs.CONFIG).write_text(json.dumps(cfg.to_dict()))
    rd = runs.run_dir(exp, 0)
    rd.mkdir()
    summary = {"complete": True, "generations_target": 1, "runs": [{"run": 0, "generations": 1}]}
    for bad in ({**summary, "runs": [{"run": "0"}]}, {**summary, "complete": "yes"}, [summary]):
        (exp / runs.SUMMARY).write_text(json.dumps(bad))
        with pytest.raises(runs.RunsError, match="summary.json"):
            runs.read_summary(exp)
    (exp / runs.SUMMARY).write_text(json.dumps(summary))
    assert runs.progress(exp) == (1, 1)
    # A curve.csv with a generation missing (rows cut out, appended twice): not the run's curve.
    (rd / runs.CURVE).write_text(",".join(runs.CURVE_COLUMNS) + "\n0,1,0,0,0,0,0,1\n2,1,0,0,0,0,0,1\n")
    with pytest.raises(runs.RunsError, match="curve.csv: its generations are not 0, 1, 2"):
        runs.read_curves(exp)
    # Populations: the wrong genome width, a non-finite gene, a damaged archive.
    pop = rd / runs.POPULATION
    for genomes, needle in ((np.zeros((8, 113), np.float32), "arrays of shapes"),
                            (np.full((8, 114), np.nan, np.float32), "non-finite")):
        np.savez(pop, genomes=genomes, body=np.ones((8, 2), np.float32), fitness=np.zeros(8, np.float32))
        with pytest.raises(runs.RunsError, match=needle):
            runs.read_populations(exp, 3)
    pop.write_bytes(pop.read_bytes()[:200])
    with pytest.raises(runs.RunsError, match="population.npz: missing or unreadable"):
        runs.read_populations(exp, 3)
    # A config.json that is there but damaged is an error, not the paper's layout.
    shutil.copy(exp / runs.CONFIG, tmp_path / "config.bak")
    (exp / runs.CONFIG).write_text("{")
    with pytest.raises(runs.RunsError, match="config.json"):
        runs.layout(exp)
    # Fall rates: a damaged file is named; a run without a finite trial has no rate (not 0).
    (rd / runs.FALL_RATE).write_text('{"fall_rate": 3}')
    with pytest.raises(runs.RunsError, match="fall_rate.json: fall_rate 3"):
        runs.read_fall_rates(exp)
    (rd / runs.FALL_RATE).write_text('{"fall_rate": null}')
    assert runs.read_fall_rates(exp).size == 0


@pytest.fixture(scope="module")
def finished_exp(tmp_path_factory):
    """A finished experiment (1 run of 8 walkers, 2 generations, evolved with FakeEvaluator: no simulation)
    and a sweep directory's sweep.json beside it."""
    from mjx_biped.evolution import experiment
    from mjx_biped.studies import sweep

    top = tmp_path_factory.mktemp("read_back")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(experiment.evaluator, "Evaluator", FakeEvaluator)
        cfg = config.load("configs/def.toml", {"runs": 1, "ga.population": 8, "ga.generations": 2,
                                               "checkpoint_every": 1, "ga.reevaluate_elites": True})
        experiment.evolve(cfg, top / "exp", log=lambda line: None)
    (top / "sw").mkdir()
    plan = sweep.plan("configs/sq.toml", ["seed=1,2"])
    (top / "sw" / sweep.SWEEP).write_text(json.dumps(plan.to_dict(), indent=2) + "\n")
    return top


SHAPES = {  # what a damaged file can look like
    "random bytes": lambda p: p.write_bytes(np.random.default_rng(7).bytes(300)),
    "JSON of the wrong type": lambda p: p.write_text("[1, 2]"),
    "empty": lambda p: p.write_bytes(b""),
    "truncated": lambda p: p.write_bytes(p.read_bytes()[:len(p.read_bytes()) // 2]),
    "a directory": lambda p: (p.unlink(), p.mkdir()),
}
READ_BACK = [  # (file, the commands that read it back and must refuse it before compute)
    ("summary.json", ("analyze",)),
    ("config.json", ("analyze", "resume")),
    ("run_000/curve.csv", ("analyze",)),
    ("run_000/winner.json", ("analyze", "render", "evaluate", "export-body")),
    ("run_000/config.json", ("render", "evaluate", "export-body")),
    ("run_000/population.npz", ("bench-physics",)),
    ("config.json", ("bench-physics",)),
    ("checkpoint.npz", ("resume",)),  # with checkpoint.prev.npz damaged the same way: no good one left
    ("sw/sweep.json", ("analyze", "sweep")),
]


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("name, command", [(f, c) for f, cs in READ_BACK for c in cs])
def test_every_file_read_back_in_every_shape_is_one_line_naming_it(finished_exp, tmp_path, monkeypatch, capsys,
                                                                   name, command, shape):
    import shutil

    from mjx_biped.evolution import experiment

    top = tmp_path / "t"
    shutil.copytree(finished_exp, top)
    exp, target = top / "exp", (top / name if name.startswith("sw/") else top / "exp" / name)
    SHAPES[shape](target)
    if name == "checkpoint.npz":
        SHAPES[shape](exp / runs.CHECKPOINT_PREV)
    run = exp / "run_000"
    argv = {"analyze": ["analyze", str(target.parent.parent if name.startswith("run_") else target.parent)],
            "resume": ["resume", str(exp), "--set", "ga.generations=3"],  # extended: the checkpoint is read
            "render": ["render", str(run), "--no-video"], "evaluate": ["evaluate", str(run), "--trials", "4"],
            "export-body": ["export-body", str(run), "--out", str(tmp_path / "body.xml")],
            "bench-physics": ["bench-physics", str(exp), "--top", "2"],
            "sweep": ["sweep", "configs/sq.toml", "--grid", "seed=1,2", "--out", str(top / "sw"), "--resume"]}[command]
    monkeypatch.setattr(experiment.evaluator, "Evaluator", FakeEvaluator)
    if command != "resume":  # resume opens its checkpoint after configure (nothing simulates: FakeEvaluator)
        monkeypatch.setattr(runtime, "configure", lambda *a, **k: (_ for _ in ()).throw(AssertionError("compute")))
    before = sorted(p.relative_to(top) for p in top.rglob("*") if p.name != runs.LOCK)
    assert cli.main(argv) == 2, (name, shape)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(target) in err and "Traceback" not in err and "pickle" not in err, err
    if shape == "a directory":
        assert "is a directory" in err, err
    if shape == "JSON of the wrong type" and name == "run_000/config.json":
        assert "not a readable run config (a JSON list;" in err, err  # said in words, not a TypeError's
    assert sorted(p.relative_to(top) for p in top.rglob("*") if p.name != runs.LOCK) == before  # nothing lost


@pytest.mark.parametrize("name", ["summary.json", "run_000/population.npz", "run_000/curve.csv"])
def test_a_directory_where_a_result_is_written_is_refused_before_compute(finished_exp, tmp_path, monkeypatch,
                                                                         capsys, name):
    """It failed every write of the file after the generations were computed, with "make room" for advice."""
    import shutil

    from mjx_biped.evolution import experiment

    exp = tmp_path / "exp"
    shutil.copytree(finished_exp / "exp", exp)
    (exp / name).unlink()
    (exp / name).mkdir()

    class Refused(FakeEvaluator):
        def __call__(self, genomes, bodies):
            raise AssertionError("evolved despite a directory in a result's place")

    monkeypatch.setattr(experiment.evaluator, "Evaluator", Refused)
    assert cli.main(["resume", str(exp), "--set", "ga.generations=3"]) == 2
    err = capsys.readouterr().err
    assert f"error: {exp / name}: is a directory where def's {Path(name).name} is written" in err, err
    assert err.count("\n") == 1 and "make room" not in err
    assert int(checkpoint.load_checkpoint(exp / runs.CHECKPOINT)[1].generation) == 2  # nothing moved on
    if name == "summary.json":  # and a file where a run directory is made
        (exp / name).rmdir()
        shutil.rmtree(exp / "run_000")
        (exp / "run_000").write_text("x")
        assert cli.main(["resume", str(exp), "--set", "ga.generations=3"]) == 2
        err = capsys.readouterr().err
        assert f"error: {exp / 'run_000'}: is a file where a run directory is made" in err, err


def test_evaluate_refuses_a_directory_where_it_writes_the_fall_rate(no_compute, tmp_path, capsys):
    run = _fake_run(tmp_path / "run_000")
    for name, flags in (("fall_rate.json", []), ("fall_rate_rough.json", ["--terrain", "rough"])):
        (run / name).mkdir()
        assert cli.main(["evaluate", str(run), "--trials", "4", *flags]) == 2
        err = capsys.readouterr().err
        assert f"evaluate: {run / name} is a directory where the fall rates are written" in err, err
    assert cli.main(["evaluate", str(tmp_path), "--trials", "4"]) == 2  # the condition's run, then its own
    assert f"{run / 'fall_rate.json'} is a directory" in capsys.readouterr().err
    (run / "fall_rate.json").rmdir()
    (tmp_path / "fall_rates.json").mkdir()
    assert cli.main(["evaluate", str(tmp_path), "--trials", "4"]) == 2
    assert f"{tmp_path / 'fall_rates.json'} is a directory" in capsys.readouterr().err


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("ext", [".txt", ".npy", ".json"])
def test_every_genome_file_in_every_shape_is_one_line_naming_it(no_compute, tmp_path, capsys, ext, shape):
    p = tmp_path / f"genomes{ext}"
    if ext == ".npy":
        np.save(p, np.full((2, 114), 0.01))
    else:
        p.write_text(json.dumps([[0.01] * 114]) if ext == ".json" else " ".join(["0.01"] * 114) + "\n")
    SHAPES[shape](p)
    assert cli.main(["score", str(p), "--body", "def"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"GENOMES {str(p)!r}" in err and "pickle" not in err, err
    assert err.count("GENOMES") == 1 and ("is a directory" in err) == (shape == "a directory"), err


def test_a_damaged_parts_record_is_said_on_the_terminal(finished_exp, tmp_path, capsys):
    import shutil

    proto = tmp_path / "proto"
    shutil.copytree(finished_exp / "exp", proto / "def")
    rec = {"started": "2026-12-17T00:00:00+00:00", "wall_s": 60.0}
    (proto / "parts.jsonl").write_text(json.dumps(rec) + "\n" + json.dumps(rec)[:25] + "\n" + json.dumps(rec) + "\n")
    assert cli.main(["analyze", str(proto)]) == 0
    err = capsys.readouterr().err
    assert err == (f"mjx-biped: warning: {proto / 'parts.jsonl'}: line(s) 2 unreadable (cut short?), left out of "
                   "REPORT.md's compute parts\n"), err
    (proto / "parts.jsonl").unlink()
    (proto / "parts.jsonl").mkdir()
    assert cli.main(["analyze", str(proto)]) == 0
    assert "parts.jsonl: is a directory, not the file of compute parts" in capsys.readouterr().err
    (proto / "parts.jsonl").rmdir()
    assert cli.main(["analyze", str(proto)]) == 0 and "warning" not in capsys.readouterr().err


def test_a_directory_where_the_parts_record_goes_is_refused_before_compute(no_compute, tmp_path, capsys):
    for cmd in (["reproduce", "--scale", "tiny", "--resume"], ["sweep", "configs/sq.toml", "--grid", "seed=1,2"]):
        out = tmp_path / cmd[0]
        (out / "parts.jsonl").mkdir(parents=True)
        assert cli.main([*cmd, "--out", str(out), "--resume"] if cmd[0] == "sweep" else [*cmd, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"{out / 'parts.jsonl'} is a directory where each call's record is appended" in err, err


def test_a_cut_parts_record_is_left_out_and_said(tmp_path):
    from mjx_biped.outputs import analysis

    rec = {"started": "2026-12-17T00:00:00+00:00", "wall_s": 60.0, "device": "cpu", "jax": "0", "mujoco": "0"}
    (tmp_path / "parts.jsonl").write_text(json.dumps(rec) + "\n" + json.dumps(rec)[:25] + "\n")
    text = "\n".join(analysis._parts_section(tmp_path))
    assert "Total: 1 part(s)" in text and "Unreadable and left out: parts.jsonl line(s) 2" in text


@pytest.mark.parametrize("missing, used", [("egl", "osmesa"), ("osmesa", "egl"), ("egl osmesa", None)])
def test_rendering_tries_the_gl_back_ends_in_order(monkeypatch, missing, used):
    tried = []

    def problem(backend):
        tried.append(backend)
        return f"lib{backend} not found" if backend in missing.split() else None

    monkeypatch.setattr(runtime, "_gl_problem", problem)
    monkeypatch.setattr(runtime, "_gl", {})
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    assert runtime.choose_gl() == used
    note = runtime.gl_note()
    if used:
        assert os.environ["MUJOCO_GL"] == os.environ["PYOPENGL_PLATFORM"] == used
        assert note.startswith(f"rendering with MUJOCO_GL={used}")
        assert ("MUJOCO_GL=egl does not work here (libegl not found)" in note) == (used == "osmesa")
        assert tried == ["egl"] if used == "egl" else ["egl", "osmesa"]
    else:
        assert os.environ["MUJOCO_GL"] == "disable"  # MuJoCo still imports; rendering is refused with the note
        assert "no OpenGL back-end works here" in note and "apt-get install libegl1" in note
    # The user's own choice comes first; where it does not work, the next that does is used, and said.
    monkeypatch.setattr(runtime, "_gl", {})
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    tried.clear()
    runtime.choose_gl()
    assert tried[0] == "osmesa"
    if "osmesa" in missing and used:
        assert "MUJOCO_GL=osmesa does not work here" in runtime.gl_note() and os.environ["MUJOCO_GL"] == "egl"


def test_a_gl_back_end_that_cannot_work_is_found_out():
    assert "invalid value for environment variable MUJOCO_GL" in runtime._gl_problem("no-such-gl")


def test_no_warp_lines_where_warp_is_missing(tmp_path):
    """Without warp-lang (an import of it that fails), MJX prints 'Failed to import warp' at its import:
    held back by runtime.configure, and said only where sim.impl = "warp" asks for it."""
    (tmp_path / "warp.py").write_text("raise ImportError('No module named warp (test)')\n")
    child = """
import mujoco
from mjx_biped import config, runtime
runtime.configure()  # as every command that computes does, before MJX's first import
from mjx_biped.physics import backend
try:
    backend.put_model(mujoco.MjModel.from_xml_string('<mujoco/>'), 'warp')
except config.ConfigError as e:
    print('refused:', e)
"""
    r = subprocess.run([sys.executable, "-c", child], cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}",
                            "MJX_BIPED_CACHE": str(tmp_path / "cache")})
    out = r.stdout.splitlines()
    assert len(out) == 1 and out[0].startswith("refused: sim.impl: 'warp' needs warp-lang"), r.stdout + r.stderr
    assert "could not import here (Failed to import warp: No module named warp (test)" in out[0]


def test_no_warp_lines_from_any_command_where_warp_is_missing(tmp_path):
    """The commands themselves, not runtime.configure alone: a module imported before configure (the store, for
    a type) had imported MJX, whose 'Failed to import warp' lines then led evolve's and sweep's output."""
    (tmp_path / "warp.py").write_text("raise ImportError('No module named warp (test)')\n")
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}", "MJX_BIPED_CACHE": str(tmp_path / "cache")}
    for args in (["evolve", "configs/quick.toml", "--out", str(tmp_path / "e")],
                 ["sweep", "configs/quick.toml", "--grid", "ga.mutation_scale=0.1,0.2", "--out", str(tmp_path / "s")]):
        r = subprocess.run([sys.executable, "-m", "mjx_biped", *args, "--set", "sim.impl=warp"], cwd=ROOT,
                           capture_output=True, text=True, timeout=300, env=env)
        lines = (r.stdout + r.stderr).splitlines()
        assert r.returncode == 2 and not any(ln.startswith("Failed to import") for ln in lines), lines
        assert r.stderr.count("\n") == 1 and "sim.impl: 'warp' needs warp-lang" in r.stderr, r.stderr


def test_a_generation_that_builds_the_gas_programs_is_left_out_of_the_eta(tmp_path, monkeypatch):
    """Generation 1 is the first to ask the GA for children (its programs compile then): it is not a
    measure of the generations to come, so the first ETA waits for generation 2."""
    from mjx_biped.evolution import experiment

    monkeypatch.setattr(experiment.evaluator, "Evaluator", FakeEvaluator)
    logs: list[str] = []
    # A shape no other test asks the GA for, so its programs are built (or loaded) here.
    cfg = config.load("configs/def.toml", {"runs": 1, "ga.population": 9, "ga.generations": 3,
                                           "ga.reevaluate_elites": True, "seed": 11})
    experiment.evolve(cfg, tmp_path / "exp", log=logs.append)
    gens = [line for line in logs if line.startswith("gen ")]
    assert "ETA after the next generation" in gens[1], gens
    assert "XLA:" in logs[logs.index(gens[1]) - 1] and "ETA 0:" in gens[2]


def test_a_mujoco_gl_value_mujoco_refuses_is_one_line_naming_the_variable(tmp_path):
    """MuJoCo checks MUJOCO_GL as it is first imported: a value it does not take was a RuntimeError traceback
    from whichever module imported it. A fresh process, since this one has imported MuJoCo already."""
    env = {**os.environ, "MUJOCO_GL": "bogus", "MJX_BIPED_CACHE": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-m", "mjx_biped", "bench", "--batches", "8", "--steps", "10", "--no-native"],
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("mjx-biped: error: MUJOCO_GL=bogus: MuJoCo does not take it") and \
        r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "cache").exists()  # refused before anything was set up
