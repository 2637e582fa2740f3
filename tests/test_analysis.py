"""Statistics, the reproduce protocol (stop and resume), the report, and gait rendering."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mjx_biped.outputs import analysis
from mjx_biped import cli, config, genotype, runtime
from mjx_biped.physics import model
from mjx_biped.studies import protocol
from mjx_biped.storage import runs


@pytest.mark.fast
@pytest.mark.parametrize("u,p", [(0, 7.254e-12), (10, 1.008e-09), (36, 6.835e-07), (14, 3.685e-09), (48, 5.68e-06)])
def test_exact_mann_whitney_matches_the_papers_p_values(u, p):
    y = np.arange(20.0)
    x = y + 20.0
    # Move the lowest x values down among the y values until exactly u (y > x) pairs exist.
    remaining, i = u, 0
    while remaining > 0:
        k = min(remaining, 19)
        x[i] = 19 - k + 0.5  # below exactly k of the y values
        remaining -= k
        i += 1
    r = analysis.mann_whitney(x, y)
    assert r["U"] == u and np.isclose(r["p"], p, rtol=1e-3)
    assert np.isclose(r["A12"], 1 - u / 400)


def test_local_weights_pick_each_controllers_own_inputs():
    g = np.zeros((1, 114))
    w = g.reshape(1, 6, 19)
    w[0, 3, 8], w[0, 3, 9], w[0, 3, 0] = 0.5, -0.25, 9.0  # swing knee reads inputs 8, 9 only
    lw = analysis.local_weights(g, genotype.Layout())
    assert lw.shape == (1, 6, 2) and tuple(lw[0, 3]) == (0.5, -0.25) and lw[0, 0, 0] == 0.0


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    """The tiny-scale protocol, stopped after two groups and resumed to the end."""
    out = tmp_path_factory.mktemp("rep") / "exp"
    log = []
    released = []  # each group's programs are freed after it (runtime.release_programs)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runtime, "release_programs", lambda: released.append(1))
        assert protocol.reproduce(out, "tiny", log=log.append, stop_after_groups=2) is None
    assert len(released) == 2
    done_first = {n: (out / n / "summary.json").stat().st_mtime_ns for n in ("def", "sq", "sq-r")}
    assert not (out / "bt" / "summary.json").exists()
    assert cli.main(["reproduce", "--scale", "tiny", "--out", str(out)]) == 2  # not empty: needs --resume
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):  # the directory alone: `resume` reads the scale from parts.jsonl
        assert cli.main(["resume", str(out)]) == 0
    log += printed.getvalue().splitlines()
    return out, analysis.analyze(out), done_first, log


@pytest.mark.slow
def test_reproduce_resumes_and_finishes_every_condition(reproduction, capsys):
    out, result, done_first, log = reproduction
    assert result["missing"] == [] and set(result["conditions"]) == set(analysis.CONDITIONS)
    for n, t in done_first.items():  # finished groups are not run again
        assert (out / n / "summary.json").stat().st_mtime_ns == t
    assert any("already complete" in line for line in log)
    assert f"resume: {out} is a protocol: continuing it as mjx-biped reproduce --scale tiny --out {out} --resume" in log
    # At another scale the finished conditions are not 'already complete' (the part was recorded as that scale).
    parts_before = (out / "parts.jsonl").read_text()
    assert cli.main(["reproduce", "--scale", "smoke", "--out", str(out), "--resume"]) == 2
    assert (f"--scale smoke: {out / 'def'} was evolved with runs 2, not 20, ga.generations 1, not 3: continue the "
            f"protocol at its own scale (mjx-biped resume {out} reads it from parts.jsonl)") in capsys.readouterr().err
    assert (out / "parts.jsonl").read_text() == parts_before
    # Each call left a record of itself: the stopped one saw def, sq, sq-r at their last generation only.
    parts = [json.loads(line) for line in (out / "parts.jsonl").read_text().splitlines()]
    assert len(parts) == 2
    assert parts[0]["generations"] == {"def": 1, "sq": 1, "sq-r": 1} and parts[0]["scale"] == "tiny"
    assert set(parts[1]["generations"]) == set(analysis.CONDITIONS) and parts[1]["wall_s"] > 0
    assert "jax" in parts[0] and "device" in parts[0]
    report = (out / "REPORT.md").read_text()
    assert "## Compute parts" in report and "Total: 2 part(s)" in report
    # Preloaded runs start from the sq / bt winners of this protocol.
    for p, src in (("sq-p", "sq"), ("bt-p", "bt")):
        cfg = json.loads((out / p / "config.json").read_text())
        assert cfg["preload"] == str(out / src)


@pytest.mark.slow
def test_report_stats_and_figures(reproduction):
    out, result, _, _ = reproduction
    report = (out / "REPORT.md").read_text()
    assert "Mann-Whitney" in report and "Fig. 12" in report and "missing" not in report.split("## Mann")[0]
    stats = json.loads((out / "stats.json").read_text())
    assert len(stats) == 14
    for rec in stats:
        assert {"comparison", "U", "p", "A12", "paper_U", "paper_p"} <= set(rec)
        assert rec["U"] is not None and 0 <= rec["p"] <= 1
    for f in ("fig5_box.png", "fig6_curves.png", "fig7_box.png", "fig8_curves.png"):
        assert (out / f).stat().st_size > 5000


@pytest.mark.slow
def test_missing_conditions_are_reported_not_crashed_on(reproduction, tmp_path):
    out, _, _, _ = reproduction
    part = tmp_path / "part"
    for n in ("def", "sq"):
        shutil.copytree(out / n, part / n)
    res = analysis.analyze(part)
    assert res["missing"] == ["bt", "sq-p", "sq-r", "bt-p", "bt-r"]
    stats = json.loads((part / "stats.json").read_text())
    assert stats[0]["U"] is not None and stats[1]["U"] is None and stats[1]["missing"] == ["bt"]
    assert "Missing conditions" in (part / "REPORT.md").read_text()
    # A condition stopped mid-way (checkpointed summary, not complete) shows how far it got.
    shutil.copytree(out / "bt", part / "bt")
    summary = json.loads((part / "bt" / "summary.json").read_text())
    summary["complete"] = False
    (part / "bt" / "summary.json").write_text(json.dumps(summary))
    analysis.analyze(part)
    report = (part / "REPORT.md").read_text()
    assert "| bt | in progress | 1 of 1 |" in report
    assert "Missing conditions (not finished): in progress bt (1 of 1); not found sq-p, sq-r, bt-p, bt-r." in report
    best = max(np.loadtxt(d / "curve.csv", delimiter=",", skiprows=1, usecols=1).max()
               for d in sorted((part / "bt").glob("run_*")))
    row = next(ln for ln in report.split("## In progress: best so far")[1].splitlines() if ln.startswith("| bt |"))
    assert float(row.split("|")[5]) == pytest.approx(best, abs=5e-3)  # the best run's best so far
    tests = report.split("## Mann-Whitney")[1].split("## The paper's other numbers")[0]
    assert "| sq > def |" in tests and "not yet testable (bt not finished)" in tests
    sq_def = next(r for r in json.loads((part / "stats.json").read_text()) if r["comparison"] == "sq > def")
    assert sq_def["verdict"] == ("reproduced" if sq_def["p"] < 0.05 else f"not reproduced (p {sq_def['p']:.3g} >= 0.05)")
    assert cli.main(["analyze", str(tmp_path / "nothing")]) == 2


def _gl_available() -> bool:
    try:
        import mujoco

        r = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 32, 32)
        r.close()
        return True
    except Exception:  # no GL backend can be created on this machine
        return False


@pytest.mark.slow
def test_render_filmstrip_of_expected_size(reproduction, tmp_path, capsys):
    if not _gl_available():
        pytest.skip("no headless GL backend (install libosmesa6)")
    out, _, _, _ = reproduction
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cli.main(["render", str(out / "def" / "run_000"), "--seconds", "0.5", "--frames", "4",
                         "--out", str(tmp_path)]) == 0
    assert not [w for w in caught if "os.fork()" in str(w.message)]  # ffmpeg's fork+exec is known safe
    import imageio.v3 as iio

    img = iio.imread(tmp_path / "filmstrip.png")
    assert img.shape == (352, 4 * 480, 3) and img.std() > 5
    assert (tmp_path / "gait.mp4").stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "replayed fitness" in printed and ("expected" in printed or "agrees" in printed)
    assert cli.main(["render", str(tmp_path)]) == 2


@pytest.mark.slow
def test_render_without_opengl_names_what_to_install(reproduction, tmp_path, capsys, monkeypatch):
    import mujoco

    def no_gl(*a, **k):
        raise mujoco.FatalError("gladLoadGL error")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    out, _, _, _ = reproduction
    assert cli.main(["render", str(out / "def" / "run_000"), "--seconds", "0.2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "libosmesa6" in err and "MUJOCO_GL=egl" in err and "Traceback" not in err


@pytest.mark.slow
def test_fall_rate_counts_forced_falls(reproduction, tmp_path, capsys):
    from mjx_biped.outputs import robustness

    out, _, _, _ = reproduction
    run = out / "def" / "run_000"
    assert cli.main(["evaluate", str(run), "--trials", "6", "--noise", "0.1", "--out", str(tmp_path / "a.json")]) == 0
    res = json.loads((tmp_path / "a.json").read_text())
    assert res["trials"] == 6 and res["fell"] == sum(res["fell_per_trial"]) and 0 <= res["fall_rate"] <= 1
    assert len(res["fitness_per_trial"]) == 6 and res["fitness_per_trial"][0] == res["fitness_unperturbed"]
    assert np.isclose(np.mean(res["fitness_per_trial"]), res["fitness_mean"])
    assert res["impl"] == "jax"
    # A run made on another implementation (a GPU's MJX-Warp) is evaluated on the one named: the same trials.
    moved = tmp_path / "warp_run"
    shutil.copytree(run, moved)
    rec = json.loads((moved / "config.json").read_text())
    rec["config"]["sim"]["impl"] = "warp"
    (moved / "config.json").write_text(json.dumps(rec))
    assert cli.main(["evaluate", str(moved), "--trials", "6", "--noise", "0.1", "--impl", "jax",
                     "--out", str(tmp_path / "w.json")]) == 0
    assert json.loads((tmp_path / "w.json").read_text())["fitness_per_trial"] == res["fitness_per_trial"]
    printed = capsys.readouterr().out
    assert "fall rate" in printed and "compiling the rollout for 6 worlds" in printed  # not a silent wait
    # A start the physics cannot take (NaN angles): every trial non-finite, counted as such, not as walking.
    logs = []
    blown = robustness.fall_rate(run, 6, 0.1, start_offset=np.full(model.build(runs.read_run(run)[0])[0].nq, np.nan),
                                 out=tmp_path / "c.json", log=logs.append)
    assert blown["nonfinite"] == 6 and blown["fell"] == 0 and blown["fall_rate"] is None
    assert "no fall rate (6 of 6 trials non-finite, not counted)" in logs[-1]
    assert "mean fitness none (no finite trial)" in logs[-1]
    assert f"mean fitness {res['fitness_mean']:.3f} m;" in printed  # as the other lines print a fitness
    json.loads((tmp_path / "c.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    # Sunk 0.5 m into the floor, every trial's thighs touch it on the first step: all fall.
    sink = np.zeros(model.build(runs.read_run(run)[0])[0].nq)
    sink[2] = -0.5
    forced = robustness.fall_rate(run, 6, 0.1, start_offset=sink, out=tmp_path / "b.json", log=lambda s: None)
    assert forced["fell"] == 6 and forced["fall_rate"] == 1.0 and set(forced["steps_per_trial"]) == {1}
    with pytest.raises(SystemExit) as e:  # refused by the parser, naming the flag (test_cli has every flag)
        cli.main(["evaluate", str(run), "--trials", "0"])
    assert e.value.code == 2 and "argument --trials" in capsys.readouterr().err


def test_progress_of_an_unfinished_experiment(tmp_path):
    from mjx_biped.storage import runs

    (tmp_path / "summary.json").write_text(json.dumps(
        {"complete": False, "generations_target": 500, "runs": [{"run": 0, "generations": 7}, {"run": 1, "generations": 6}]}))
    assert runs.progress(tmp_path) == (7, 500)
    with pytest.raises(runs.RunsError, match="not finished \\(generation 7 of 500\\)"):
        runs.read_winners(tmp_path)
    with pytest.raises(runs.RunsError, match="no summary.json"):
        runs.progress(tmp_path / "absent")
    (tmp_path / "summary.json").write_text(json.dumps({"complete": False}))
    with pytest.raises(runs.RunsError, match="lacks"):
        runs.progress(tmp_path)


def _fake_experiment(d, fits, gens=3, complete=True, condition="def", leg_gene=False):
    """An experiment directory with the files mjx_biped.storage.runs reads (no simulation)."""
    from mjx_biped import config

    cfg = config.from_dict({"condition": condition, "runs": len(fits), "body": {"leg_gene": leg_gene},
                            "ga": {"generations": gens}})
    d.mkdir(parents=True)
    (d / runs.CONFIG).write_text(json.dumps(cfg.to_dict()))
    rows = []
    for r, f in enumerate(fits):
        rd = runs.run_dir(d, r)
        rd.mkdir()
        (rd / runs.CURVE).write_text(",".join(runs.CURVE_COLUMNS) + "\n" + "".join(
            f"{g},{f * (g + 1) / (gens + 1):.4f},0,0,0,0,0,1\n" for g in range(gens + 1)))
        body = [1.0, 0.05]  # the leg genotype: multiplier, its mutation rate
        body[genotype.LEG_MULTIPLIER] = 1.0 + r / 10
        if complete:
            (rd / runs.WINNER).write_text(json.dumps({"run": r, "fitness": f, "generation": gens - r % 2,
                                                      "genome": [0.01 * (r + 1)] * 114, "body": body}))
        rows.append({"run": r, "winner_fitness": f if complete else None, "generations": gens})
    (d / runs.SUMMARY).write_text(json.dumps({"condition": condition, "morphology": "def", "complete": complete,
                                              "generations_target": gens, "population": 8, "lifetime": 1.0,
                                              "runs": rows}))
    return d


def test_analyze_one_experiment_directory(tmp_path, capsys):
    exp = _fake_experiment(tmp_path / "quick", [1.5, 2.25, 0.75], leg_gene=True)
    assert cli.main(["analyze", str(exp)]) == 0
    out = capsys.readouterr().out
    assert "experiment def: complete, generation 3 of 3, 3 run(s), winner median 1.500" in out and "REPORT.md" in out
    report = (exp / "REPORT.md").read_text()
    assert "| run | fitness | generation | leg multiplier |" in report
    assert "| 1 | 2.250 | 2 | 1.100 |" in report and "median 1.500, min 0.750, max 2.250" in report
    assert "Status: complete, generation 3 of 3" in report and "![curves.png](curves.png)" in report
    assert (exp / "curves.png").stat().st_size > 5000
    stats = json.loads((exp / "stats.json").read_text())
    assert stats["winner_max"] == 2.25 and len(stats["winners"]) == 3
    # In progress: no winners yet, the curves so far; still exit 0.
    part = _fake_experiment(tmp_path / "part", [1.0, 2.0], complete=False)
    assert cli.main(["analyze", str(part)]) == 0
    assert "Status: in progress" in (part / "REPORT.md").read_text()
    # A directory holding nothing analyzable is an error, not an empty report.
    (tmp_path / "empty").mkdir()
    assert cli.main(["analyze", str(tmp_path / "empty")]) == 2
    assert "no experiment" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["truncated summary", "missing curve", "unparsable curve", "unreadable winner"])
@pytest.mark.parametrize("where", ["protocol", "experiment"])
def test_unreadable_files_are_errors_not_missing(tmp_path, capsys, damage, where):
    top = tmp_path / "exp"
    if where == "protocol":
        _fake_experiment(top / "def", [1.0, 2.0])
        exp = _fake_experiment(top / "sq", [3.0, 4.0], condition="sq")
    else:
        exp = top = _fake_experiment(top, [1.0, 2.0])
    f = {"truncated summary": exp / "summary.json", "missing curve": exp / "run_001" / "curve.csv",
         "unparsable curve": exp / "run_001" / "curve.csv", "unreadable winner": exp / "run_001" / "winner.json"}[damage]
    if damage == "missing curve":
        f.unlink()
    elif damage == "unparsable curve":
        f.write_text("generation,best\n0,not-a-number\n")
    else:
        f.write_text(f.read_text()[:20])
    assert cli.main(["analyze", str(top)]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "missing:" not in err and "Traceback" not in err
    if damage != "truncated summary":
        with pytest.raises(runs.RunsError, match="run_001"):
            runs.read_curves(exp) if "curve" in damage else runs.read_winners(exp)


def _table_rows(text):
    """(header cell count, [row cell counts]) of every Markdown table in ``text``."""
    tables, cur = [], None
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cells = line.strip().strip("|").split("|")
            if cur is None:
                cur = (len(cells), [])
                tables.append(cur)
            elif not set(line) <= set("|-: "):
                cur[1].append(len(cells))
        else:
            cur = None
    return tables


def test_report_tables_have_the_headers_cell_count(tmp_path):
    exp = tmp_path / "exp"
    _fake_experiment(exp / "def", [1.0, 2.0, 3.0])
    _fake_experiment(exp / "sq", [3.0, 4.0, 5.0], condition="sq")
    _fake_experiment(exp / "rough-terrain", [2.0, 2.5, 4.0], condition="rough-terrain")
    analysis.analyze(exp)
    tables = _table_rows((exp / "REPORT.md").read_text())
    assert len(tables) >= 4 and all(rows for _, rows in tables)
    for header, rows in tables:
        assert rows == [header] * len(rows)
    one = _fake_experiment(tmp_path / "one", [1.0, 2.0], leg_gene=True)
    analysis.analyze(one)
    for header, rows in _table_rows((one / "REPORT.md").read_text()):
        assert rows == [header] * len(rows)


def test_reevaluated_winners_are_reported_and_compared_beside_the_stored_ones(tmp_path):
    """Where every run's winner has ``evaluate`` trials (run_*/fall_rate.json), the report gives the median of each
    winner's trials beside its stored distance and makes the distance comparisons on them too (the stored one is
    the lucky draw the GA kept); a condition with some runs evaluated, or evaluated unlike the others, has none."""
    exp = tmp_path / "exp"
    _fake_experiment(exp / "def", [10.0, 11.0, 12.0, 13.0])
    _fake_experiment(exp / "sq", [20.0, 21.0, 22.0, 23.0], condition="sq")

    def evaluated(cond, trials, noise=1e-6):
        for r, t in enumerate(trials):
            (runs.run_dir(exp / cond, r) / runs.FALL_RATE).write_text(json.dumps(
                {"trials": len(t), "noise_rad": noise, "lifetime": 1.0, "impl": "warp", "fall_rate": 0.0,
                 "fitness_per_trial": t}))

    # sq's winners re-run far shorter than stored (one trial non-finite: the least), def's as stored
    evaluated("def", [[10.0, 9.0, 11.0], [11.0, 10.5, 12.0], [12.0, 12.0, 12.0], [13.0, 14.0, 12.5]])
    evaluated("sq", [[2.0, 1.0, None], [3.0, 2.0, 2.5], [1.0, 1.5, 2.0], [4.0, 3.0, 5.0]])
    analysis.analyze(exp)
    text = (exp / "REPORT.md").read_text()
    row = lambda name: next(line for line in text.splitlines() if line.startswith(f"| {name} |"))
    assert "| 2.000 (1.000-4.000; 3 starts, joint noise 1e-06 rad, 1 s, warp) |" in row("sq")
    assert "| 11.500 (10.000-13.000;" in row("def")
    stats = {r["comparison"]: r for r in json.loads((exp / "stats.json").read_text())}
    sq = stats["sq > def"]
    assert sq["verdict"] == "reproduced" and sq["U"] == 0  # on the stored distances
    assert sq["reevaluated"]["U"] == 0 and sq["reevaluated"]["A12"] == 0.0  # the other way round, re-evaluated
    assert sq["reevaluated"]["verdict"].startswith("not reproduced")
    assert f"{sq['reevaluated']['p']:.4g}, not reproduced" in row("sq > def")
    for tables in _table_rows(text):
        assert tables[1] == [tables[0]] * len(tables[1])
    # one run without trials, or one evaluated at another noise: no re-evaluated figures for that condition
    (runs.run_dir(exp / "sq", 3) / runs.FALL_RATE).unlink()
    analysis.analyze(exp)
    assert "reevaluated" not in {r["comparison"]: r for r in json.loads((exp / "stats.json").read_text())}["sq > def"]
    evaluated("sq", [[2.0, 1.0, 1.0]] * 4, noise=0.05)
    evaluated("sq", [[2.0, 1.0, 1.0]] * 3)
    analysis.analyze(exp)
    assert "reevaluated" not in {r["comparison"]: r for r in json.loads((exp / "stats.json").read_text())}["sq > def"]
    assert row("def").count("–") == 0


def test_figure_titles_fit_their_figures(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    saved, real = [], Figure.savefig

    def check(fig, path, *a, **k):
        fig.canvas.draw()
        box = fig.bbox
        for ax in fig.axes:
            t = ax.title.get_window_extent()
            saved.append(path)
            assert box.x0 <= t.x0 and t.x1 <= box.x1 and t.y1 <= box.y1, (path, ax.get_title())
        return real(fig, path, *a, **k)

    monkeypatch.setattr(Figure, "savefig", check)
    exp = tmp_path / "exp"
    _fake_experiment(exp / "def", [1.0, 2.0])
    _fake_experiment(exp / "lateral-rough", [2.0, 3.0], condition="lateral-rough")
    res = analysis.analyze(exp)
    assert "beyond_box.png" in res["figures"] and len(saved) == len(res["figures"])  # one axes per figure, each checked


@pytest.mark.slow
def test_a_lane_evolves_its_conditions_as_the_whole_protocol_does(reproduction, tmp_path):
    """A lane (reproduce --only) in a fresh directory: its preloaded condition waits for a source no lane
    of the call evolves, then the lane holding the source gives bit-identical runs (CPU) to the protocol's."""
    out, _, _, _ = reproduction
    exp, log = tmp_path / "lanes", []
    assert protocol.reproduce(exp, "tiny", log=log.append, only=("bt-p",)) is None
    assert any("bt-p waits for bt to finish (it starts from bt's winners): evolve bt in a lane of its own beside "
               "this one, or in this one (--only bt,bt-p)" in line for line in log) and not (exp / "bt-p").exists()
    assert protocol.reproduce(exp, "tiny", resume=True, log=log.append, only=("bt", "bt-r", "bt-p")) == {
        "lane": ["bt", "bt-r", "bt-p"]}
    for n in ("bt", "bt-r", "bt-p"):
        for r in ("run_000", "run_001"):
            a, b = np.load(out / n / r / "population.npz"), np.load(exp / n / r / "population.npz")
            assert set(a.files) == set(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files), (n, r)
    assert not (exp / "def").exists() and not (exp / "REPORT.md").exists()  # the analysis needs every condition
    parts = [json.loads(line) for line in (exp / "parts.jsonl").read_text().splitlines()]
    assert [p["lane"] for p in parts] == [["bt-p"], ["bt", "bt-r", "bt-p"]]
    assert parts[1]["generations"] == {"bt": 1, "bt-r": 1, "bt-p": 1}


