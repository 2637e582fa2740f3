"""Taking in a protocol part run elsewhere (protocol.part_ahead / take_in): the prefix rule."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

from mjx_biped.storage.runs import RunsError
from mjx_biped.studies import protocol

pytestmark = pytest.mark.fast  # make test-fast: this module's tests are all quick


def _protocol(d: Path, gens: dict[str, int], parts: list[dict]) -> Path:
    """A protocol directory as far as the rule reads it: each condition's summary.json and parts.jsonl."""
    for name, g in gens.items():
        (d / name).mkdir(parents=True)
        (d / name / "summary.json").write_text(json.dumps(
            {"complete": False, "generations_target": 500, "runs": [{"run": 0, "generations": g}, {"run": 1, "generations": g}]}))
        (d / name / "checkpoint.npz").write_bytes(b"ckpt-" + name.encode() + bytes([g]))
        for r in (0, 1):
            (d / name / f"run_{r:03d}").mkdir()
            (d / name / f"run_{r:03d}" / "curve.csv").write_text(
                "generation,best,mean,median,worst,fell,nonfinite,mean_steps\n"
                + "".join(f"{k},{k + r},0,0,0,0,0,1\n" for k in range(g + 1)))
    (d / "parts.jsonl").write_text("".join(json.dumps(p) + "\n" for p in parts))
    return d


P1 = {"started": "2026-12-22T06:00:00+00:00", "wall_s": 300.0, "generations": {"def": 10}}
P2 = {"started": "2026-12-23T14:00:00+00:00", "wall_s": 360.0, "generations": {"def": 14, "sq": 3}, "lane": ["def"]}


def test_a_part_that_continues_ours_is_ahead_and_replaces_it(tmp_path):
    ours = _protocol(tmp_path / "ours", {"def": 10}, [P1])
    theirs = _protocol(tmp_path / "theirs", {"def": 14, "sq": 3}, [dict(reversed(P1.items())), P2])
    (theirs / "def" / ".lock").write_text("123")
    (theirs / "def" / "checkpoint.prev.npz").write_bytes(b"prev")
    ahead, why = protocol.part_ahead(ours, theirs)
    assert ahead and "1 more part" in why and "def 10 -> 14" in why and "sq 0 -> 3" in why
    protocol.take_in(ours, theirs)
    assert (ours / "def" / "checkpoint.npz").read_bytes() == b"ckpt-def" + bytes([14])
    assert (ours / "sq" / "summary.json").is_file() and len((ours / "parts.jsonl").read_text().splitlines()) == 2
    assert not (ours / "def" / ".lock").exists() and not (ours / "def" / "checkpoint.prev.npz").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ours", "theirs"]  # no staging copy left behind
    assert protocol.part_ahead(ours, theirs) == (False, f"{theirs} is the same part as ours (2 parts)")


@pytest.mark.parametrize("gens, parts, needle", [
    ({"def": 14}, [dict(P1, wall_s=301.0), P2], "not a prefix"),   # a different history
    ({"def": 14}, [P2], "not a prefix"),                            # our part missing from theirs
    ({"def": 9, "sq": 3}, [P1, P2], "behind ours in def 10 > 9"),  # a condition further here
    ({"sq": 3}, [P1, P2], "def 10 > not started"),                  # a condition of ours missing
])
def test_a_part_that_does_not_continue_ours_is_refused_and_changes_nothing(tmp_path, gens, parts, needle):
    ours = _protocol(tmp_path / "ours", {"def": 10}, [P1])
    theirs = _protocol(tmp_path / "theirs", gens, parts)
    ahead, why = protocol.part_ahead(ours, theirs)
    assert not ahead and needle in why, why
    with pytest.raises(RunsError, match="not taken in"):
        protocol.take_in(ours, theirs)
    assert (ours / "def" / "checkpoint.npz").read_bytes() == b"ckpt-def" + bytes([10])
    assert (ours / "parts.jsonl").read_text() == json.dumps(P1) + "\n"


