"""Issue 13: a run that stops making progress ends with a clear message; its checkpoint is intact."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import TINY
from mjx_biped.evolution import checkpoint, experiment, watchdog
from mjx_biped import config

ROOT = Path(__file__).resolve().parents[1]


def _watch(seconds, busy: bool, **kw):
    """Run a Watchdog for ``seconds`` of no progress, the main thread sleeping or burning CPU."""
    fired = []
    with watchdog.Watchdog(describe=lambda: "generation 7 of x", on_stall=fired.append, poll_s=0.1, **kw):
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end and not fired:
            if busy:
                sum(i * i for i in range(10_000))
            else:
                time.sleep(0.05)
    return fired


def test_idle_stall_fires_with_the_generation_in_the_message():
    fired = _watch(3.0, busy=False, timeout_s=0.5, idle_window_s=0.5)
    assert fired and "no progress" in fired[0] and "generation 7 of x" in fired[0] and "0 % CPU" in fired[0]


def test_a_busy_cpu_is_not_a_stall_unless_idleness_is_not_required():
    assert not _watch(2.0, busy=True, timeout_s=0.5, idle_window_s=0.5)
    assert _watch(2.0, busy=True, timeout_s=0.5, idle_window_s=0.5, require_idle=False)


def test_the_limit_grows_with_the_last_generation():
    dog = watchdog.Watchdog(1.0, describe=str, factor=10.0)
    dog._last -= 0.5  # a generation that took 0.5 s
    dog.progress()
    assert 4.9 < dog.limit_s() < 5.5


_HANG = """
import sys, threading
from mjx_biped import runtime
runtime.configure(sys.argv[2])
from mjx_biped import config
from mjx_biped.evolution import evaluator, experiment
from mjx_biped.storage import store
cfg = config.resolve(overrides={overrides!r})
real = evaluator.Evaluator.__call__
calls = []
def wedged(self, *a, **k):  # generation 2 never returns and uses no CPU: a deadlock, injected
    calls.append(1)
    if len(calls) == 3:
        threading.Event().wait()
    return real(self, *a, **k)
evaluator.Evaluator.__call__ = wedged
experiment.evolve(cfg, sys.argv[1], stall_timeout=2.0)
"""


@pytest.mark.slow
def test_a_wedged_generation_ends_the_run_then_resume_finishes_it(tmp_path):
    out = tmp_path / "exp"
    cache = os.environ.get("MJX_BIPED_CACHE") or str(ROOT / ".jax_cache")
    cfg = config.resolve(overrides={**TINY, "seed": 5})
    script = _HANG.format(overrides={**TINY, "seed": 5})
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", script, str(out), cache], capture_output=True, text=True,
                       timeout=600, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == watchdog.EXIT_STALLED, r.stderr[-3000:]
    assert "no progress" in r.stderr and "generation 2 of tiny" in r.stderr
    assert "with\n  --resume added; mjx-biped resume DIR as it was" in r.stderr  # resume takes no --resume
    assert f"{out / 'checkpoint.npz'} at generation 1" in r.stderr
    assert "gen    1/3" in r.stdout and "gen    2/3" not in r.stdout
    saved, state, curves, _ = checkpoint.load_checkpoint(out / "checkpoint.npz", cfg)
    assert int(state.generation) == 1 and curves.shape[0] == 2
    assert time.monotonic() - t0 < 300
    experiment.evolve(cfg, out, resume=True, log=lambda s: None)  # resumption is bit-exact (test_experiment)
    assert json.loads((out / "summary.json").read_text())["complete"]
    assert np.load(out / "run_000" / "population.npz")["genomes"].shape == (10, 114)
