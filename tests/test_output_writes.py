"""A refused write in the output commands (analyze, evaluate, score --out, bench --out, render's video): one
line naming the file, exit 2, and every file there before left byte for byte as it was (no empty, half-written
or temporary file).

The refusals are real where that is cheap (a file-size limit, RLIMIT_FSIZE, in a child process) and
simulated in-process otherwise: a full disk (every ``open`` for writing under the directory shares a few
bytes of room, then fails with ENOSPC as a full file system does, keeping what fit) and a refused rename.
"""

from __future__ import annotations

import builtins
import errno
import io
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mjx_biped import cli
from mjx_biped.outputs import benchmark
from test_analysis import _fake_experiment

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ("stats.json", "weights.json", "REPORT.md")  # and every *.png at the top of the directory


def _snapshot(d: Path) -> dict[str, bytes | None]:
    """Every file and directory under ``d`` (a directory: None), with its bytes."""
    return {str(p.relative_to(d)): None if p.is_dir() else p.read_bytes() for p in sorted(d.rglob("*"))}


def _results(d: Path) -> list[Path]:
    return sorted(p for p in d.iterdir() if p.is_file() and (p.name in RESULTS or p.suffix == ".png"))


def _named(err: str, files: list[Path]) -> Path:
    """The one file of ``files`` that the error, the last line of ``err``, names (``mjx-biped: error: FILE: ...``)."""
    last = (err.strip().splitlines() or [""])[-1]
    named = [f for f in files if last.startswith(f"mjx-biped: error: {f}: ")]
    assert len(named) == 1 and "Traceback" not in err, err
    return named[0]


@pytest.fixture(scope="module")
def analyzed(tmp_path_factory):
    """A protocol directory (def, sq and a condition beyond the paper) and one experiment, each analysed once."""
    top = tmp_path_factory.mktemp("analyzed")
    protocol = top / "protocol"
    _fake_experiment(protocol / "def", [1.0, 2.0, 3.0])
    _fake_experiment(protocol / "sq", [3.0, 4.0, 5.0], condition="sq")
    _fake_experiment(protocol / "rough-terrain", [2.0, 2.5, 4.0], condition="rough-terrain")
    experiment = _fake_experiment(top / "experiment", [1.5, 2.25, 0.75], leg_gene=True)
    for d in (protocol, experiment):
        assert cli.main(["analyze", str(d)]) == 0
    assert len(_results(protocol)) == 9 and len(_results(experiment)) == 3
    return {"protocol": protocol, "experiment": experiment}


def _copy(analyzed, layout: str, tmp_path: Path) -> Path:
    d = tmp_path / layout
    shutil.copytree(analyzed[layout], d)
    return d


def test_analyze_under_a_file_size_limit_names_the_file_and_keeps_the_last_report(analyzed, tmp_path):
    """One experiment (a protocol directory's files go the same way: the full-disk test below)."""
    exp = _copy(analyzed, "experiment", tmp_path)
    before = _snapshot(exp)
    limit = 4096  # above the text files of the experiment, below every figure
    assert all(p.stat().st_size > limit for p in _results(exp) if p.suffix == ".png")

    # python -m mjx_biped.cli analyze EXP under the limit (set by the child itself: no fork of this threaded
    # process); the CLI turns SIGXFSZ off, so a write past the limit fails (EFBIG) instead of killing it.
    cramped = ("import resource, runpy; resource.setrlimit(resource.RLIMIT_FSIZE, "
               f"({limit}, resource.getrlimit(resource.RLIMIT_FSIZE)[1])); "
               "runpy.run_module('mjx_biped.cli', run_name='__main__', alter_sys=True)")
    res = subprocess.run([sys.executable, "-c", cramped, "analyze", str(exp)], cwd=ROOT, capture_output=True, text=True,
                         timeout=300, env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})  # no .pyc past the limit
    assert res.returncode == 2, res.stdout + res.stderr
    assert _named(res.stderr, _results(exp)).stat().st_size > limit  # the file the limit refused
    assert _snapshot(exp) == before  # every earlier result as it was; no temporary file left