@pytest.mark.parametrize("only,msg", [((), "empty"), (("def", "xx"), "'xx' is not a condition"),
                                      (("sq", "sq"), "named twice")])
def test_a_bad_lane_is_refused_naming_the_flag(only, msg):
    with pytest.raises(cli.ConfigError, match=f"--only: .*{msg}"):
        protocol.check_only(only)


def test_wall_time_counts_lanes_side_by_side_once():
    parts = [{"started": "2026-12-22T04:00:00+00:00", "wall_s": 600.0, "lane": ["def"]},
             {"started": "2026-12-22T04:05:00+00:00", "wall_s": 600.0, "lane": ["sq"]},  # overlaps by 5 min
             {"started": "2026-12-22T05:00:00+00:00", "wall_s": 360.0}]
    assert analysis._wall_hours(parts) == pytest.approx((900 + 360) / 3600)


def test_the_protocols_physics_is_frozen_at_its_first_condition(tmp_path, monkeypatch):
    """A later version of the tool with other defaults continues a protocol with the physics it began with:
    the conditions still to start take def's stored settings, and reproduce --resume names the differences."""
    from mjx_biped import config

    exp = tmp_path / "paper"
    (exp / "def").mkdir(parents=True)
    first = protocol.condition_config("def", exp, "tiny")
    (exp / "def" / "config.json").write_text(json.dumps(first.to_dict()))
    monkeypatch.setitem(config.PRESETS["paper"], "sim.ode_erp", 0.5)  # today's default differs
    assert config.load(protocol.CONFIG_DIR / "sq.toml").sim.ode_erp == 0.5 != first.sim.ode_erp
    assert protocol.condition_config("sq", exp, "tiny").sim.ode_erp == first.sim.ode_erp
    assert protocol.condition_config("sq", exp, "tiny", overrides={"sim.ode_erp": 0.3}).sim.ode_erp == 0.3
    assert protocol.condition_config("sq-r", exp, "tiny").body.leg_gene  # a condition's own file still counts
    changes = protocol.physics_changes(exp, "tiny")
    assert [c.split(":")[0] for c in changes] == [n for n in protocol.CONDITIONS_IN_ORDER if n != "def"]
    assert all("sim.ode_erp (0.8 as the protocol started; today's default 0.5)" in c for c in changes)
    log = []
    (exp / "parts.jsonl").write_text("{cut short\n")  # a damaged record: said as the resume starts
    protocol.reproduce(exp, "tiny", resume=True, log=log.append, only=("sq-p",))  # waits for sq: no compute
    assert any(line.startswith("frozen physics: sq: sim.ode_erp") for line in log)
    assert f"warning: {exp / 'parts.jsonl'}: line(s) 1 unreadable (cut short?), left out of REPORT.md's compute parts" in log


