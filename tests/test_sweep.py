"""Parameter sweeps: grid expansion and validation, one compiled rollout per batch, equivalence with a
condition evolved alone, resumption, and the sweep's CSV, JSON, report and figures."""

from __future__ import annotations

import csv
import json
import shlex

import numpy as np
import pytest

from mjx_biped import cli, runtime
from mjx_biped.config import ConfigError
from mjx_biped.evolution import experiment
from mjx_biped.physics import rollout
from mjx_biped.studies import sweep

# sq body, 2 runs x 10 walkers x 2 generations x 0.2 s: 3 x 3 points = 180 worlds per batched step.
TINY_SQ = ('condition = "sq"\nruns = 2\nseed = 5\ncheckpoint_every = 1\n[body]\nmorphology = "sq"\n'
           '[ga]\npopulation = 10\ngenerations = 2\nreevaluate_elites = true\n'
           '[sim]\nlifetime = 0.2\nchunk_steps = 20\n')
GRID = ["--grid", "ga.mutation_scale=0.025,0.05,0.1", "--grid", "body.leg_multiplier=1:2:3"]


@pytest.fixture(scope="module")
def tiny_sq(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "tiny-sq.toml"
    p.write_text(TINY_SQ)
    return p


def _count_programs(mp) -> set:
    """Patch the rollout builder: every (built program, batch shape) pair evaluated is one XLA program."""
    seen: set = set()
    make = rollout.make_evaluate

    def counting(*a, **k):
        fn = make(*a, **k)

        def evaluate(m, data0, weights):
            seen.add((id(evaluate), tuple(weights.shape)))
            return fn(m, data0, weights)

        return evaluate

    mp.setattr(rollout, "make_evaluate", counting)
    return seen


@pytest.fixture(scope="module")
def swept(tiny_sq, tmp_path_factory):
    """The 3 x 3 sweep of mutation scale x leg multiplier, run once through the command line."""
    out = tmp_path_factory.mktemp("sweep") / "sw"
    with pytest.MonkeyPatch.context() as mp:
        programs = _count_programs(mp)
        rc = cli.main(["sweep", str(tiny_sq), *GRID, "--out", str(out)])
    return out, rc, programs


def test_grid_expansion_names_ranges_and_batches(tiny_sq):
    assert sweep.parse_axis("body.leg_multiplier=1:2:3").values == (1, 1.5, 2.0)
    assert sweep.parse_axis("sim.iterations=2:8:4").values == (2, 4, 6, 8)
    assert sweep.parse_axis("ga.crossover=uniform,single_point").values == ("uniform", "single_point")
    p = sweep.plan(tiny_sq, GRID[1::2])
    assert len(p.points) == 9 and p.batches == (tuple(range(9)),)
    assert p.points[1].name == "mutation_scale=0.025,leg_multiplier=1.5"
    assert dict(p.points[0].values) == {"ga.mutation_scale": 0.025, "body.leg_multiplier": 1.0}  # validated floats
    assert p.points[5].cfg.ga.mutation_scale == 0.05 and p.points[5].cfg.body.leg_multiplier == 2.0
    assert p.points[5].cfg.condition == p.points[5].name and p.points[5].cfg.runs == 2
    assert p.baseline == "mutation_scale=0.05,leg_multiplier=1"  # the file's own values are on the grid
    # A compiled-in field (solver iterations) splits the grid into one batch per value, and the plan says why.
    q = sweep.plan(tiny_sq, ["ga.mutation_scale=0.05,0.1", "sim.iterations=4,6"], {"runs": 3})
    assert q.batches == ((0, 2), (1, 3)) and q.points[0].cfg.runs == 3
    text = "\n".join(sweep.describe(q))
    assert "2 batch(es)" in text and "own program: sim.iterations" in text and "60 worlds per step" in text
    assert q.baseline == "mutation_scale=0.05,iterations=4"  # the defaults the file keeps are on the grid
    assert sweep.plan(tiny_sq, ["sim.friction=3,10", "ga.mutation_scale=0.05,0.1"]).batches == ((0, 1, 2, 3),)
    # A leg gene is per world too: fixed and evolved legs share a batch; another lifetime does not.
    assert sweep.plan(tiny_sq, ["body.leg_gene=false,true"]).batches == ((0, 1),)
    assert sweep.plan(tiny_sq, ["sim.lifetime=0.2,0.4", "ga.population=10,12"]).batches == ((0, 1), (2, 3))
    assert sweep.plan(tiny_sq, ["ga.mutation_scale=0.1,0.2"]).baseline is None  # 0.05 is not



@pytest.mark.fast
def test_a_whole_number_range_and_a_large_batch_are_planned_in_words(tiny_sq):
    """A:B:N on a whole-number field gives whole numbers (it was 'expected int, got 1000.0'), and a batch of many
    points is named in a line of a few points, not one line of every point (169,000 characters at 10,000)."""
    assert sweep.parse_axis("ga.population=1000:100000:50").values[:3] == (1000, 3020, 5041)
    assert sweep.parse_axis("ga.population=1000:100000:50").values[-1] == 100000
    with pytest.raises(ConfigError, match="ga.population is a whole number, and 5 values from 1 to 3 repeat"):
        sweep.parse_axis("ga.population=1:3:5")
    p = sweep.plan(tiny_sq, ["seed=0:99:100"])
    line = sweep.describe(p)[1]
    assert line.endswith(f"... and {100 - sweep.grid.SHOWN_POINTS} more (sweep.json lists every point)"), line
    assert len(line) < 400
    import importlib  # the module, not the function sweep.run

    cost = importlib.import_module("mjx_biped.studies.sweep.run")._cost(p)  # said before the sweep starts
    assert cost.startswith("at most about ") and "besides building 1 program(s), one per batch" in cost, cost


@pytest.mark.parametrize("grid, message", [
    (["ga.mutaton_scale=0.1,0.2"], "ga.mutaton_scale: unknown config key"),
    (["ga.mutation_scale=0.1,-1"], "ga.mutation_scale: -1.0 is out of range"),
    (["body.leg_multiplier=1:3:3"], "body.leg_multiplier: 3.0 is out of range [1.0, 2.0]"),
    (["ga.mutation_scale="], "empty value"),
    (["ga.mutation_scale=0.1,,0.2"], "empty value"),
    (["ga.mutation_scale=0.1", "ga.mutation_scale=0.2"], "given twice"),
    (["sim.iterations=2:8:0"], "a range is A:B:N"),
    (["checkpoint_every=1,2"], "checkpoint_every: changes no result (every point would be the same run); "
                               "sweepable: runs, seed, preload, body.*"),
])
def test_bad_grid_is_refused_before_any_compute(tiny_sq, tmp_path, capsys, monkeypatch, grid, message):
    def no_compute(*a, **k):
        raise AssertionError("evolved despite a bad grid")

    monkeypatch.setattr(experiment, "evolve_group", no_compute)
    args = [x for g in grid for x in ("--grid", g)]
    assert cli.main(["sweep", str(tiny_sq), *args, "--out", str(tmp_path / "sw")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()
    assert cli.main(["sweep", str(tiny_sq), "--out", str(tmp_path / "sw")]) == 2  # no axis at all
    assert "at least one axis" in capsys.readouterr().err


def test_the_3x3_ga_by_leg_sweep_compiles_one_rollout(swept):
    out, rc, programs = swept
    assert rc == 0
    assert len(programs) == 1, programs  # 9 points x 2 runs x 10 walkers in one program, not 9
    assert next(iter(programs))[1][0] == 9 * 2 * 10
    meta = json.loads((out / "sweep.json").read_text())
    assert len(meta["batches"]) == 1 and len(meta["batches"][0]) == 9
    assert all(json.loads((out / pt["dir"] / "summary.json").read_text())["complete"] for pt in meta["points"])


@pytest.mark.slow
def test_a_point_equals_its_condition_evolved_alone(swept, tiny_sq, tmp_path):
    out, _, _ = swept
    p = sweep.plan(tiny_sq, GRID[1::2])
    pt = p.points[7]  # mutation 0.1, legs 1.5: neither the first point nor the file's values
    # As `mjx-biped evolve` runs it: one shared model built at legs 1.5 (the sweep interpolates per world).
    experiment.evolve(pt.cfg, tmp_path / "alone", log=lambda s: None)
    for r in range(pt.cfg.runs):
        a, b = (np.load(d / f"run_{r:03d}" / "population.npz") for d in (out / pt.dir, tmp_path / "alone"))
        assert np.allclose(a["fitness"], b["fitness"], atol=1e-5)
        assert np.allclose(a["genomes"], b["genomes"], atol=1e-6)
        ca, cb = (np.loadtxt(d / f"run_{r:03d}" / "curve.csv", delimiter=",", skiprows=1)
                  for d in (out / pt.dir, tmp_path / "alone"))
        assert np.allclose(ca, cb, atol=1e-5)
    other = np.load(out / p.points[1].dir / "run_000" / "population.npz")["fitness"]
    assert not np.allclose(other, np.load(tmp_path / "alone" / "run_000" / "population.npz")["fitness"])


def test_sweep_csv_json_report_and_figures(swept, capsys):
    out, _, _ = swept
    with open(out / "sweep.csv") as f:
        recs = list(csv.DictReader(f))
    assert list(recs[0]) == ["point", "dir", "ga.mutation_scale", "body.leg_multiplier", "complete", "runs", "generations",
                             "winner_median", "winner_mean", "winner_min", "winner_max", "curve_final", "fall_rate",
                             "leg_multiplier"]
    assert len(recs) == 9 and [float(r["body.leg_multiplier"]) for r in recs[:3]] == [1.0, 1.5, 2.0]
    for r in recs:
        w = [json.loads((out / r["dir"] / f"run_{k:03d}" / "winner.json").read_text())["fitness"] for k in range(2)]
        assert np.isclose(float(r["winner_median"]), np.median(w), rtol=1e-5)
        assert float(r["winner_min"]) <= float(r["winner_mean"]) <= float(r["winner_max"])
        assert r["fall_rate"] == "" and r["leg_multiplier"] == ""  # not evaluated; fixed legs
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["grid"] == [{"key": "ga.mutation_scale", "values": [0.025, 0.05, 0.1]},
                            {"key": "body.leg_multiplier", "values": [1.0, 1.5, 2.0]}]
    assert len(meta["results"]) == 9 and meta["baseline"] == "mutation_scale=0.05,leg_multiplier=1"
    assert len(meta["tests"]) == 8 and all(0 < t["p"] <= 1 and t["n1"] == t["n2"] == 2 for t in meta["tests"])
    for fig in ("sweep_heatmap.png", "sweep_lines.png", "sweep_curves.png"):
        assert (out / fig).stat().st_size > 5000
    report = (out / "REPORT.md").read_text()
    assert "Baseline: `mutation_scale=0.05,leg_multiplier=1`" in report and "sweep_heatmap.png" in report
    assert "1 batch(es)" in report
    # analyze recognises the sweep and takes another baseline; a point not on the grid is refused.
    assert cli.main(["analyze", str(out), "--baseline", "ga.mutation_scale=0.1,body.leg_multiplier=2"]) == 0
    assert "sweep: 9 of 9 points finished" in capsys.readouterr().out
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["baseline"] == "mutation_scale=0.1,leg_multiplier=2"
    assert {t["point"] for t in meta["tests"]} == {r["point"] for r in recs} - {meta["baseline"]}
    assert cli.main(["analyze", str(out), "--baseline", "ga.mutation_scale=0.3"]) == 2
    assert "not a point of the grid" in capsys.readouterr().err
    # Fall rates, where `mjx-biped evaluate` wrote them, enter the CSV (median over the runs evaluated).
    point = out / recs[4]["dir"]
    for r, rate in enumerate((0.2, 0.6)):
        (point / f"run_{r:03d}" / "fall_rate.json").write_text(json.dumps({"fall_rate": rate}))
    try:
        assert cli.main(["analyze", str(out)]) == 0
        with open(out / "sweep.csv") as f:
            falls = [r["fall_rate"] for r in csv.DictReader(f)]
        assert falls[4] == "0.4" and falls[:4] == [""] * 4
    finally:
        for r in range(2):
            (point / f"run_{r:03d}" / "fall_rate.json").unlink()
        sweep.analyze(out, "ga.mutation_scale=0.05,body.leg_multiplier=1")  # as the sweep left it


def test_resume_after_a_stop_gives_the_uninterrupted_result(swept, tiny_sq, tmp_path, capsys):
    out, _, _ = swept
    part = tmp_path / "part"
    # A limit shorter than one generation: generation 0 runs, every point checkpoints, the command stops.
    assert cli.main(["sweep", str(tiny_sq), *GRID, "--out", str(part), "--max-minutes", "0.0001"]) == cli.EXIT_STOPPED
    log = capsys.readouterr().out
    again = ["sweep", str(tiny_sq), *GRID, "--out", str(part), "--max-minutes", "0.0001", "--resume"]
    assert "1 batch(es)" in log and "ETA" in log and f"continue with: mjx-biped {shlex.join(again)}\n" in log
    assert not (part / "sweep.csv").exists()
    assert cli.main(["analyze", str(part)]) == 0  # an unfinished sweep is reported, not crashed on
    assert "sweep: 0 of 9 points finished" in capsys.readouterr().out
    assert (part / "REPORT.md").read_text().count("| unfinished |") == 9
    assert not json.loads((part / "p000" / "summary.json").read_text())["complete"]
    assert cli.main(["sweep", str(tiny_sq), *GRID, "--out", str(part)]) == 2  # not without --resume
    other = ["--grid", "ga.mutation_scale=0.025,0.05", "--grid", "body.leg_multiplier=1:2:3"]
    assert cli.main(["sweep", str(tiny_sq), *other, "--out", str(part), "--resume"]) == 2
    assert "another sweep" in capsys.readouterr().err
    assert cli.main(["sweep", str(part), "--resume"]) == 2  # the directory as the config: pointed to resume
    assert f"is a directory (a config file is needed); continue the sweep in it with mjx-biped resume {part}" \
        in capsys.readouterr().err
    with open(part / "parts.jsonl", "a") as f:  # a record cut short: said on the terminal as the resume starts
        f.write('{"started": "2026-\n')
    assert cli.main(["resume", str(part)]) == 0  # the directory alone: sweep.json holds the command
    log = capsys.readouterr().out
    assert f"resume: {part} is a sweep: continuing it as mjx-biped sweep {tiny_sq} --grid ga.mutation_scale=" in log
    assert f"warning: {part / 'parts.jsonl'}: line(s) 2 unreadable" in log
    assert (part / "sweep.csv").read_text() == (out / "sweep.csv").read_text()
    from mjx_biped.outputs import analysis

    parts = analysis.read_parts(part)[0]
    assert len(parts) == 2 and parts[-1]["generations"]["p008"] == 2  # mutation_scale=0.1,leg_multiplier=2


@pytest.mark.slow
def test_points_of_another_program_get_their_own_batch_and_resume_between_batches(tiny_sq, tmp_path):
    """sim.iterations is compiled into the rollout: two batches, one program each; a stop between them resumes."""
    p = sweep.plan(tiny_sq, ["sim.iterations=4,3", "ga.mutation_scale=0.05,0.1"], {"runs": 1, "ga.generations": 1})
    assert p.batches == ((0, 1), (2, 3))
    logs: list[str] = []
    with pytest.MonkeyPatch.context() as mp:
        programs = _count_programs(mp)
        released = []  # each evolved batch's programs are freed after it (a long sweep ran out of memory maps)
        mp.setattr(runtime, "release_programs", lambda: released.append(len(logs)))
        assert sweep.run(p, tmp_path / "sw", log=logs.append, stop_after_batches=1) is None
        assert len(released) == 1
        done = [(tmp_path / "sw" / pt.dir / "summary.json").is_file() for pt in p.points]
        assert done == [True, True, False, False] and "stopping early" in logs[-1]
        res = sweep.run(p, tmp_path / "sw", resume=True, log=logs.append)
    assert len(released) == 2 and len(programs) == 2 and {s[1][0] for s in programs} == {2 * 10}
    assert any(x.startswith("== batch 2/2: 2 point(s)") and "sweep ETA" in x for x in logs)  # after batch 1
    assert "== batch 1/2: already complete ==" in logs
    assert res["complete"] == 4 and res["baseline"] == "iterations=4,mutation_scale=0.05"
    text = (tmp_path / "sw" / "REPORT.md").read_text()
    assert "2 batch(es)" in text and len(json.loads((tmp_path / "sw" / "sweep.json").read_text())["tests"]) == 3


@pytest.mark.slow
def test_friction_is_a_per_world_field_one_program_and_each_point_its_own_physics(tiny_sq, tmp_path):
    """Points of different sim.friction share one program (geom_friction per world) and each equals
    its condition evolved alone; with another friction the same genomes walk otherwise."""
    p = sweep.plan(tiny_sq, ["sim.friction=10,0.02"], {"runs": 1, "sim.lifetime": 1.0, "ga.generations": 1})
    assert p.batches == ((0, 1),)
    with pytest.MonkeyPatch.context() as mp:
        programs = _count_programs(mp)
        sweep.run(p, tmp_path / "sw", log=lambda s: None)
    assert len(programs) == 1 and next(iter(programs))[1][0] == 2 * 10
    slippery = p.points[1]
    experiment.evolve(slippery.cfg, tmp_path / "alone", log=lambda s: None)
    curve = lambda d: np.loadtxt(d / "run_000" / "curve.csv", delimiter=",", skiprows=1)
    assert np.allclose(curve(tmp_path / "sw" / slippery.dir), curve(tmp_path / "alone"), atol=1e-5)
    gen0 = lambda d: curve(d)[0, 1:5]  # best, mean, median, worst of generation 0: the same genomes
    assert np.abs(gen0(tmp_path / "sw" / p.points[0].dir) - gen0(tmp_path / "alone")).max() > 1e-3


def test_a_grid_is_bounded_and_planned_without_reading_the_config_per_point(tiny_sq, tmp_path, capsys, monkeypatch):
    """A grid of 100,000 points printed nothing for 271 s (every point read and parsed the config file again):
    above sweep.MAX_POINTS it is refused before any point is resolved, and a large one says it is planning."""
    from mjx_biped import config

    resolved = []
    resolve = config.resolve
    monkeypatch.setattr(config, "resolve", lambda *a, **k: resolved.append(1) or resolve(*a, **k))
    args = ["sweep", str(tiny_sq), "--grid", "ga.mutation_scale=0.01:0.5:1000", "--grid", "seed=0:99:100",
            "--out", str(tmp_path / "sw")]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert ("--grid: 1000 (ga.mutation_scale) x 100 (seed) = 100000 points, more than the 10000 one sweep takes"
            in err and err.count("\n") == 1), err
    assert not resolved and not (tmp_path / "sw").exists()
    parsed = []
    loads = config.tomllib.loads
    monkeypatch.setattr(config.tomllib, "loads", lambda text: parsed.append(text) or loads(text))
    logs = []
    p = sweep.plan(tiny_sq, ["ga.mutation_scale=0.01:0.5:50", "seed=0:19:20"], log=logs.append)
    assert len(p.points) == 1000 and p.batches == (tuple(range(1000)),)
    assert len([t for t in parsed if not t.startswith("v = ")]) == 1  # the file, once; not once per point
    assert logs == ["planning the sweep's 1000 points ..."]
    d = p.to_dict()
    assert {pt["batch"] for pt in d["points"]} == {0} and len(d["grid"][0]["values"]) == 50


def test_point_directories_are_short_whatever_the_grid(tiny_sq):
    """Eleven axes name a point in more than the 255 bytes a directory name may have: the directory is the
    point's index, its name and values are in sweep.json (and sweep.csv); the label falls back to it."""
    keys = ["ga.mutation_scale", "ga.elite_fraction", "ga.p_mutation_only", "ga.p_crossover_only", "ga.init_sigma",
            "ga.sigma_floor", "ga.winner_last_fraction", "ga.init_weight_max", "controller.motor_cfm", "sim.slip"]
    grid = [f"{k}=0.0123456789{i}" for i, k in enumerate(keys)] + ["body.leg_multiplier=1.25,1.75"]
    p = sweep.plan(tiny_sq, grid)
    assert all(len(pt.name.encode()) > 255 for pt in p.points)
    assert [pt.dir for pt in p.points] == ["p000", "p001"]
    assert [pt.cfg.condition for pt in p.points] == ["p000", "p001"]  # the name is too long for a label
    assert [(pt["name"], pt["dir"]) for pt in p.to_dict()["points"]] == [(pt.name, pt.dir) for pt in p.points]
    assert sweep.plan(tiny_sq, GRID[1::2]).points[4].cfg.condition == "mutation_scale=0.05,leg_multiplier=1.5"


def test_a_sweep_of_the_old_directory_scheme_resumes_and_analyses(swept, tiny_sq, tmp_path, capsys):
    """Sweeps made before the index scheme named each point's directory by the point's name: they analyse
    and resume as they are."""
    import shutil

    out, _, _ = swept
    old = tmp_path / "old"
    shutil.copytree(out, old)
    meta = json.loads((old / "sweep.json").read_text())
    for pt in meta["points"]:
        (old / pt.pop("dir")).rename(old / pt["name"])
    meta.pop("results"), meta.pop("tests")
    (old / "sweep.json").write_text(json.dumps(meta))
    assert cli.main(["analyze", str(old)]) == 0
    assert "sweep: 9 of 9 points finished" in capsys.readouterr().out
    with open(old / "sweep.csv") as f, open(out / "sweep.csv") as g:
        a, b = list(csv.DictReader(f)), list(csv.DictReader(g))
    assert [r["dir"] for r in a] == [r["point"] for r in a]
    assert [r["winner_median"] for r in a] == [r["winner_median"] for r in b]
    assert cli.main(["sweep", str(tiny_sq), *GRID, "--out", str(old), "--resume"]) == 0  # complete: nothing to evolve
    assert capsys.readouterr().out.count("already complete") == 1
    assert sweep.point_dirs(json.loads((old / "sweep.json").read_text())) == [pt["name"] for pt in meta["points"]]


def test_a_damaged_sweep_json_is_refused_naming_it(swept, tiny_sq, tmp_path, capsys):
    """A truncated (or foreign) sweep.json: not taken for a protocol directory (a report of seven missing
    conditions over the sweep's own), and no traceback on --resume."""
    import shutil

    out, _, _ = swept
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    report = (bad / "REPORT.md").read_text()
    text = (bad / "sweep.json").read_text()
    for damaged, needle in ((text[:len(text) // 2], "sweep.json: missing or unreadable"),
                            (json.dumps({**json.loads(text), "points": []}), "its points do not match its grid"),
                            (json.dumps({"format": "other/1"}), "format 'other/1'")):
        (bad / "sweep.json").write_text(damaged)
        for args in (["analyze", str(bad)], ["sweep", str(tiny_sq), *GRID, "--out", str(bad), "--resume"]):
            assert cli.main(args) == 2
            err = capsys.readouterr().err
            assert f"{bad / 'sweep.json'}: " in err and needle in err and "Traceback" not in err
        assert (bad / "REPORT.md").read_text() == report
