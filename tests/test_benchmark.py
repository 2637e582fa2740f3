"""The bench command runs at a tiny size on CPU and writes valid records (no timing asserted)."""

from __future__ import annotations

import json
import os

import pytest

from mjx_biped import cli, config
from mjx_biped.outputs import benchmark

KEYS = {"date", "device", "jax", "mujoco", "body", "batch", "latency_ms", "individual_steps_per_s", "compile_s",
        "physics", "engine", "command", "xla_flags"}


def test_bench_writes_valid_records(tmp_path, capsys):
    out = tmp_path / "bench.jsonl"
    assert cli.main(["bench", "--batches", "4", "--steps", "20", "--set", "sim.chunk_steps=10", "--out", str(out)]) == 0
    recs = [json.loads(line) for line in out.read_text().splitlines()]
    assert {r["engine"] for r in recs} == {"mjx", "native"}
    for r in recs:
        assert KEYS <= set(r) and r["batch"] == 4 and r["steps"] == 20 and r["body"] == "def"
        assert r["latency_ms"] > 0 and r["individual_steps_per_s"] > 0
        assert r["physics"]["iterations"] == 4
        assert r["xla_flags"] == os.environ.get("XLA_FLAGS", "")  # an A/B of XLA's options differs only there
    printed = capsys.readouterr().out
    assert "ms/step" in printed and "compiling the def rollout for 4 worlds" in printed  # not a silent wait
    assert "bench: 1 MJX program(s) to build and time" in printed and "and native MuJoCo" in printed


def test_bench_rejects_bad_set_values(capsys):
    """--set values are config fields, checked before compute (the flags' own ranges: test_cli)."""
    assert cli.main(["bench", "--set", "sim.lifetime=0"]) == 2
    assert "sim.lifetime: 0.0 is out of range" in capsys.readouterr().err


def test_bench_physics_ranks_a_setting_against_the_reference(tmp_path, tiny_cfg, monkeypatch):
    """bench-physics on a stored experiment: MJX-Warp 4/8 against MJX-JAX 4/8 on the same genomes."""
    import numpy as np

    from conftest import random_genomes

    pytest.importorskip("warp")
    exp = tmp_path / "exp"
    rng = np.random.default_rng(3)
    for r in range(tiny_cfg.runs):
        (exp / f"run_{r:03d}").mkdir(parents=True)
        np.savez(exp / f"run_{r:03d}" / "population.npz", genomes=random_genomes(rng, (10,)) * 20.0,
                 body=np.ones((10, 2), np.float32), fitness=np.zeros(10, np.float32))
    (exp / "config.json").write_text(json.dumps(tiny_cfg.to_dict()))
    out = tmp_path / "physics.jsonl"
    recs = benchmark.physics_check(exp, ["warp:4/8", "4/8"], "4/8", top=5, out=str(out), log=lambda *_: None,
                                   floor="4/8")
    saved = [json.loads(line) for line in out.read_text().splitlines()]
    assert saved == recs and len(recs) == 2
    r, same = recs
    assert r["setting"] == "warp:4/8" and r["reference"] == "4/8" and r["n_genomes"] == 10
    assert r["spearman"] > 0.95 and r["admissible"] and r["median_rel_diff"] < 0.01
    # The reference against itself: deterministic, so its noise floor is 1 and the rule asks rho >= 0.95.
    assert same["identical_fraction"] == 1.0 and np.isclose(same["floor_spearman"], 1.0)
    assert np.isclose(same["required_spearman"], 1.0 - benchmark.FLOOR_MARGIN)
    assert r["admissible"] == (r["spearman"] >= r["required_spearman"])
    with pytest.raises(config.ConfigError, match="'four/eight': expected ITERATIONS/LS_ITERATIONS"):
        benchmark.physics_check(exp, ["four/eight"], "4/8", top=5, out=None)
    # more genomes asked for than a run holds: said before compute, not silently fewer
    from mjx_biped.evolution import evaluator

    said = []
    with monkeypatch.context() as m:
        m.setattr(evaluator, "Evaluator", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("computed")))
        with pytest.raises(RuntimeError, match="computed"):
            benchmark.physics_check(exp, ["4/8"], "4/8", top=50, out=None, log=said.append)
    assert said == [f"--top 50: the runs' final populations hold fewer genomes; all of them are used (20 from "
                    f"{tiny_cfg.runs} run(s))"], said