@pytest.mark.fast
def test_the_protocol_in_progress_resumes_with_todays_code():
    """results/paper's stored checkpoints (saved by earlier versions, some before today's settings existed) are
    this version's configs for its conditions, as `reproduce --resume --set sim.impl=warp` builds them: a new
    setting whose default differs from what saved configs are filled with (config.LEGACY) would refuse them."""
    from mjx_biped.evolution import checkpoint

    exp = Path(__file__).resolve().parents[1] / "results" / "paper"
    stored = [n for n in protocol.CONDITIONS_IN_ORDER if (exp / n / "checkpoint.npz").is_file()]
    assert "def" in stored
    for n in stored:
        cfg = protocol.condition_config(n, exp, "paper", overrides={"sim.impl": "warp"})
        saved, state, _, _ = checkpoint.load_checkpoint(exp / n / "checkpoint.npz", cfg)
        assert int(state.generation) >= 0 and saved.condition == n
    # a part may take another Warp step (config.SPEED_ONLY), not another implementation; the checkpoint keeps its own
    last = exp / stored[-1] / "checkpoint.npz"
    own = checkpoint.load_checkpoint(last)[0].sim.warp_step
    for step in sorted({"separate", "merged", "split"} - {own}):
        other = protocol.condition_config(stored[-1], exp, "paper", overrides={"sim.impl": "warp", "sim.warp_step": step})
        assert other.sim.warp_step == step
        assert checkpoint.load_checkpoint(last, other)[0].sim.warp_step == own
    fixed = protocol.condition_config(stored[-1], exp, "paper", overrides={"sim.impl": "warp", "sim.warp_solver_loop": "fixed"})
    assert checkpoint.load_checkpoint(last, fixed)[0].sim.warp_solver_loop == "conditional"  # the stored parts' loop
    xla = protocol.condition_config(stored[-1], exp, "paper", overrides={
        "sim.impl": "warp", "sim.warp_solver_loop": "fixed", "sim.warp_graph": "xla"})
    assert checkpoint.load_checkpoint(last, xla)[0].sim.warp_graph == "warp"  # the stored parts' capture (LEGACY)
    with pytest.raises(checkpoint.CheckpointError, match=r"differs in sim.impl \('warp' -> 'jax'\)"):
        checkpoint.load_checkpoint(exp / stored[-1] / "checkpoint.npz",
                                   protocol.condition_config(stored[-1], exp, "paper", overrides={"sim.impl": "jax"}))


