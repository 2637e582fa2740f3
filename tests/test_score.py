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
