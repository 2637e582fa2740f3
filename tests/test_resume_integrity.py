"""A resume never calls a finished experiment complete over missing or damaged results (it rebuilds them from
the final checkpoint, byte for byte, or names what is lost), and every refusal names the file to blame: a
hand-edited config.json, or a checkpoint.npz copied in from another experiment (passed over for an intact
checkpoint.prev.npz where there is one)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import TINY
from mjx_biped import cli, config
from mjx_biped.evolution import checkpoint, evaluator, experiment
from mjx_biped.storage import runs

CFG = {**TINY, "seed": 5}
# Every file a finished experiment's results consist of (the checkpoints aside).
RESULTS = ("summary.json", "config.json", *(f"run_{r:03d}/{f}" for r in range(TINY["runs"])
                                            for f in ("config.json", "curve.csv", "population.npz", "winner.json")))


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished tiny experiment (TINY, seed 5): checkpoints at generation 3 and, before it, 2."""
    out = tmp_path_factory.mktemp("finished") / "exp"
    experiment.evolve(config.resolve(overrides=CFG), out, log=lambda s: None)
    return out


@pytest.fixture(scope="module")
def stopped(tmp_path_factory) -> Path:
    """The same experiment stopped after generation 1: checkpoints at 1 and, before it, 0."""
    out = tmp_path_factory.mktemp("stopped") / "exp"
    experiment.evolve(config.resolve(overrides=CFG), out, log=lambda s: None, stop_after=1)
    return out


@pytest.fixture(scope="module")
def foreign(finished, tmp_path_factory) -> Path:
    """A checkpoint of another experiment (another seed and mutation scale), written by the program's own writer."""
    d = tmp_path_factory.mktemp("other")
    _, state, curves, elapsed = checkpoint.load_checkpoint(finished / runs.CHECKPOINT)
    other = config.resolve(overrides={**CFG, "seed": 6, "ga.mutation_scale": 0.1})
    checkpoint.save_checkpoint(d, other, state, curves, elapsed)
    return d / runs.CHECKPOINT


@pytest.fixture
def no_rollout(monkeypatch):
    """Rebuilding from the checkpoint builds no rollout (nothing to simulate or compile)."""
    def boom(*a, **k):
        raise AssertionError("a rollout was built to rewrite results the checkpoint holds")

    monkeypatch.setattr(evaluator, "Evaluator", boom)


def _copy(src: Path, tmp_path: Path) -> Path:
    d = tmp_path / "exp"
    shutil.copytree(src, d)
    return d


def _same_results(a: Path, b: Path) -> None:
    for name in RESULTS:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def _one_error_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("mjx-biped: error: ") and "Traceback" not in err, err
    return lines[0]


def _nan_gene(p: Path) -> None:
    w = json.loads(p.read_text())
    w["genome"][7] = float("nan")
    p.write_text(json.dumps(w))


def _cut_last_row(p: Path) -> None:
    p.write_text("".join(p.read_text().splitlines(keepends=True)[:-1]))


DAMAGE = {
    "winner-missing": ("run_000/winner.json", Path.unlink, "missing"),
    "winner-nan": ("run_001/winner.json", _nan_gene, "gene 7 of its genome is nan"),
    "population-truncated": ("run_001/population.npz", lambda p: p.write_bytes(p.read_bytes()[:300]),
                             "missing or unreadable"),
    "curve-cut": ("run_000/curve.csv", _cut_last_row, "holds 3 generations, expected 4"),
    "run-config-missing": ("run_001/config.json", Path.unlink, "missing"),
    "summary-damaged": ("summary.json", lambda p: p.write_text(p.read_text()[:40]), "unreadable"),
}


@pytest.mark.parametrize("name, damage, why", DAMAGE.values(), ids=DAMAGE.keys())
def test_missing_or_damaged_results_are_rebuilt_from_the_final_checkpoint(finished, tmp_path, capsys, no_rollout,
                                                                          name, damage, why):
    d = _copy(finished, tmp_path)
    assert runs.missing_results(d) == []
    damage(d / name)
    assert runs.missing_results(d) == [d / name] and why in runs.result_problems(d)[d / name]
    assert cli.main(["resume", str(d)]) == 0
    out = capsys.readouterr().out
    assert "already complete" not in out and "gen " not in out  # rebuilt, not re-evolved
    assert f"finished at generation 3: results written from {d / runs.CHECKPOINT}; rebuilt {name} (" in out
    _same_results(finished, d)
    assert (d / runs.CHECKPOINT).read_bytes() == (finished / runs.CHECKPOINT).read_bytes()
    assert runs.missing_results(d) == []
    assert cli.main(["resume", str(d)]) == 0 and f"{d}: already complete" in capsys.readouterr().out


