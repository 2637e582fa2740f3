"""A refused write in the study layers (a sweep's analysis, a sweep's plan, the parts.jsonl log of a sweep or
protocol): one line naming the file, and every file there before left byte for byte as it was (no empty,
half-written or temporary file; no half line in parts.jsonl).

As in test_output_writes.py: a real file-size limit (RLIMIT_FSIZE, in a child process) where that is cheap,
else a simulated full disk (every ``open`` for writing under the directory shares a few bytes of room, then
fails with ENOSPC keeping what fit) and a refused rename. The sweeps are made up (sweep.json from
:func:`sweep.plan`, each point a fake finished experiment): nothing is evolved or compiled.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import pytest

from mjx_biped import cli
from mjx_biped.outputs import analysis
from mjx_biped.storage import runs
from mjx_biped.studies import protocol, sweep
from test_analysis import _fake_experiment
from test_output_writes import _full_disk, _named, _snapshot

ROOT = Path(__file__).resolve().parents[1]
SQ = ('condition = "sq"\nruns = 3\nseed = 5\ncheckpoint_every = 1\n[body]\nmorphology = "sq"\n'
      '[ga]\npopulation = 10\ngenerations = 3\n[sim]\nlifetime = 0.2\n')
GRID = ["ga.mutation_scale=0.025,0.05", "body.leg_multiplier=1,1.5"]  # 2 x 2: all three figures
RESULTS = ("sweep.csv", "sweep.json", "REPORT.md", "sweep_heatmap.png", "sweep_lines.png", "sweep_curves.png")


@pytest.fixture(scope="module")
def made_up(tmp_path_factory):
    """A finished 2 x 2 sweep directory, as `mjx-biped sweep` leaves it before its analysis (with one
    record in parts.jsonl)."""
    top = tmp_path_factory.mktemp("study")
    (top / "sq.toml").write_text(SQ)
    plan = sweep.plan(top / "sq.toml", GRID)
    d = top / "sw"
    d.mkdir()
    (d / sweep.SWEEP).write_text(json.dumps(plan.to_dict(), indent=2) + "\n")
    for k, pt in enumerate(plan.points):
        _fake_experiment(d / pt.dir, [1.0 + k, 1.5 + k, 2.5 + 0.5 * k], condition=pt.dir)
    protocol._log_part(d, "sweep", {}, datetime.now(timezone.utc), 1.0, tuple(pt.dir for pt in plan.points))
    return top


def _analysed(made_up, tmp_path: Path) -> Path:
    """A copy of the made-up sweep, analysed where it lies (REPORT.md names its directory)."""
    d = tmp_path / "sw"
    shutil.copytree(made_up / "sw", d)
    assert cli.main(["analyze", str(d)]) == 0
    assert all((d / f).is_file() for f in RESULTS)
    return d


def _results(d: Path) -> list[Path]:
    return [d / f for f in RESULTS]


def test_sweep_analyze_under_a_file_size_limit_names_the_file_and_keeps_the_last_report(made_up, tmp_path):
    d = _analysed(made_up, tmp_path)
    before = _snapshot(d)
    pngs = [p for p in _results(d) if p.suffix == ".png"]
    limit = max(p.stat().st_size for p in _results(d) if p.suffix != ".png") + 1024  # every text file fits
    assert all(p.stat().st_size > limit for p in pngs)
    cramped = ("import resource, runpy; resource.setrlimit(resource.RLIMIT_FSIZE, "
               f"({limit}, resource.getrlimit(resource.RLIMIT_FSIZE)[1])); "
               "runpy.run_module('mjx_biped.cli', run_name='__main__', alter_sys=True)")
    res = subprocess.run([sys.executable, "-c", cramped, "analyze", str(d)], cwd=ROOT, capture_output=True, text=True,
                         timeout=300, env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    assert res.returncode == 2, res.stdout + res.stderr
    assert _named(res.stderr, _results(d)) in pngs  # the file the limit refused
    assert _snapshot(d) == before  # every earlier result as it was; no temporary file left


@pytest.mark.parametrize("share", [0.0, 0.5, 0.98, 1.0])
def test_sweep_analyze_on_a_full_disk_names_the_file_and_keeps_the_last_report(made_up, share, tmp_path, monkeypatch,
                                                                               capsys):
    """``share``: the room left, as a share of what the analysis's files take (0: none; 0.98: all but the
    last file or two; 1: all but their last byte)."""
    d = _analysed(made_up, tmp_path)
    before = _snapshot(d)
    capsys.readouterr()
    total = sum(p.stat().st_size for p in _results(d))
    _full_disk(monkeypatch, d, min(int(share * total), total - 1))
    assert cli.main(["analyze", str(d), "--baseline", "ga.mutation_scale=0.05,body.leg_multiplier=1"]) == 2
    _named(capsys.readouterr().err, _results(d))
    monkeypatch.undo()
    assert _snapshot(d) == before


@pytest.mark.parametrize("refused", ["sweep_heatmap.png", "sweep.csv", "sweep.json", "REPORT.md"])
def test_sweep_analyze_with_a_refused_rename_leaves_no_temporary_file(made_up, refused, tmp_path, monkeypatch, capsys):
    """The file system refuses the step that puts the finished file in place (a read-only remount, say)."""
    d = _analysed(made_up, tmp_path)
    before, replace = _snapshot(d), os.replace
    capsys.readouterr()

    def refuse(src, dst, *a, **k):
        if Path(dst) == d / refused:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dst))
        return replace(src, dst, *a, **k)

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(runs.StorageError, match=f"^{re.escape(str(d / refused))}: cannot be written"):
        sweep.analyze(d)  # the function itself: a StorageError naming the file
    assert cli.main(["analyze", str(d)]) == 2
    assert _named(capsys.readouterr().err, _results(d)) == d / refused
    monkeypatch.undo()
    assert _snapshot(d) == before


def test_a_sweep_whose_plan_cannot_be_written_names_sweep_json(made_up, tmp_path, monkeypatch, capsys):
    """The plan is the first file a sweep writes (before anything is evolved): refused, it is named, and
    neither it nor its temporary file is left (nothing evolves)."""
    from mjx_biped.evolution import experiment

    def no_compute(*a, **k):
        raise AssertionError("evolved without a plan")

    monkeypatch.setattr(experiment, "evolve_group", no_compute)
    out = tmp_path / "new"
    _full_disk(monkeypatch, out, 0)
    args = ["sweep", str(made_up / "sq.toml"), *(x for g in GRID for x in ("--grid", g)), "--out", str(out)]
    assert cli.main(args) == 2
    assert _named(capsys.readouterr().err, [out / sweep.SWEEP]) == out / sweep.SWEEP
    monkeypatch.undo()
    assert _snapshot(out) == {}


def _log(d: Path) -> None:
    protocol._log_part(d, "tiny", {"runs": 2}, datetime.now(timezone.utc), 2.5, ("def",))


@pytest.mark.parametrize("room", [0, 40])
def test_a_parts_record_on_a_full_disk_leaves_the_log_as_it_was(made_up, room, tmp_path, monkeypatch, capsys):
    """``room``: none, or part of one more record (as a full file system takes the part that fits)."""
    d = tmp_path / "exp"
    _fake_experiment(d / "def", [1.0, 2.0])
    for _ in range(2):
        _log(d)
    parts = d / "parts.jsonl"
    assert [json.loads(x)["generations"] for x in parts.read_text().splitlines()] == [{"def": 3}] * 2
    before = _snapshot(d)
    capsys.readouterr()
    _full_disk(monkeypatch, d, room)
    _log(d)  # said, not raised: the log is lost, not the run
    monkeypatch.undo()
    assert _snapshot(d) == before  # the earlier records, and no half line after them; no temporary file
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"mjx-biped: warning: {parts}: cannot be written (") and "record not written" in err
    _log(d)  # with room again: a whole third record
    assert len([json.loads(x) for x in parts.read_text().splitlines()]) == 3


def test_a_parts_record_after_a_line_cut_short_is_a_line_of_its_own(tmp_path):
    """A log whose last line a kill or a full disk cut short (an older version appended in place): the next
    record starts a line of its own, and the report leaves out only the cut one."""
    d = tmp_path / "exp"
    _fake_experiment(d / "def", [1.0, 2.0])
    _log(d)
    parts = d / "parts.jsonl"
    whole = parts.read_bytes()
    parts.write_bytes(whole + whole[:30])
    _log(d)
    lines = parts.read_text().splitlines()
    assert len(lines) == 3 and lines[1] == whole[:30].decode() and json.loads(lines[2])["wall_s"] == 2.5
    text = "\n".join(analysis._parts_section(d))
    assert "Total: 2 part(s)" in text and "Unreadable and left out: parts.jsonl line(s) 2." in text
