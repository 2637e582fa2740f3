"""`mjx-biped score`: genome files in three formats, clear errors before compute, rows equal to a direct evaluation."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from conftest import random_genomes
from mjx_biped import cli, config, runtime
from mjx_biped.physics import model, native
from mjx_biped.outputs import score

LIFETIME = 0.1  # 20 steps


@pytest.fixture
def no_compute(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("compute started before the input was validated")

    monkeypatch.setattr(runtime, "configure", boom)


@pytest.fixture(scope="module")
def genomes():
    g = random_genomes(np.random.default_rng(7), (3,))
    g[1, 18] = -0.02  # a mutation rate <= 0: scored as the GA's floor, like the original
    return g


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_the_three_formats_load_the_same_genomes(tmp_path, genomes):
    txt = tmp_path / "g.txt"
    txt.write_text("# from the harness\n" + "\n".join(" ".join(f"{v:.9g}" for v in r) for r in genomes) + "\n\n")
    np.save(tmp_path / "g.npy", genomes)
    (tmp_path / "g.json").write_text(json.dumps(genomes.tolist()))
    (tmp_path / "one.json").write_text(json.dumps(genomes[0].tolist()))
    for name in ("g.txt", "g.npy", "g.json"):
        np.testing.assert_allclose(score.load_genomes(tmp_path / name, 114), genomes, rtol=1e-7)
    assert score.load_genomes(tmp_path / "one.json", 114).shape == (1, 114)


@pytest.mark.parametrize("name,content,needle", [
    ("short.txt", "0.1 0.2 0.3\n", "line 1: 3 numbers, expected 114"),
    ("word.txt", "0.1 abc\n", "line 1: not a number"),
    ("empty.txt", "# nothing\n\n", "no genomes"),
    ("nan.txt", " ".join(["nan"] + ["0"] * 113) + "\n", "genome 0: non-finite"),
    ("dict.json", '{"a": 1}', "expected a JSON list"),
    ("ragged.json", json.dumps([[0.0] * 114, [0.0] * 5]), "genome 1: 5 numbers"),
    ("text.json", json.dumps([["a"] * 114]), "genome 0: not a list of numbers"),
    ("broken.json", "[[1, 2", "cannot read it"),
])
def test_bad_files_are_refused_naming_the_problem(no_compute, tmp_path, capsys, name, content, needle):
    p = tmp_path / name
    p.write_text(content)
    assert cli.main(["score", str(p), "--body", "sq"]) == 2
    err = capsys.readouterr().err
    assert needle in err and name in err


def test_bad_arguments_are_refused_before_compute(no_compute, tmp_path, capsys, genomes):
    p = tmp_path / "g.npy"
    np.save(p, genomes)
    np.save(tmp_path / "wide.npy", np.zeros((2, 3, 114)))
    for args, needle in [([str(tmp_path / "none.txt")], "file not found"),
                         ([str(tmp_path / "wide.npy")], "1-D or 2-D array"),
                         ([str(p), "--set", "sim.friction_model=stick"], "sim.friction_model: 'stick' is not one of"),
                         ([str(p), "--out", str(tmp_path / "no" / "x.csv")], "directory does not exist")]:
        assert cli.main(["score", *args, "--body", "sq"]) == 2
        assert needle in capsys.readouterr().err
    for args, needle in [(["--leg", "3"], "argument --leg: 3.0 is out of range [1.0, 2.0]"),
                         (["--lifetime", "0"], "argument --lifetime: 0.0 is out of range")]:
        with pytest.raises(SystemExit) as e:  # the flags' ranges: refused by the parser
            cli.main(["score", str(p), *args, "--body", "sq"])
        assert e.value.code == 2 and needle in capsys.readouterr().err


@pytest.mark.parametrize("engine", ["native", "mjx"])
def test_rows_equal_a_direct_evaluation(tmp_path, genomes, engine, capsys):
    p = tmp_path / "g.npy"
    np.save(p, genomes)
    out = tmp_path / "s.csv"
    assert cli.main(["score", str(p), "--body", "sq", "--lifetime", str(LIFETIME), "--engine", engine,
                     "--out", str(out)]) == 0
    assert ("compiling the rollout for 3 worlds" in capsys.readouterr().err) == (engine == "mjx")  # not a silent wait
    rows = _rows(out)
    assert [int(r["index"]) for r in rows] == [0, 1, 2]
    cfg = config.resolve(overrides={"body.morphology": "sq", "sim.lifetime": LIFETIME})
    m, idx = model.build(cfg)
    fixed = genomes.copy()
    fixed[1, 18] = cfg.ga.sigma_floor
    ep, _ = native.evaluate(m, idx, cfg, fixed)
    fit = np.array([float(r["fitness"]) for r in rows])
    # native: the same computation; MJX: float32 against float64, to ~1e-5 m over 20 steps.
    np.testing.assert_allclose(fit, ep.fitness, atol=1e-6 if engine == "native" else 1e-4)
    assert [int(r["steps"]) for r in rows] == ep.steps.tolist()
    assert [int(r["fell"]) for r in rows] == ep.fell.astype(int).tolist()
    np.testing.assert_allclose([float(r["foot_share"]) for r in rows], ep.foot_steps / ep.steps, atol=0.051)


def test_summary_and_csv_to_stdout(genomes, capsys):
    cfg = config.resolve(overrides={"body.morphology": "sq", "sim.lifetime": LIFETIME})
    s = score.Scores(np.array([1.0, 3.0, -np.inf]), np.array([False, True, False]), np.array([False, False, True]),
                     np.array([20, 7, 3]), np.array([0.5, 1.0, 0.0]), 1.0)
    buf = io.StringIO()
    score.write_csv(buf, s)
    assert buf.getvalue().splitlines() == ["index,fitness,fell,steps,foot_share", "0,1,0,20,0.500000",
                                           "1,3,1,7,1.000000", "2,-inf,0,3,0.000000"]
    text = score.summary(s, cfg, "native")
    assert "3 genomes on sq" in text and "median 2.000 m" in text and "fell 1, non-finite 1" in text


MORPH_LIFETIME = 0.5  # 100 steps: long enough for a longer thigh to walk apart from the table's
MORPH = ["--set", "morph.thigh.lo=0.5", "--set", "morph.thigh.hi=1.5"]


def _winner(tmp_path, genome, body_genes=None):
    run = tmp_path / "run_000"
    run.mkdir()
    w = {"fitness": 0.49, "genome": [float(v) for v in genome], "body": [1.0, 0.0]}
    if body_genes:
        w["body_genes"] = body_genes
    (run / "winner.json").write_text(json.dumps(w))
    return run


def test_a_genome_without_its_body_genes_is_refused_naming_the_length(no_compute, tmp_path, capsys, genomes):
    """A [morph] table by --set with the brain's 114 numbers: refused (it was an IndexError), saying what a
    genome holds; a genome with body genes without the table: refused, saying what to pass."""
    p = tmp_path / "g.npy"
    np.save(p, genomes)
    assert cli.main(["score", str(p), "--body", "def", *MORPH]) == 2
    assert ("genome 0: 114 numbers, expected 115 per genome (the brain's 114 genes, then the values of the body "
            "genes thigh)") in capsys.readouterr().err
    np.save(p, np.concatenate([genomes, np.ones((3, 1), np.float32)], 1))
    assert cli.main(["score", str(p), "--body", "def"]) == 2
    assert "115 numbers, expected 114 per genome (the brain's genes; a genome with body genes" in capsys.readouterr().err
    np.save(p, np.concatenate([genomes, np.full((3, 1), 1.7, np.float32)], 1))
    assert cli.main(["score", str(p), "--body", "def", *MORPH]) == 2
    assert "genome 0: body gene thigh = 1.7 is out of range [0.5, 1.5] (morph.thigh)" in capsys.readouterr().err


def test_a_winner_scored_on_another_body_is_said_so(tmp_path, capsys, genomes, monkeypatch):
    """A def winner scored with --body sq is a transfer the user may want, but not silently (it scored as if it
    were sq's own); the note goes to stderr, beside the CSV on stdout."""
    from mjx_biped import config
    from mjx_biped.outputs import score

    run = _winner(tmp_path, genomes[0])
    (run / "config.json").write_text(json.dumps({"config": config.resolve().to_dict(), "run": 0}))
    (run / "winner.json").write_text(json.dumps({**json.loads((run / "winner.json").read_text()), "run": 0,
                                                 "generation": 0}))
    class Scored(Exception):
        pass

    def scored(*a, **k):  # the note comes before any compute
        raise Scored

    monkeypatch.setattr(score, "score", scored)
    for body, said in (("sq", True), ("def", False)):
        with pytest.raises(Scored):
            cli.main(["score", str(run / "winner.json"), "--body", body])
        err = capsys.readouterr().err
        assert (f"note: {run / 'winner.json'} was evolved on the def body; scored on sq, as --body asks (--body "
                "def: its own)" in err) is said, err


def test_a_morph_winner_is_refused_without_its_table(no_compute, tmp_path, capsys, genomes):
    run = _winner(tmp_path, genomes[0], {"thigh": 1.2})
    for args, needle in [([], "a winner with body genes thigh, the config has none: score it on its own body with its "
                               "run's [morph] table (--set morph.NAME.lo=LO --set morph.NAME.hi=HI for thigh"),
                         (["--set", "morph.shank.lo=0.5", "--set", "morph.shank.hi=1.5"],
                          "a winner with body genes thigh, the config has body genes shank")]:
        for where in (run, run / "winner.json"):  # the run directory, or its winner.json
            assert cli.main(["score", str(where), "--body", "def", *args]) == 2
            assert needle in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["native", "mjx"])