def test_a_preloaded_conditions_source_is_named_by_its_directory_wherever_it_lies():
    """config.differences compares preload by its last component: a protocol part started on the GPU machine (its
    source /tmp/mjx_biped_gpu/paper/sq) belongs to the same condition here (results/paper/sq), so sq-p resumes on
    either; another source (bt) still differs, naming the paths."""
    base = config.resolve(overrides={"body.morphology": "sq", "body.leg_gene": True})
    there = dataclasses.replace(base, preload="/tmp/mjx_biped_gpu/paper/sq")
    assert config.differences(there, dataclasses.replace(base, preload="/work/x/results/paper/sq")) == []
    assert config.differences(there, dataclasses.replace(base, preload="runs/sq")) == []
    assert config.differences(there, dataclasses.replace(base, preload="/work/x/results/paper/bt")) == [
        "preload ('/tmp/mjx_biped_gpu/paper/sq' -> '/work/x/results/paper/bt')"]
    assert config.differences(there, base) == ["preload ('/tmp/mjx_biped_gpu/paper/sq' -> '')"]


def _cond(name: str, winners, legs=None) -> analysis.Condition:
    w = np.asarray(winners, float)
    return analysis.Condition(name=name, winners=w, genomes=np.zeros((w.size, 114)),
                              legs=np.ones(w.size) if legs is None else np.asarray(legs, float),
                              curves=w[:, None], leg_gene=legs is not None, summary={}, layout=genotype.Layout())


