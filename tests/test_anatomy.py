"""bench-anatomy (issue 46) on the CPU at tiny sizes: the trace parser on a known trace, the bare step against
native MuJoCo, pure Warp, the census's counts, and the Warp levers' validation (no timing asserted)."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from conftest import TINY, random_genomes
from mjx_biped import cli, config, genotype
from mjx_biped.outputs import anatomy
from mjx_biped.physics import backend, model, rollout

warp = pytest.importorskip("warp", reason="warp-lang is part of the test extra (pyproject.toml)")


def _trace(path, steps: int = 2, stream: str = "Stream #14(Compute)"):
    """A GPU trace of ``steps`` steps, each 3 Warp kernels and 2 XLA kernels (a select fusion, a copy) on one
    stream, then 10 us idle; beside them XLA's op line on the device (ignored) and the host's events (a launch per
    kernel, a sync in each idle gap)."""
    ev = [{"ph": "M", "pid": 1, "name": "process_name", "args": {"name": "/device:GPU:0"}},
          {"ph": "M", "pid": 1, "tid": 7, "name": "thread_name", "args": {"name": stream}},
          {"ph": "M", "pid": 1, "tid": 8, "name": "thread_name", "args": {"name": "XLA Ops"}},
          {"ph": "M", "pid": 2, "name": "process_name", "args": {"name": "/host:CPU"}},
          {"ph": "M", "pid": 2, "tid": 1, "name": "thread_name", "args": {"name": "python"}}]
    t = 0.0
    for _ in range(steps):
        for name, dur in (("kinematics_0_a1b2_cuda_kernel_forward", 4.0), ("_efc_contact_c3_cuda_kernel_forward", 6.0),
                          ("solve_9f_cuda_kernel_forward", 10.0), ("loop_select_fusion_3", 2.0), ("copy_fusion_1", 3.0)):
            ev.append({"ph": "X", "pid": 1, "tid": 7, "ts": t, "dur": dur, "name": name})
            ev.append({"ph": "X", "pid": 1, "tid": 8, "ts": t, "dur": dur, "name": name.upper()})
            ev.append({"ph": "X", "pid": 2, "tid": 1, "ts": t, "dur": 1.0, "name": "cuLaunchKernel"})
            t += dur
        # the host in the idle gap: a sync of 5 us within the 10 us (the one after the last step is no gap)
        ev.append({"ph": "X", "pid": 2, "tid": 1, "ts": t + 2.0, "dur": 5.0, "name": "cuStreamSynchronize"})
        t += 10.0
    with gzip.open(path, "wt") as f:
        json.dump({"displayTimeUnit": "ns", "traceEvents": ev}, f)


@pytest.mark.parametrize("stream", ["Stream #14(Compute)", "cuda stream 7"])
def test_trace_parser_counts_a_known_traces_kernels(tmp_path, stream):
    """The device's stream line is found by its name, or as the one device line that is not a derived one."""
    d = tmp_path / "plugins" / "profile" / "run"
    d.mkdir(parents=True)
    _trace(d / "host.trace.json.gz", stream=stream)
    s = anatomy.parse_trace(tmp_path, n_steps=2)
    assert s["device_lines"] == sorted([stream, "XLA Ops"])
    assert s["source"] == "gpu" and s["kernels"] == 10 and s["kernels_per_step"] == 5
    assert s["warp_per_step"] == 3 and s["xla_per_step"] == 2
    assert s["per_step_by_kind"] == {"copy": 1, "select": 1, "warp": 3}
    assert s["kernel_us_per_step"] == 25 and s["busy_us_per_step"] == 25
    assert s["span_us_per_step"] == (25 + 10 + 25) / 2 and s["idle_us_per_step"] == 5
    assert s["gaps_over_5us_per_step"] == 0.5 and s["top_kernels"][0]["name"] == "solve_9f_cuda_kernel_forward"
    assert s["kernel_us_per_step_by_kind"]["warp"] == 20
    # the one gap (between the steps) sits after the copy and before the next step's first Warp kernel, the host in a sync
    assert s["gaps_by_neighbours"] == [{"after": "copy_fusion_1", "before": "kinematics_0_a1b2_cuda_kernel_forward",
                                        "per_step": 0.5, "idle_us_per_step": 5.0}]
    assert s["host_during_gaps"] == [{"name": "cuStreamSynchronize", "us_per_step": 2.5}]
    # the same through scripts/parse_trace.py, on the directory as gpu_run.sh anatomy's tar holds it
    script = Path(__file__).resolve().parents[1] / "scripts" / "parse_trace.py"
    r = subprocess.run([sys.executable, str(script), str(tmp_path), "--steps", "2"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["warp_per_step"] == 3
    assert [anatomy.kind(n) for n in ("memcpy DtoD", "input_reduce_fusion", "loop_fusion_2", "wrapped_add")] == \
        ["memcpy", "reduce", "fusion", "other"]


@pytest.fixture(scope="module")
def jax_cfg():
    return config.resolve(overrides={**TINY, "sim.impl": "jax"})


@pytest.mark.slow
def test_bare_step_is_mjx_step_of_the_projects_model(jax_cfg):
    """The bare step steps the project's own built model, controls zero: native MuJoCo (float64) agrees."""
    n = 12
    qpos, qvel, over = anatomy.bare_program(jax_cfg, 2, n)()
    m, _ = model.build(jax_cfg)
    d = mujoco.MjData(m)
    for _ in range(n):
        mujoco.mj_step(m, d)
    assert not bool(over) and np.asarray(qpos).shape == (2, m.nq)
    np.testing.assert_array_equal(np.asarray(qpos)[0], np.asarray(qpos)[1])
    assert np.abs(np.asarray(qpos)[0] - d.qpos).max() < 1e-4
    assert np.abs(np.asarray(qpos)[0] - m.qpos0).max() > 1e-3  # it moved: the comparison is not vacuous


@pytest.mark.slow
def test_warp_anatomy_parts_write_records(tmp_path, capsys):
    """bare, warp, census and profile on MJX-Warp (Warp's CPU backend) at 3 worlds: valid records; the bare
    step on Warp ends where it ends on MJX-JAX; the census's counts are consistent; the trace parses."""
    out = tmp_path / "anatomy.jsonl"
    argv = ["bench-anatomy", "--parts", "bare", "position", "warp", "census", "profile", "--batches", "3", "--steps", "25",
            "--set", "sim.impl=warp", "--set", "sim.chunk_steps=25", "--trace-dir", str(tmp_path / "trace"),
            "--out", str(out)]
    assert cli.main(argv) == 0
    recs = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["engine"] for r in recs] == ["mjx-bare", "mjx-bare-position", "warp-raw", "census", "profile-rollout",
                                           "profile-bare"]
    for r in recs:
        assert {"date", "device", "jax", "mujoco", "warp", "command", "body", "batch", "steps", "physics"} <= set(r)
        assert r["batch"] == 3 and r["body"] == "sq" and r["command"].startswith("mjx-biped")
    bare, pos, raw, cen, prof, _ = recs
    m, _ = model.build(config.resolve(overrides={"body.morphology": "sq"}))
    cap = list(backend.warp_capacity(m))
    assert bare["latency_ms"] > 0 and bare["finite"] and bare["warp_capacity"] == cap and pos["finite"]
    assert raw["qpos_finite"] and not raw["overflow"] and raw["launches_per_step"]["launch"] > 20
    assert raw["latency_ms_calls"] > 0 and raw["warp_capacity"] == cap
    top = cen["iterations"]
    assert sum(cen["niter_step_max_hist"]) == 25 and sum(cen["niter_world_hist"]) == 3 * 25
    assert 0 <= cen["niter_max"] <= top and not cen["overflow"] and cen["warp_capacity"] == cap
    assert 0 < cen["nefc_max"] <= cap[1] and cen["tight_capacity"][1] >= cen["nefc_max"]
    assert prof["source"] == "cpu" and prof["kernels"] > 0 and (tmp_path / "trace" / "sq-3" / "rollout").is_dir()
    printed = capsys.readouterr().out
    assert "solver iterations" in printed and "kernels/step" in printed and "launches/step" in printed
    # the same bare step on MJX-JAX: Warp's float rounding apart, the same end state
    sq_jax = config.resolve(overrides={"body.morphology": "sq", "sim.impl": "jax"})
    sq_warp = config.resolve(overrides={"body.morphology": "sq", "sim.impl": "warp"})
    q_j = np.asarray(anatomy.bare_program(sq_jax, 3, 25)()[0])
    q_w = np.asarray(anatomy.bare_program(sq_warp, 3, 25)()[0])
    assert np.abs(q_j - q_w).max() < 1e-3


def test_warp_levers_reach_the_model_and_data_and_defaults_stay(built):
    m, _ = built
    assert int(backend.put_model(m, "warp").opt._impl.graph_mode) == int(warp.JaxCallableGraphMode.JAX)  # MJX's CPU default
    mx = backend.put_model(m, "warp", graph="WARP_STAGED_EX")
    assert mx.opt._impl.graph_mode == warp.JaxCallableGraphMode.WARP_STAGED_EX
    with pytest.raises(config.ConfigError, match="needs sim.impl = 'warp'"):
        backend.put_model(m, "jax", graph="WARP")
    with pytest.raises(config.ConfigError, match="not one of NONE, JAX, WARP"):
        backend.check_graph("CUDA")
    phys = backend.Physics(impl="warp", fused=False, slip=True)
    d0 = backend.make_data(m)
    ncon, nefc = backend.warp_capacity(m)
    d = phys.data_batcher(m)(d0, 3)
    assert (d._impl.naconmax, d._impl.njmax) == (3 * ncon, nefc)  # the runs' buffers, unchanged
    d = phys.data_batcher(m, (5, 9))(d0, 3)
    assert (d._impl.naconmax, d._impl.njmax) == (15, 9)
    with pytest.raises(config.ConfigError, match=">= 1"):
        backend.check_capacity((0, 9))


@pytest.mark.parametrize("argv, needle", [
    (["bench", "--warp-graph", "CUDA"], "argument --warp-graph: warp graph mode: 'CUDA' is not one of"),
    (["bench", "--warp-capacity", "24"], "argument --warp-capacity: '24': expected CONTACTS/ROWS"),
    (["bench", "--warp-capacity", "0/40"], "argument --warp-capacity: warp capacity: contacts and constraint rows"),
    (["bench", "--unroll", "0"], "argument --unroll: 0 is out of range [1, 64]"),
    (["bench", "--unroll", "4", "65"], "argument --unroll: 65 is out of range [1, 64]"),
    # an episode's steps at most the longest lifetime at the shortest timestep (it was an OverflowError traceback)
    (["bench", "--steps", "1000000000000"], "argument --steps: 1000000000000 is out of range [1, 1200000] (the longest"),
    (["bench-anatomy", "--steps", "1200001"], "argument --steps: 1200001 is out of range [1, 1200000]"),
    (["evaluate", "x", "--trials", "1000000000"], "argument --trials: 1000000000 is out of range [2, 1000000]"),
    (["bench-anatomy", "--parts", "all"], "argument --parts: invalid choice: 'all'"),
    (["bench-anatomy", "--warp-graph", "WARP", "WARP"], "unrecognized arguments: WARP"),
])
def test_anatomy_and_bench_flags_are_refused_by_the_parser(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_bench_anatomy_refuses_before_compute(capsys, monkeypatch):
    from mjx_biped import runtime

    monkeypatch.setattr(runtime, "configure", lambda *a, **k: (_ for _ in ()).throw(AssertionError("compute")))
    assert cli.main(["bench-anatomy", "--warp-graph", "WARP", "--set", "sim.impl=jax"]) == 2
    assert "needs sim.impl = 'warp'" in capsys.readouterr().err
    assert cli.main(["bench", "--warp-graph", "WARP", "--set", "sim.impl=jax", "--batches", "2"]) == 2
    assert "needs sim.impl = 'warp'" in capsys.readouterr().err
    assert cli.ANATOMY_PARTS == anatomy.PARTS  # the parser names the parts without importing JAX


def test_bench_with_warp_levers_records_them(tmp_path):
    """bench --warp-graph (two modes, one record each) and --warp-capacity, on MJX-Warp at 2 worlds."""
    out = tmp_path / "b.jsonl"
    assert cli.main(["bench", "--bodies", "def", "--batches", "2", "--steps", "10", "--no-native", "--set", "sim.impl=warp",
                     "--set", "sim.chunk_steps=10", "--warp-graph", "JAX", "NONE", "--warp-capacity", "30/40",
                     "--unroll", "2", "--out", str(out)]) == 0
    recs = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["warp_graph"] for r in recs] == ["JAX", "NONE"] and all(r["warp_capacity"] == [30, 40] for r in recs)
    assert all(r["unroll"] == 2 for r in recs)


def test_scan_unroll_is_speed_only():
    """bench --unroll reaches the episode's scan and changes nothing else in the program: the traced programs at
    unroll 1 and 2 differ only in the scan's unroll (XLA's scan then runs the same steps in the same order)."""
    cfg = config.resolve(overrides={"body.morphology": "def", "sim.chunk_steps": 3})
    m, idx = model.build(cfg)
    mx, d0 = mjx.put_model(m), mjx.make_data(m)
    w = genotype.weights(jnp.asarray(random_genomes(np.random.default_rng(0), (2,))), genotype.Layout())
    text = {u: str(rollout.make_evaluate(cfg, idx, early_exit=False, n_steps=7, unroll=u).trace(mx, d0, w).jaxpr)
            for u in (1, 2)}
    assert "unroll=2" in text[2] and "unroll=2" not in text[1]
    assert text[2].replace("unroll=2", "unroll=1") == text[1]


def test_testspeed_part_is_gpu_only_and_mujocos_benchmarks_take_what_it_passes():
    """On the CPU the part says it needs CUDA; the testspeed functions and flags it calls exist as it calls them."""
    import inspect

    from absl import flags
    from mujoco.mjx.warp import testspeed

    cfg = config.resolve(overrides={**TINY, "sim.impl": "warp"})
    rec = anatomy.bench_testspeed(cfg, 3, 5)
    assert rec["note"].endswith("GPU only") and rec["warp_capacity"] == list(backend.warp_capacity(model.build(cfg)[0]))
    assert "GPU only" in anatomy.summary({**rec, "body": "def"})
    assert list(inspect.signature(testspeed.benchmark_raw_warp).parameters)[:5] == \
        ["m", "nstep", "nenv", "unroll_steps", "function"]
    assert list(inspect.signature(testspeed.benchmark).parameters)[:6] == \
        ["m", "mx", "step_fn", "nstep", "nenv", "unroll_steps"]
    assert {"naconmax", "njmax"} <= set(flags.FLAGS)
