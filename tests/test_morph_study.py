"""scripts/morph_study.sh's orchestration (issue 45's study): its conditions side by side (LANES), a time limit
(MAX_MINUTES) that leaves them to the next call, and the README only once all three are finished. The evolutions
are a stub (MJX_BIPED) that records its arguments and finishes or stops as told: nothing is compiled."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast

ROOT = Path(__file__).resolve().parents[1]
STUB = r'''
import json, os, sys, time
from pathlib import Path
args = sys.argv[1:]
out = Path(args[args.index("--out") + 1])
name = out.name
with open(os.environ["STUB_LOG"], "a") as f:
    f.write(json.dumps({"name": name, "args": args, "start": time.time()}) + "\n")
time.sleep(float(os.environ.get("STUB_SLEEP", "0")))
out.mkdir(parents=True, exist_ok=True)
stop = name in os.environ.get("STUB_STOP", "").split(",")
(out / "summary.json").write_text(json.dumps({"complete": not stop, "generations_target": 3,
                                              "runs": [{"run": 0, "generations": 1 if stop else 3}]}))
with open(os.environ["STUB_LOG"], "a") as f:
    f.write(json.dumps({"name": name, "end": time.time()}) + "\n")
sys.exit(3 if stop else 0)
'''


def _study(tmp_path, **env):
    stub = tmp_path / "stub.py"
    stub.write_text(STUB)
    analysis = tmp_path / "analysis.py"  # stands for scripts/evidence/morph_study.py: records that it ran
    analysis.write_text("import sys; open(sys.argv[-4] + '/README.md', 'w').write(' '.join(sys.argv[1:]))\n")
    wrap = tmp_path / "py"  # PYTHON, which runs scripts/evidence/morph_study.py: the recorder instead
    wrap.write_text(f"#!/bin/sh\nexec {sys.executable} {analysis} \"$@\"\n")
    wrap.chmod(0o755)
    log = tmp_path / "stub.jsonl"
    full = {**os.environ, "MJX_BIPED": f"{sys.executable} {stub}", "PYTHON": str(wrap), "STUB_LOG": str(log), **env}
    r = subprocess.run(["bash", str(ROOT / "scripts" / "morph_study.sh"), str(tmp_path / "study"), "--set", "seed=4"],
                       capture_output=True, text=True, env=full, timeout=120, cwd=ROOT)
    recs = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    return r, recs


def test_lanes_run_the_three_conditions_side_by_side_and_the_readme_follows_them(tmp_path):
    r, recs = _study(tmp_path, LANES="1", STUB_SLEEP="1.0", MAX_MINUTES="7", LOG_DIR=str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    starts = {x["name"]: x for x in recs if "start" in x}
    ends = {x["name"]: x["end"] for x in recs if "end" in x}
    assert sorted(starts) == ["frozen", "leg", "morph"]
    assert max(x["start"] for x in starts.values()) < min(ends.values())  # all three were running at once
    for x in starts.values():
        a = x["args"]
        assert a[0] == "evolve" and a[a.index("--max-minutes") + 1] == "7" and a[-2:] == ["--set", "seed=4"]
    assert all((tmp_path / f"{n}.log").is_file() for n in starts)  # each process's log in LOG_DIR
    assert (tmp_path / "study" / "README.md").read_text().endswith("morph leg frozen")


def test_a_condition_stopped_by_the_time_limit_leaves_the_readme_and_the_next_call_resumes_only_it(tmp_path):
    r, recs = _study(tmp_path, LANES="1", MAX_MINUTES="1", STUB_STOP="leg", LOG_DIR=str(tmp_path))
    assert r.returncode == 3 and "leg is not finished yet" in r.stdout, r.stdout + r.stderr
    assert not (tmp_path / "study" / "README.md").exists()
    r, recs = _study(tmp_path, LANES="1", MAX_MINUTES="1", LOG_DIR=str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    again = [x for x in recs if "start" in x][3:]  # the second call's evolutions
    assert [x["name"] for x in again] == ["leg"] and "--resume" in again[0]["args"]
    assert (tmp_path / "study" / "README.md").is_file()


def test_analyse_only_evolves_nothing_and_waits_for_the_conditions(tmp_path):
    r, recs = _study(tmp_path, ANALYSE_ONLY="1")
    assert r.returncode == 3 and recs == [] and "morph is not finished yet" in r.stdout


def test_a_failed_condition_fails_the_study_naming_its_log(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import sys; sys.exit(2)\n")
    r = subprocess.run(["bash", str(ROOT / "scripts" / "morph_study.sh"), str(tmp_path / "study")], capture_output=True,
                       text=True, timeout=120, cwd=ROOT,
                       env={**os.environ, "MJX_BIPED": f"{sys.executable} {bad}", "LANES": "1", "LOG_DIR": str(tmp_path)})
    assert r.returncode == 2 and "a condition failed (exit 2)" in r.stderr, r.stdout + r.stderr
