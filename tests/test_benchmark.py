"""The bench command runs at a tiny size on CPU and writes valid records (no timing asserted)."""

from __future__ import annotations

import json

from mjx_biped import cli

KEYS = {"date", "device", "jax", "mujoco", "body", "batch", "latency_ms", "individual_steps_per_s", "compile_s",
        "physics", "engine", "command"}


def test_bench_writes_valid_records(tmp_path, capsys):
    out = tmp_path / "bench.jsonl"
    assert cli.main(["bench", "--batches", "4", "--steps", "20", "--set", "sim.chunk_steps=10", "--out", str(out)]) == 0
    recs = [json.loads(line) for line in out.read_text().splitlines()]
    assert {r["engine"] for r in recs} == {"mjx", "native"}
    for r in recs:
        assert KEYS <= set(r) and r["batch"] == 4 and r["steps"] == 20 and r["body"] == "def"
        assert r["latency_ms"] > 0 and r["individual_steps_per_s"] > 0
        assert r["physics"]["iterations"] == 4
    assert "ms/step" in capsys.readouterr().out


def test_bench_rejects_bad_values(capsys):
    assert cli.main(["bench", "--batches", "0"]) == 2
    assert "--batches" in capsys.readouterr().err
    assert cli.main(["bench", "--bodies", "emu"]) == 2
    assert "body.morphology" in capsys.readouterr().err
