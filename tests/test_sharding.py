"""A sharded evolution gives the same results as an unsharded one: 4 CPU devices in one process, and
two processes joined by ``jax.distributed`` (the multi-host path, on localhost)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = """
import sys
from mjx_biped import runtime
runtime.configure(sys.argv[2])
import jax
from mjx_biped import config
from mjx_biped.evolution import experiment
over = {"runs": 3, "ga.population": 10, "ga.generations": 2, "sim.lifetime": 0.5, "sim.chunk_steps": 50,
        "body.morphology": "sq", "body.leg_gene": True,
        "ga.reevaluate_elites": True}  # every generation 30 worlds: one program to compile per device layout
experiment.evolve(config.resolve(overrides=over), sys.argv[1])
print("devices", jax.device_count(), flush=True)
sys.exit(runtime.leave_together(0))  # as the CLI ends: the processes leave JAX's runtime together
"""


def _env(devices: int, **extra: str) -> dict:
    env = dict(os.environ, **extra)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith("--xla_force_host_platform_device_count")]
    env["XLA_FLAGS"] = " ".join(flags + ([f"--xla_force_host_platform_device_count={devices}"] if devices > 1 else []))
    return env


def _run(out: Path, devices: int, cache: str) -> str:
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(out), cache], env=_env(devices), capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def _cache() -> str:
    return os.environ.get("MJX_BIPED_CACHE") or str(Path(__file__).resolve().parents[1] / ".jax_cache")


@pytest.fixture(scope="module")
def one_device(tmp_path_factory) -> tuple[Path, str]:
    """The unsharded reference run: its directory and output."""
    out = tmp_path_factory.mktemp("sharding") / "one"
    stdout = _run(out, 1, _cache())
    assert "devices 1" in stdout and "sharded over" not in stdout
    return out, stdout


def _same_evolution(a_dir: Path, b_dir: Path) -> None:
    for r in range(3):
        a, b = (np.load(d / f"run_{r:03d}" / "population.npz") for d in (a_dir, b_dir))
        # 30 worlds do not divide 4 devices: the batch is padded to 32 and the padding dropped.
        assert np.array_equal(a["genomes"], b["genomes"]) and np.array_equal(a["body"], b["body"])
        assert np.allclose(a["fitness"], b["fitness"], rtol=1e-4, atol=1e-4)


@pytest.mark.slow
def test_sharded_evolution_equals_unsharded(tmp_path, one_device):
    four = _run(tmp_path / "four", 4, _cache())
    assert "devices 4" in four and "sharded over 4 devices" in four
    _same_evolution(one_device[0], tmp_path / "four")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _joined(script: str, devices: int, argv) -> list[subprocess.Popen]:
    """Two processes of ``devices`` CPU devices each running ``script`` (process i with arguments ``argv(i)``),
    joined by JAX's distributed runtime through the MJX_BIPED_* variables on a free localhost port."""
    coordinator = f"127.0.0.1:{_free_port()}"
    return [subprocess.Popen([sys.executable, "-c", script, *argv(i)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=_env(devices, MJX_BIPED_COORDINATOR=coordinator,
                                                 MJX_BIPED_NUM_PROCESSES="2", MJX_BIPED_PROCESS_ID=str(i)))
            for i in range(2)]


def _outputs(procs: list[subprocess.Popen], timeout: float) -> list[tuple[str, str]]:
    """Each process's (stdout, stderr), every pipe drained at once: a process blocked on a full pipe (JAX's and
    XLA's warnings under load) would never reach the end, and its peer would wait for it at a barrier."""
    from concurrent.futures import ThreadPoolExecutor

    try:
        with ThreadPoolExecutor(len(procs)) as pool:
            return list(pool.map(lambda p: p.communicate(timeout=timeout), procs))
    finally:
        for p in procs:
            p.kill()


@pytest.mark.slow
def test_two_processes_equal_one(tmp_path, one_device):
    """Two processes of 2 CPU devices each, joined by JAX's distributed runtime (CPU collectives: gloo)
    through the MJX_BIPED_* variables of docs/multi-host.md, evolve what one process does; only process 0 writes."""
    outs = [tmp_path / "p0", tmp_path / "p1"]  # a shared --out in real use; apart here to see who writes
    procs = _joined(SCRIPT, 2, lambda i: (str(outs[i]), _cache()))
    done = _outputs(procs, 900)
    for p, (stdout, stderr) in zip(procs, done):
        assert p.returncode == 0, stderr[-3000:]
        assert "devices 4" in stdout
    assert "sharded over 4 devices" in done[0][0]
    assert "best" not in done[1][0]  # progress is printed by process 0 only
    assert not outs[1].exists(), sorted(str(f) for f in outs[1].rglob("*"))
    _same_evolution(one_device[0], outs[0])


@pytest.mark.parametrize("env, message", [
    ({"MJX_BIPED_NUM_PROCESSES": "2"}, "MJX_BIPED_COORDINATOR is not set, but MJX_BIPED_NUM_PROCESSES is"),
    ({"MJX_BIPED_COORDINATOR": "h:1", "MJX_BIPED_NUM_PROCESSES": "2"}, "MJX_BIPED_PROCESS_ID is not set"),
    ({"MJX_BIPED_COORDINATOR": "h:1", "MJX_BIPED_NUM_PROCESSES": "two", "MJX_BIPED_PROCESS_ID": "0"},
     "MJX_BIPED_NUM_PROCESSES=two: not an integer"),
    ({"MJX_BIPED_COORDINATOR": "h:1", "MJX_BIPED_NUM_PROCESSES": "0", "MJX_BIPED_PROCESS_ID": "0"},
     "MJX_BIPED_NUM_PROCESSES=0: out of range [1, inf)"),
    ({"MJX_BIPED_COORDINATOR": "h:1", "MJX_BIPED_NUM_PROCESSES": "2", "MJX_BIPED_PROCESS_ID": "2"},
     "MJX_BIPED_PROCESS_ID=2: out of range [0, 2)"),
    ({"MJX_BIPED_COORDINATOR": "h:1", "MJX_BIPED_NUM_PROCESSES": "2", "MJX_BIPED_PROCESS_ID": "-1"},
     "MJX_BIPED_PROCESS_ID=-1: out of range [0, 2)"),
    ({"MJX_BIPED_COORDINATOR": "host", "MJX_BIPED_NUM_PROCESSES": "2", "MJX_BIPED_PROCESS_ID": "0"},
     "MJX_BIPED_COORDINATOR=host: not host:port"),
    ({"MJX_BIPED_COORDINATOR": "h:70000", "MJX_BIPED_NUM_PROCESSES": "2", "MJX_BIPED_PROCESS_ID": "0"},
     "MJX_BIPED_COORDINATOR=h:70000: not host:port with a port in 1-65535"),
    ({"MJX_BIPED_CONNECT_TIMEOUT": "soon"}, "MJX_BIPED_CONNECT_TIMEOUT=soon: not a number of seconds in (0, inf)"),
    ({"MJX_BIPED_CONNECT_TIMEOUT": "0"}, "MJX_BIPED_CONNECT_TIMEOUT=0: not a number"),
])
def test_multihost_variables_refused_before_anything_starts(tmp_path, monkeypatch, capsys, env, message):
    """One line naming the variable, exit code 2, before the command does anything (nothing is written)."""
    from mjx_biped import cli

    for k, v in env.items():
        monkeypatch.setenv(k, v)
    out = tmp_path / "never"
    assert cli.main(["evolve", "configs/quick.toml", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.parametrize("present", [0, 1])
def test_a_process_whose_partner_never_comes_says_so_and_gives_up(tmp_path, present):
    """Only process ``present`` of two is started (on localhost): it says at once whom it waits for, then
    gives up after MJX_BIPED_CONNECT_TIMEOUT with one line and exit code 2, having written no results."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "mjx_biped.cli", "evolve", "configs/quick.toml", "--out", str(out),
           "--set", "ga.generations=1"]
    env = _env(1, MJX_BIPED_COORDINATOR=f"127.0.0.1:{_free_port()}", MJX_BIPED_NUM_PROCESSES="2",
               MJX_BIPED_PROCESS_ID=str(present), MJX_BIPED_CONNECT_TIMEOUT="4")
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("mjx-biped:")]
    assert r.returncode == 2, r.stderr[-2000:]
    assert f"process {present} of 2: joining the coordinator at 127.0.0.1:" in lines[0]
    assert "waiting for all 2 processes (at most 4 s, MJX_BIPED_CONNECT_TIMEOUT)" in lines[0]
    assert "error: " in lines[-1] and "within 4 s" in lines[-1], r.stderr[-2000:]
    assert "Check failure" not in r.stderr  # JAX's own deadline (a C++ abort) never fires first
    assert not (out / "checkpoint.npz").exists()


LATE = """
import sys, time
from mjx_biped import runtime
runtime.configure(sys.argv[1])
import jax
if jax.process_index() == 1:
    time.sleep(60)  # a peer that does not finish in time
print("done", flush=True)
sys.exit(runtime.leave_together(0, timeout_s=3))
"""


def test_a_peer_that_does_not_finish_in_time_is_said_and_the_finished_process_ends_cleanly(tmp_path):
    """Process 0 finished while process 1 is still busy: it waits at the finishing barrier at most its timeout, then
    says so in one line and ends with its own exit code (0), not with JAX's shutdown abort (SIGABRT, -6)."""
    procs = _joined(LATE, 1, lambda i: (_cache(),))
    try:
        out, err = procs[0].communicate(timeout=120)
    finally:
        for p in procs:
            p.kill()
    assert procs[0].returncode == 0, err[-3000:]
    assert "done" in out
    assert "mjx-biped: process 0 of 2: not every process finished within 3 s" in err, err[-3000:]


LAGGING = """
import sys, time
from mjx_biped import runtime
runtime.configure(sys.argv[1])
import jax, numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec
if jax.process_index() == 1:
    time.sleep(40)  # a peer late by more than gloo's 30 s at the run's first collective
sh = NamedSharding(Mesh(np.array(jax.devices()), ("w",)), PartitionSpec("w"))
x = np.arange(8.0, dtype=np.float32)
y = multihost_utils.process_allgather(jax.make_array_from_callback(x.shape, sh, lambda i: x[i]), tiled=True)
print("gathered", int(y.sum()), flush=True)
sys.exit(runtime.leave_together(0))
"""


@pytest.mark.slow
def test_a_peer_late_at_the_first_collective_is_waited_for():
    """Two processes of 2 CPU devices each; process 1 comes to their first collective 40 s after process 0 (on a
    loaded machine, a slower compile or generation). Without the context that runtime.open_collectives opens
    when they join, gloo gives up after 30 s (GetKeyValue DEADLINE_EXCEEDED) and both processes fail."""
    procs = _joined(LAGGING, 2, lambda i: (_cache(),))
    done = _outputs(procs, 300)
    for p, (stdout, stderr) in zip(procs, done):
        assert p.returncode == 0, stderr[-3000:]
        assert "gathered 28" in stdout  # 0 + 1 + ... + 7, gathered whole on both