def test_a_damaged_final_checkpoint_re_evolves_the_last_generation_exactly(finished, tmp_path, capsys):
    d = _copy(finished, tmp_path)
    (d / "run_000/winner.json").unlink()
    ckpt = d / runs.CHECKPOINT
    ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])
    assert cli.main(["resume", str(d)]) == 0
    out = capsys.readouterr().out
    assert "already complete" not in out and f"resuming from {d / runs.CHECKPOINT_PREV} at generation 2" in out
    assert "gen    3/3" in out and (d / runs.CHECKPOINT_DAMAGED).exists()
    _same_results(finished, d)  # on CPU the generation evolved again is the same, bit for bit


@pytest.mark.parametrize("checkpoints", ["deleted", "damaged"])
def test_results_no_checkpoint_can_rebuild_are_named_with_what_to_do(finished, tmp_path, capsys, no_rollout, checkpoints):
    d = _copy(finished, tmp_path)
    (d / "run_000/winner.json").unlink()
    for name in runs.CHECKPOINTS:
        if checkpoints == "deleted":
            (d / name).unlink()
        else:
            (d / name).write_bytes(b"PK\x03\x04" + bytes(64))
    commands = [["resume", str(d)], ["evolve", str(d / runs.CONFIG), "--out", str(d), "--resume"]]
    for args in commands:
        assert cli.main(args) == 2
        captured = capsys.readouterr()
        line = _one_error_line(captured.err)
        assert "already complete" not in captured.out
        assert f"{d}: finished, but results are missing or damaged: run_000/winner.json (missing)" in line
        assert "cannot be rebuilt" in line and f"mjx-biped evolve {d / runs.CONFIG} --out NEW_DIR" in line
        if checkpoints == "damaged":
            assert f"{d / runs.CHECKPOINT}: not a readable mjx_biped checkpoint" in line
    assert not (d / "run_000/winner.json").exists() and not (d / runs.CHECKPOINT_DAMAGED).exists()


@pytest.mark.parametrize("key, value, shown", [("mutation_scale", 0.1, "field ga.mutation_scale (config.json: 0.1, "
                                                "checkpoint.npz: 0.05)"),
                                               ("population", 12, "field ga.population (config.json: 12, "
                                                "checkpoint.npz: 10)")])