def test_a_morph_winner_is_scored_on_its_own_body(tmp_path, genomes, engine, capsys):
    """With its run's [morph] table a winner (or a genome with its body genes' values) walks on its own body:
    the rows are native MuJoCo's on that body compiled alone, not the table body's."""
    from mjx_biped.physics import body_genes

    run = _winner(tmp_path, genomes[0], {"thigh": 1.4})
    out = tmp_path / "s.csv"
    assert cli.main(["score", str(run), "--body", "def", "--lifetime", str(MORPH_LIFETIME), "--engine", engine, *MORPH,
                     "--out", str(out)]) == 0
    assert "own bodies: body genes thigh" in capsys.readouterr().out
    cfg = config.resolve(overrides={"sim.lifetime": MORPH_LIFETIME, "morph.thigh.lo": 0.5, "morph.thigh.hi": 1.5})
    own, _ = native.evaluate(*body_genes.build(cfg, {"thigh": 1.4}), cfg, genomes[:1])
    table, _ = native.evaluate(*model.build(config.resolve(overrides={"sim.lifetime": MORPH_LIFETIME})), cfg, genomes[:1])
    fit = float(_rows(out)[0]["fitness"])
    assert abs(own.fitness[0] - table.fitness[0]) > 1e-3  # the bodies walk apart within the episode
    np.testing.assert_allclose(fit, own.fitness[0], atol=1e-6 if engine == "native" else 1e-4)