def test_the_papers_claims_get_a_verdict_from_our_winners():
    rng = np.random.default_rng(0)
    conds = {"def": _cond("def", 10 + rng.random(20) * 20), "sq": _cond("sq", 30 + rng.random(20) * 60),
             "bt": _cond("bt", 95 + rng.random(20) * 5)}
    got = {c["claim"].split(" (")[0]: c for c in analysis.check_claims(conds)}
    assert got["def winners travel up to about 30 m"]["verdict"] == "reproduced"
    assert got["sq has a much higher median than def, and a larger range"]["verdict"] == "reproduced"
    assert got["bt has a slightly larger median than sq, and a shorter range"]["verdict"] == "reproduced"
    assert got["sq and bt finish around three times higher than def"]["verdict"] == "not reproduced"  # bt ~4.5x
    assert got["bt-r evolved much longer legs than bt's, closer to the default's"]["verdict"] == \
        "not yet testable (bt-r not finished)"
    conds["def"] = _cond("def", 50 + rng.random(20))  # def as far as sq: no longer much lower
    got = {c["claim"].split(" (")[0]: c["verdict"] for c in analysis.check_claims(conds)}
    assert got["def winners travel up to about 30 m"] == "not reproduced"
    assert got["sq has a much higher median than def, and a larger range"] == "not reproduced"