class _FullDisk:
    """``open`` for the files under ``root``: writes share ``room`` bytes, then fail with ENOSPC, the part
    that fit written (as a write on a full file system does)."""

    def __init__(self, root: Path, room: int):
        self.root, self.room, self.real = root.resolve(), room, builtins.open

    def open(self, file, mode="r", *args, **kwargs):
        f = self.real(file, mode, *args, **kwargs)
        if isinstance(file, (str, os.PathLike)) and set(mode) & set("wax+") and \
                Path(file).resolve().is_relative_to(self.root):
            return _Cramped(f, self)
        return f


class _Cramped:
    def __init__(self, f, disk: _FullDisk):
        self._f, self._disk = f, disk

    def write(self, data):
        n = max(0, min(len(data), self._disk.room))
        self._disk.room -= n
        if n:
            self._f.write(data[:n])
            self._f.flush()
        if n < len(data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return len(data)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


def _full_disk(monkeypatch, root: Path, room: int) -> None:
    disk = _FullDisk(root, room)
    monkeypatch.setattr(builtins, "open", disk.open)
    monkeypatch.setattr(io, "open", disk.open)  # pathlib's


@pytest.mark.parametrize("share", [0.0, 0.5, 0.98])
def test_analyze_on_a_full_disk_names_the_file_and_keeps_the_last_report(analyzed, share, tmp_path, monkeypatch,
                                                                         capsys):
    """``share``: the room left, as a share of what the report's files take (0: none; 0.98: all but the last)."""
    exp = _copy(analyzed, "protocol", tmp_path)
    before = _snapshot(exp)
    _full_disk(monkeypatch, exp, int(share * sum(p.stat().st_size for p in _results(exp))))
    assert cli.main(["analyze", str(exp)]) == 2
    _named(capsys.readouterr().err, _results(exp))
    monkeypatch.undo()
    assert _snapshot(exp) == before


@pytest.mark.parametrize("refused", ["fig5_box.png", "REPORT.md"])
def test_analyze_with_a_refused_rename_leaves_no_temporary_file(analyzed, refused, tmp_path, monkeypatch, capsys):
    """The file system refuses the step that puts the finished file in place (a read-only remount, say)."""
    exp = _copy(analyzed, "protocol", tmp_path)
    before, replace = _snapshot(exp), os.replace

    def refuse(src, dst, *a, **k):
        if Path(dst) == exp / refused:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dst))
        return replace(src, dst, *a, **k)

    monkeypatch.setattr(os, "replace", refuse)
    assert cli.main(["analyze", str(exp)]) == 2
    assert _named(capsys.readouterr().err, _results(exp)) == exp / refused
    monkeypatch.undo()
    assert _snapshot(exp) == before


def test_score_out_keeps_the_previous_file_when_the_write_fails(tmp_path, monkeypatch, capsys):
    genomes = tmp_path / "genomes.txt"
    genomes.write_text("\n".join(" ".join([f"{0.01 * k:.2f}"] * 114) for k in (1, 2)) + "\n")
    out_dir = tmp_path / "scores"
    out_dir.mkdir()
    out = out_dir / "scores.csv"
    args = ["score", str(genomes), "--body", "def", "--engine", "native", "--lifetime", "0.05", "--out", str(out)]
    assert cli.main(args) == 0
    assert out.read_text().count("\n") == 3
    before = _snapshot(out_dir)
    capsys.readouterr()
    _full_disk(monkeypatch, out_dir, 10)
    assert cli.main(args) == 2
    assert _named(capsys.readouterr().err, [out]) == out
    monkeypatch.undo()
    assert _snapshot(out_dir) == before