def test_the_script_takes_in_a_part_that_is_ahead_and_refuses_one_that_is_not(tmp_path):
    ours = _protocol(tmp_path / "results" / "paper", {"def": 10}, [P1])
    theirs = _protocol(tmp_path / "far" / "results" / "paper", {"def": 14, "sq": 3}, [P1, P2])
    tgz = tmp_path / "paper.tgz"
    with tarfile.open(tgz, "w:gz") as t:
        t.add(theirs, arcname="results/paper")
    script = Path(__file__).resolve().parents[1] / "scripts" / "take_in_part.sh"
    from mjx_biped.storage import reference

    ref = tmp_path / "ref.json"  # BESIDE: another system's runs beside ours in the report
    reference.write(ref, reference.Reference("the other GA", "a test", {"def": (reference.Run("a", (1.0,) * 21),)}))
    cache = tmp_path / "cache.tgz"  # the machine's compile caches beside the part: kept for the next machine
    with tarfile.open(cache, "w:gz") as t:
        t.add(ref, arcname="warp/kernel")
    env = {**os.environ, "PYTHON": sys.executable, "BESIDE": str(ref), "GPU_RUN_CARRY": str(tmp_path / "carry")}
    r = subprocess.run(["bash", str(script), str(tgz), str(ours)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0 and "taken in: 1 more part(s); def 10 -> 14, sq 0 -> 3" in r.stdout, r.stderr
    assert (tmp_path / "carry/cache/cache.tgz").read_bytes() == cache.read_bytes()
    cache.unlink()
    report = (ours / "REPORT.md").read_text()  # analysed: the in-progress best so far, def's 14 + 1 at generation 14
    assert "| def | 14 | 14.50 | 14.00 | 15.00 |" in report
    beside = report.split("## Beside the other GA")[1]
    assert "| def | 10 | 1 | 1.00 (1.00-1.00) |" in beside and "| def | 14 | 1 |" in beside
    r = subprocess.run(["bash", str(script), str(tgz), str(ours)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 1 and "not taken in" in r.stderr and "same part" in r.stderr
    tgz.write_bytes(b"not a tar")
    r = subprocess.run(["bash", str(script), str(tgz), str(ours)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2 and "not a readable .tgz" in r.stderr


def test_the_script_joins_an_archive_that_came_back_in_parts(tmp_path):
    """A paper.tgz past the device tool's 16 MiB comes back as paper.tgz.part-00, -01 (gpu_run.sh split_back): named
    as paper.tgz, the script joins the parts, takes the part in and keeps the cache.tgz beside them."""
    ours = _protocol(tmp_path / "results" / "paper", {"def": 10}, [P1])
    theirs = _protocol(tmp_path / "far" / "results" / "paper", {"def": 14, "sq": 3}, [P1, P2])
    back = tmp_path / "back"
    back.mkdir()
    tgz = back / "paper.tgz"
    with tarfile.open(tgz, "w:gz") as t:
        t.add(theirs, arcname="results/paper")
    data = tgz.read_bytes()
    tgz.unlink()
    half = len(data) // 2
    (back / "paper.tgz.part-00").write_bytes(data[:half]), (back / "paper.tgz.part-01").write_bytes(data[half:])
    with tarfile.open(back / "cache.tgz", "w:gz") as t:
        t.add(theirs / "parts.jsonl", arcname="warp/kernel")
    script = Path(__file__).resolve().parents[1] / "scripts" / "take_in_part.sh"
    env = {**os.environ, "PYTHON": sys.executable, "BESIDE": "", "GPU_RUN_CARRY": str(tmp_path / "carry")}
    r = subprocess.run(["bash", str(script), str(tgz), str(ours)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "paper.tgz joined from 2 parts" in r.stdout and "taken in: 1 more part(s); def 10 -> 14, sq 0 -> 3" in r.stdout
    assert (tmp_path / "carry/cache/cache.tgz").read_bytes() == (back / "cache.tgz").read_bytes()
    (back / "paper.tgz.part-00").unlink()  # neither the archive nor its first part: refused, naming both
    r = subprocess.run(["bash", str(script), str(tgz), str(ours)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2 and "not a file (nor its parts" in r.stderr


def test_a_damaged_parts_record_cannot_be_judged_and_is_refused_naming_the_file(tmp_path):
    ours = _protocol(tmp_path / "ours", {"def": 10}, [P1])
    theirs = _protocol(tmp_path / "theirs", {"def": 14}, [P1, P2])
    with open(theirs / "parts.jsonl", "a") as f:
        f.write('{"started": "2026-12-23T15:00:00+00:00", "wall_')  # a record cut short by a kill
    with pytest.raises(RunsError, match=r"theirs/parts.jsonl: line\(s\) \[3\] unreadable"):
        protocol.part_ahead(ours, theirs)


def _study(d: Path, gens: dict[str, int], complete: tuple[str, ...] = (), seed: int = 0) -> Path:
    """A directory of experiments as experiments_ahead reads it: each condition's summary.json and config.json."""
    from mjx_biped import config

    for name, g in gens.items():
        (d / name).mkdir(parents=True)
        (d / name / "summary.json").write_text(json.dumps(
            {"complete": name in complete, "generations_target": 500, "runs": [{"run": 0, "generations": g}]}))
        cfg = config.resolve(overrides={"condition": name, "seed": seed, "ga.generations": 500})
        (d / name / "config.json").write_text(json.dumps(cfg.to_dict()))
        (d / name / "checkpoint.npz").write_bytes(b"ckpt-" + name.encode() + bytes([g]))
    return d


def test_a_study_copy_further_in_every_condition_is_ahead_and_replaces_ours(tmp_path):
    from mjx_biped.storage import runs, store

    ours = _study(tmp_path / "ours", {"morph": 10, "leg": 12})
    theirs = _study(tmp_path / "theirs", {"morph": 30, "leg": 12, "frozen": 5})
    (theirs / "morph" / ".lock").write_text("123")
    ahead, why = runs.experiments_ahead(ours, theirs)
    assert ahead and why == "frozen 0 -> 5, morph 10 -> 30", why
    store.replace_tree(ours, theirs, ignore=runs.MACHINE_LOCAL)
    assert (ours / "morph" / "checkpoint.npz").read_bytes() == b"ckpt-morph" + bytes([30])
    assert (ours / "frozen" / "summary.json").is_file() and not (ours / "morph" / ".lock").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ours", "theirs"]
    assert runs.experiments_ahead(ours, theirs) == (False, f"{theirs} is as far as ours")
    done = _study(tmp_path / "done", {"morph": 30, "leg": 12, "frozen": 5}, complete=("leg",))
    assert runs.experiments_ahead(ours, done) == (True, "leg 12 -> 12 (finished)")


@pytest.mark.parametrize("gens, seed, needle", [
    ({"morph": 9, "leg": 20}, 0, "behind ours in morph 10 > 9"),
    ({"leg": 20}, 0, "behind ours in morph 10 > not started"),
    ({"morph": 20, "leg": 20}, 1, "other experiments under our names: morph (seed (0 -> 1))"),
    ({}, 0, "holds no experiment"),
])
def test_a_study_copy_that_does_not_continue_ours_is_not_ahead(tmp_path, gens, seed, needle):
    from mjx_biped.storage import runs

    ours = _study(tmp_path / "ours", {"morph": 10})
    theirs = _study(tmp_path / "theirs", gens, seed=seed)
    theirs.mkdir(exist_ok=True)
    ahead, why = runs.experiments_ahead(ours, theirs)
    assert not ahead and needle in why, why


def test_the_script_takes_in_a_study_part_and_leaves_the_readme_to_the_finished_study(tmp_path):
    ours = _study(tmp_path / "results" / "paper-morph", {"morph": 10})
    theirs = _study(tmp_path / "far" / "results" / "paper-morph", {"morph": 14, "leg": 3})
    tgz = tmp_path / "paper-morph.tgz"
    with tarfile.open(tgz, "w:gz") as t:
        t.add(theirs, arcname="results/paper-morph")
    script = Path(__file__).resolve().parents[1] / "scripts" / "take_in_part.sh"
    env = {**os.environ, "PYTHON": sys.executable, "GPU_RUN_CARRY": str(tmp_path / "carry")}
    r = subprocess.run(["bash", str(script), str(tgz), str(ours)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0 and "taken in: leg 0 -> 3, morph 10 -> 14" in r.stdout, r.stdout + r.stderr
    assert "morph is not finished yet" in r.stdout and not (ours / "README.md").exists()
    assert (ours / "leg" / "checkpoint.npz").read_bytes() == b"ckpt-leg" + bytes([3])
    r = subprocess.run(["bash", str(script), str(tgz), str(ours)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 1 and "as far as ours" in r.stderr