@pytest.mark.fast
def test_a_comparisons_verdict_follows_its_p_value():
    x, y = np.arange(20.0) + 100, np.arange(20.0)
    rec = {"comparison": "sq > def", **analysis.mann_whitney(x, y)}
    assert analysis.verdict(rec) == "reproduced"
    rec = {"comparison": "sq > def", **analysis.mann_whitney(y, x)}
    assert analysis.verdict(rec).startswith("not reproduced (p 1 >= 0.05")
    assert analysis.verdict({"U": None, "missing": ["sq-p"]}) == "not yet testable (sq-p not finished)"


def _reference(path, conditions, label="the other system's GA"):
    from mjx_biped.storage import reference

    ref = reference.Reference(label, "made up for a test", {
        n: tuple(reference.Run(f"{n}_{i}", tuple(b)) for i, b in enumerate(runs_)) for n, runs_ in conditions.items()})
    reference.write(path, ref)
    return ref


@pytest.mark.fast
def test_reference_curves_are_read_back_and_bad_ones_refused_naming_the_field(tmp_path):
    from mjx_biped.storage import reference

    ref = _reference(tmp_path / "ref.json", {"def": [[1.0, 2.5], [0.5]], "bt": [[3.0]]})
    assert reference.read(tmp_path / "ref.json") == ref
    good = json.loads((tmp_path / "ref.json").read_text())
    bad = {"not JSON": "{", "a list": [1], "the format": {**good, "version": 2},
           "conditions": {**good, "conditions": {}}, "conditions.def": {**good, "conditions": {"def": []}},
           "conditions.def[0].best": {**good, "conditions": {"def": [{"source": "x", "best": [1.0, "2"]}]}},
           "label": {**good, "label": " "}}
    for field, rec in bad.items():
        p = tmp_path / "bad.json"
        p.write_text(rec if isinstance(rec, str) else json.dumps(rec))
        with pytest.raises(runs.RunsError, match=r"bad\.json") as e:
            reference.read(p)
        assert field.split(" ")[-1] in str(e.value) or field == "not JSON", (field, str(e.value))
    p = tmp_path / "nan.json"
    p.write_text(json.dumps(good).replace("2.5", "NaN"))
    with pytest.raises(runs.RunsError, match=r"conditions\.def\[0\]\.best: not a non-empty list of finite numbers"):
        reference.read(p)
    with pytest.raises(runs.RunsError, match="is a directory"):
        reference.read(tmp_path)