def test_bench_physics_refuses_bad_settings_before_compute(tmp_path, capsys, monkeypatch):
    from mjx_biped import runtime

    monkeypatch.setattr(runtime, "configure", lambda *a, **k: (_ for _ in ()).throw(AssertionError("compute")))
    (tmp_path / "config.json").write_text("{}")
    for bad, needle in ((["--settings", "4-8"], "argument --settings: '4-8': expected ITERATIONS/LS_ITERATIONS"),
                        (["--settings", "cuda:4/8"], "argument --settings: 'cuda:4/8': implementation 'cuda' is not"),
                        (["--reference", "x"], "argument --reference: 'x': expected"),
                        (["--floor", "4/0"], "argument --floor: '4/0': ls_iterations: 0 is out of range [1, 100]"),
                        (["--settings", "0/8"], "argument --settings: '0/8': iterations: 0 is out of range [1, 100]")):
        with pytest.raises(SystemExit) as e:  # refused by the parser, naming the flag
            cli.main(["bench-physics", str(tmp_path), *bad])
        assert e.value.code == 2 and needle in capsys.readouterr().err
    # Settings that parse one by one but not together: refused before compute, naming --settings.
    assert cli.main(["bench-physics", str(tmp_path), "--settings", "warp:4/8", "--reference", "warp_det:8/16"]) == 2
    assert "--settings" in capsys.readouterr().err


def test_warp_det_setting_is_warp_with_its_determinism_mode():
    assert benchmark.parse_setting("warp_det:4/8") == {"sim.iterations": 4, "sim.ls_iterations": 8, "sim.impl": "warp",
                                                      "sim.warp_deterministic": True, "sim.warp_step": "separate",
                                                      "sim.warp_solver_loop": "conditional", "sim.warp_graph": "warp"}
    assert benchmark.parse_setting("3/6")["sim.warp_deterministic"] is False
    merged = benchmark.parse_setting("warp_merged:4/8")  # the one-Warp-call step (sim.warp_step)
    assert (merged["sim.impl"], merged["sim.warp_step"], merged["sim.warp_deterministic"]) == ("warp", "merged", False)
    assert config.resolve(overrides=merged).sim.warp_step == "merged"
    split = benchmark.parse_setting("warp_split:4/8")  # the step cut where the controller acts
    assert (split["sim.impl"], split["sim.warp_step"], split["sim.warp_deterministic"]) == ("warp", "split", False)
    assert benchmark.parse_setting("warp:4/8")["sim.warp_step"] == "separate"
    fixed = benchmark.parse_setting("warp_split_fixed:4/8")  # the split step, the solver's iterations a fixed loop
    assert (fixed["sim.warp_step"], fixed["sim.warp_solver_loop"]) == ("split", "fixed")
    assert split["sim.warp_solver_loop"] == "conditional"
    assert config.resolve(overrides=fixed).sim.warp_solver_loop == "fixed"
    xla = benchmark.parse_setting("warp_xla:4/8")  # that, each Warp call recorded in XLA's graphs
    assert (xla["sim.warp_step"], xla["sim.warp_solver_loop"], xla["sim.warp_graph"]) == ("split", "fixed", "xla")
    assert {fixed["sim.warp_graph"], split["sim.warp_graph"]} == {"warp"}
    assert config.resolve(overrides=xla).sim.warp_graph == "xla"
    benchmark.check_settings(["warp_det:4/8", "warp_det:8/16", "4/8"])  # MJX-JAX beside either mode is fine
    cfg = config.resolve(overrides={"sim.warp_deterministic": True})
    assert cfg.sim.warp_deterministic is True
    with pytest.raises(config.ConfigError, match="sim.warp_deterministic"):
        config.resolve(overrides={"sim.warp_deterministic": "yes"})