def test_bench_out_appends_whole_records_or_none(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(benchmark, "bench_mjx", lambda cfg, batch, n_steps, repeats=2, graph=None, capacity=None, unroll=1: {
        "engine": "mjx", "batch": batch, "steps": n_steps, "latency_ms": 1.0, "individual_steps_per_s": 1.0,
        "compile_s": 0.0, "run_s": 0.0})
    out_dir = tmp_path / "bench"
    out_dir.mkdir()
    out = out_dir / "bench.jsonl"
    args = ["bench", "--batches", "4", "--steps", "20", "--no-native", "--out", str(out)]
    for _ in range(2):
        assert cli.main(args) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 2 and lines[0].startswith('{"engine": "mjx"')
    before = _snapshot(out_dir)
    capsys.readouterr()
    _full_disk(monkeypatch, out_dir, 40)  # room for part of one more record
    assert cli.main(args) == 2
    assert _named(capsys.readouterr().err, [out]) == out
    monkeypatch.undo()
    assert _snapshot(out_dir) == before  # the earlier records, and no half line after them


def test_render_keeps_the_last_video_when_ffmpeg_cannot_finish_it(tmp_path):
    """ffmpeg writes the mp4 itself, in a child process; under a file-size limit it stops short *without an
    error* (the file cut at the limit). The cut video must not replace the last good one."""
    vid = tmp_path / "gait.mp4"
    vid.write_bytes(b"the last good video")
    code = ("import resource, signal, sys; import numpy as np; from pathlib import Path; "
            "from mjx_biped.outputs import render; "
            "frames = np.random.default_rng(0).integers(0, 255, (30, 96, 128, 3), dtype=np.uint8); "
            "signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, resource.getrlimit(resource.RLIMIT_FSIZE)[1])); "
            "render._write_video(Path(sys.argv[1]), frames, 30)")
    res = subprocess.run([sys.executable, "-c", code, str(vid)], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    assert res.returncode != 0
    assert res.stderr.strip().splitlines()[-1].startswith(f"mjx_biped.storage.runs.StorageError: {vid}: cannot be written")
    assert _snapshot(tmp_path) == {"gait.mp4": b"the last good video"}


def test_evaluate_keeps_the_last_fall_rates_when_the_write_fails(tmp_path, monkeypatch, capsys):
    """The fall-rate files of a condition (one per run, one for the condition); no simulation: the batch's
    outcomes are made up (every trial walks, unfallen)."""
    import json

    import numpy as np

    from mjx_biped import config
    from mjx_biped.evolution import evaluator
    from mjx_biped.physics import rollout
    from mjx_biped.storage import runs

    cond = tmp_path / "cond"
    cfg = config.resolve(overrides={"ga.population": 8})
    for r in range(2):
        d = runs.run_dir(cond, r)
        d.mkdir(parents=True)
        (d / runs.CONFIG).write_text(json.dumps({"config": cfg.to_dict(), "run": r}))
        (d / runs.WINNER).write_text(json.dumps({"run": r, "fitness": 1.0, "generation": 3, "body": [1.0, 0.05],
                                                 "genome": [0.01 * (r + 1)] * 114}))

    def outcome(self, genomes, bodies, **kw):
        w = genomes[0].shape[0]
        return [rollout.Outcome(fitness=np.ones((w, 1)), fell=np.zeros((w, 1), bool), nonfinite=np.zeros((w, 1), bool),
                                steps=np.full((w, 1), 10), foot_steps=np.full((w, 1), 5))]

    monkeypatch.setattr(evaluator.Evaluator, "__call__", outcome)
    args = ["evaluate", str(cond), "--trials", "3"]
    assert cli.main(args) == 0
    written = [cond / "fall_rates.json", *(runs.run_dir(cond, r) / "fall_rate.json" for r in range(2))]
    assert all(f.is_file() for f in written)
    before = _snapshot(cond)
    capsys.readouterr()
    _full_disk(monkeypatch, cond, 700)  # room for the first run's file (488 bytes), not all of the second's
    assert cli.main(args) == 2
    _named(capsys.readouterr().err, written)
    monkeypatch.undo()
    assert _snapshot(cond) == before