@pytest.mark.fast
def test_analyze_beside_sets_a_references_runs_beside_ours_at_the_generations_both_reached(tmp_path, capsys):
    from scipy import stats as sps

    exp = tmp_path / "exp"
    fits = [3.1, 6.2, 9.3]
    _fake_experiment(exp / "def", fits, gens=30)
    _fake_experiment(exp / "bt", [2.0, 4.0], gens=12, complete=False, condition="bt")
    theirs = [[0.1 * (g + 1) * k for g in range(11)] for k in (1, 2, 3, 4)]  # def to generation 10
    _reference(tmp_path / "ref.json", {"def": theirs, "sq": [[1.0] * 40], "bt": [[5.0] * 40]})
    assert cli.main(["analyze", str(exp), "--beside", str(tmp_path / "ref.json")]) == 0
    assert "beside " in (out := capsys.readouterr().out) and "def at generation(s) 4, 10; bt at generation(s) 4, 10, 12" in out
    report = (exp / "REPORT.md").read_text()
    assert f"Regenerate with `mjx-biped analyze {exp} --beside {tmp_path / 'ref.json'}`" in report
    section = report.split("## Beside the other system's GA")[1].split("\n## ")[0]
    rows = {tuple(c.strip() for c in ln.strip("|").split("|")[:2]): ln for ln in section.splitlines()
            if ln.startswith("| def") or ln.startswith("| bt")}
    assert set(rows) == {("def", "4"), ("def", "10"), ("bt", "4"), ("bt", "10"), ("bt", "12")}  # sq: none here
    ours4 = np.round(np.array(fits) * 5 / 31, 4)
    their4 = np.array([t[4] for t in theirs])
    want = sps.mannwhitneyu(ours4, their4, alternative="two-sided", method="exact")
    cells = [c.strip() for c in rows[("def", "4")].strip("|").split("|")]
    assert cells[2] == "4" and cells[3] == f"{np.median(their4):.2f} ({their4.min():.2f}-{their4.max():.2f})"
    assert cells[4] == "3" and cells[5] == f"{np.median(ours4):.2f} ({ours4.min():.2f}-{ours4.max():.2f})"
    assert float(cells[7]) == pytest.approx(want.pvalue, rel=1e-3)
    assert float(cells[8]) == pytest.approx(want.statistic / 12, abs=1e-3)  # A12 = P(ours > theirs)
    assert "def: the reference's runs end at generation 10; ours go on to generation 30" in section
    assert "preset `paper` (def, bt)" in section
    stats = json.loads((exp / "stats.json").read_text())
    side = [r for r in stats if r.get("generation") is not None]
    assert len(side) == 5 and side[0]["reference"]["runs"] == 4
    assert (exp / "beside_curves.png").stat().st_size > 5000 and "![beside_curves.png]" in report
    # Without --beside the section and its figure's link are gone from the report.
    assert cli.main(["analyze", str(exp)]) == 0
    assert "## Beside" not in (exp / "REPORT.md").read_text()
    # One experiment directory takes it too; a bad file is refused before anything is written.
    one = _fake_experiment(tmp_path / "one", [1.0, 2.0], gens=5)
    assert cli.main(["analyze", str(one), "--beside", str(tmp_path / "ref.json")]) == 0
    assert "| def | 4 | 4 |" in (one / "REPORT.md").read_text() and (one / "beside_curves.png").is_file()
    (tmp_path / "bad.json").write_text("[]")
    before = (exp / "REPORT.md").read_text()
    assert cli.main(["analyze", str(exp), "--beside", str(tmp_path / "bad.json")]) == 2
    assert "bad.json: the file: holds a JSON list" in capsys.readouterr().err
    assert (exp / "REPORT.md").read_text() == before