def test_a_hand_edited_config_json_is_named_not_the_checkpoint(stopped, tmp_path, capsys, key, value, shown):
    d = _copy(stopped, tmp_path)
    edited = json.loads((d / runs.CONFIG).read_text())
    edited["ga"][key] = value
    (d / runs.CONFIG).write_text(json.dumps(edited, indent=2))
    text = (d / runs.CONFIG).read_text()
    assert cli.main(["resume", str(d)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"{d / runs.CONFIG} differs from the config the checkpoint was written with: {shown}" in line, line
    assert "belongs to another config" not in line and "another experiment" not in line
    assert f"mjx-biped resume {d} --set" in line
    # Nothing moved or rewritten: the checkpoints are this experiment's, config.json is left for its owner to fix.
    for name in runs.CHECKPOINTS:
        assert (d / name).read_bytes() == (stopped / name).read_bytes()
    assert (d / runs.CONFIG).read_text() == text
    assert not (d / runs.CHECKPOINT_DAMAGED).exists() and not (d / runs.CHECKPOINT_FOREIGN).exists()


def test_a_hand_edited_config_json_of_a_finished_experiment_is_not_complete(finished, tmp_path, capsys, no_rollout):
    d = _copy(finished, tmp_path)
    edited = json.loads((d / runs.CONFIG).read_text())
    edited["ga"]["mutation_scale"] = 0.1
    (d / runs.CONFIG).write_text(json.dumps(edited, indent=2))
    assert runs.missing_results(d) == [d / runs.CONFIG]
    assert cli.main(["resume", str(d)]) == 2
    captured = capsys.readouterr()
    assert "already complete" not in captured.out
    line = _one_error_line(captured.err)
    assert f"{d / runs.CONFIG} differs from the config the checkpoint was written with: field ga.mutation_scale" in line


def test_a_foreign_checkpoint_falls_back_to_the_intact_previous_one(stopped, finished, foreign, tmp_path, capsys):
    d = _copy(stopped, tmp_path)
    shutil.copy(foreign, d / runs.CHECKPOINT)
    assert cli.main(["resume", str(d)]) == 0
    out = capsys.readouterr().out
    assert f"resume: {d / runs.CHECKPOINT}: written by another experiment (its config differs from " \
           f"{d / runs.CONFIG}'s: fields ga.mutation_scale (checkpoint.npz: 0.1, config.json: 0.05), seed " \
           f"(checkpoint.npz: 6, config.json: 5)); resuming from {d / runs.CHECKPOINT_PREV} at generation 0" in out
    assert f"resume: {d / runs.CHECKPOINT} moved to {d / runs.CHECKPOINT_FOREIGN}" in out
    assert (d / runs.CHECKPOINT_FOREIGN).read_bytes() == foreign.read_bytes()
    assert not (d / runs.CHECKPOINT_DAMAGED).exists()
    _same_results(finished, d)  # generations 1 to 3 evolved from this experiment's own checkpoint
    assert int(checkpoint.load_checkpoint(d / runs.CHECKPOINT)[1].generation) == 3


@pytest.mark.parametrize("prev", ["missing", "damaged"])
def test_a_foreign_checkpoint_without_a_fallback_is_named(stopped, foreign, tmp_path, capsys, prev):
    d = _copy(stopped, tmp_path)
    shutil.copy(foreign, d / runs.CHECKPOINT)
    if prev == "missing":
        (d / runs.CHECKPOINT_PREV).unlink()
    else:
        (d / runs.CHECKPOINT_PREV).write_bytes(b"PK\x03\x04" + bytes(64))
    assert cli.main(["resume", str(d)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"{d / runs.CHECKPOINT}: written by another experiment" in line
    assert f"{d / runs.CHECKPOINT_PREV}: {'missing' if prev == 'missing' else 'not a readable'}" in line
    assert f"no checkpoint of this experiment is left in {d}" in line and "copy this experiment's own checkpoint" in line
    assert "config.json differs" not in line and "belongs to another config" not in line
    assert (d / runs.CHECKPOINT).read_bytes() == foreign.read_bytes()  # refused: nothing moved
    assert not (d / runs.CHECKPOINT_FOREIGN).exists()


def test_finished_is_true_only_over_intact_results(finished, tmp_path):
    d = _copy(finished, tmp_path)
    assert runs.finished(d, 3) and not runs.finished(d, 4)
    np.savez(d / "run_000/population.npz", genomes=np.zeros((9, 114), np.float32), body=np.ones((9, 2), np.float32),
             fitness=np.zeros(9, np.float32))
    assert runs.result_problems(d) == {d / "run_000/population.npz": "holds 9 individuals, expected ga.population = 10"}
    assert not runs.finished(d, 3)  # a checkpoint is there to rebuild it
    for name in runs.CHECKPOINTS:
        (d / name).unlink()
    with pytest.raises(runs.RunsError, match="run_000/population.npz \\(holds 9 individuals"):
        runs.finished(d, 3)


@pytest.mark.parametrize("content, said", [(b"[1, 2, 3]", "a JSON object of config tables is expected, got list"),
                                           (b'"def"', "got str"), (bytes(range(128, 256)), "not UTF-8 text"),
                                           (b"", "Expecting value"), (None, "is a directory")])
def test_a_config_json_in_any_shape_is_refused_in_one_line(stopped, tmp_path, capsys, content, said):
    d = _copy(stopped, tmp_path)
    (d / runs.CONFIG).unlink()
    if content is None:
        (d / runs.CONFIG).mkdir()
    else:
        (d / runs.CONFIG).write_bytes(content)
    assert cli.main(["resume", str(d)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert str(d / runs.CONFIG) in line and said in line, line