@pytest.mark.fast
def test_a_part_is_recorded_where_it_evolved_something_not_where_it_was_refused(tmp_path, monkeypatch):
    """`resume` continues a protocol with its last part's settings: a call refused before any generation
    (here a checkpoint of another config) must not leave a record of its own, nor hide the last real one; a
    call stopped after it evolved something is still recorded."""
    exp = tmp_path / "exp"
    (exp / "def").mkdir(parents=True)
    summary = {"complete": False, "generations_target": 1, "runs": [{"run": 0, "generations": 0}]}
    (exp / "def" / "summary.json").write_text(json.dumps(summary))
    (exp / analysis.PARTS).write_text(json.dumps({"started": "2026-12-24T00:00:00+00:00", "wall_s": 9.0,
                                                  "scale": "tiny", "overrides": {}, "generations": {"def": 0}}) + "\n")

    def refused(*a, **k):
        raise runs.CheckpointError("exp/def/checkpoint.npz: belongs to another config")

    def evolved_then_stopped(*a, **k):
        (exp / "def" / "summary.json").write_text(json.dumps({**summary, "runs": [{"run": 0, "generations": 1}]}))
        raise KeyboardInterrupt

    monkeypatch.setattr(protocol, "_run_stages", refused)
    with pytest.raises(runs.CheckpointError):
        protocol.reproduce(exp, "tiny", resume=True, overrides={"sim.impl": "jax"}, log=lambda s: None)
    assert len(analysis.read_parts(exp)[0]) == 1
    monkeypatch.setattr(protocol, "_run_stages", evolved_then_stopped)
    with pytest.raises(KeyboardInterrupt):
        protocol.reproduce(exp, "tiny", resume=True, log=lambda s: None)
    parts = analysis.read_parts(exp)[0]
    assert len(parts) == 2 and parts[-1]["generations"] == {"def": 1}
