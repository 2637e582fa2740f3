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
from mjx_biped.storage import runs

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


def test_a_stall_ends_with_the_command_that_continues_asked_when_it_comes(monkeypatch, capsys):
    ended, state = [], {"written": False}
    monkeypatch.setattr(watchdog, "_exit_stalled", lambda message, command: ended.append((message, command)))
    hint = lambda: "mjx-biped resume runs/x" if state["written"] else "mjx-biped evolve c.toml --out runs/x"
    dog = watchdog.Watchdog(0.3, describe=lambda: "generation 1 of x", idle_window_s=0.3, poll_s=0.05,
                            continue_with=hint)
    state["written"] = True  # the run writes its config.json after the watchdog is armed
    with dog:
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end and not ended:
            time.sleep(0.05)
    assert ended and "generation 1 of x" in ended[0][0] and ended[0][1] == "mjx-biped resume runs/x"
    monkeypatch.undo()
    monkeypatch.setattr(watchdog.os, "_exit", lambda code: ended.append(code))
    watchdog._exit_stalled("no progress for 9 s", "mjx-biped resume runs/x")
    watchdog._exit_stalled("no progress for 9 s")
    err = capsys.readouterr().err
    assert ended[-2:] == [watchdog.EXIT_STALLED] * 2
    assert "The last checkpoint is intact: continue with: mjx-biped resume runs/x.\n" in err
    assert "with\n  --resume added; mjx-biped resume DIR as it was" in err  # no command given: how to make it


def test_the_limit_grows_with_the_last_generation():
    dog = watchdog.Watchdog(1.0, describe=str, factor=10.0)
    dog._last -= 0.5  # a generation that took 0.5 s
    dog.progress()
    assert 4.9 < dog.limit_s() < 5.5


_HANG = """
import json, sys, threading
from mjx_biped import cli
from mjx_biped.evolution import evaluator
real = evaluator.Evaluator.__call__
calls = []
def wedged(self, *a, **k):  # generation 2 never returns and uses no CPU: a deadlock, injected
    calls.append(1)
    if len(calls) == 3:
        threading.Event().wait()
    return real(self, *a, **k)
evaluator.Evaluator.__call__ = wedged
sys.exit(cli.main(["evolve", "configs/quick.toml", "--out", sys.argv[1], "--stall-minutes", "0.034"]
                  + [a for k, v in {overrides!r}.items() for a in ("--set", f"{{k}}={{json.dumps(v)}}")]))
"""


@pytest.mark.slow
def test_a_wedged_generation_ends_the_run_then_resume_finishes_it(tmp_path):
    out = tmp_path / "exp"
    cache = os.environ.get("MJX_BIPED_CACHE") or str(ROOT / ".jax_cache")
    script = _HANG.format(overrides={**TINY, "seed": 5})
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True, text=True,
                       timeout=600, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), "MJX_BIPED_CACHE": cache})
    assert r.returncode == watchdog.EXIT_STALLED, r.stderr[-3000:]
    assert "no progress" in r.stderr and "generation 2 of tiny" in r.stderr
    # the command that continues, exactly (the CLI's, asked when the stall came: config.json is written by then)
    assert f"The last checkpoint is intact: continue with: mjx-biped resume {out}." in r.stderr
    assert f"{out / 'checkpoint.npz'} at generation 1" in r.stderr
    assert "gen    1/3" in r.stdout and "gen    2/3" not in r.stdout
    cfg = runs.read_config(out)
    assert cfg.seed == 5 and cfg.ga.population == 10
    saved, state, curves, _ = checkpoint.load_checkpoint(out / "checkpoint.npz", cfg)
    assert int(state.generation) == 1 and curves.shape[0] == 2
    assert time.monotonic() - t0 < 300
    experiment.evolve(cfg, out, resume=True, log=lambda s: None)  # resumption is bit-exact (test_experiment)
    assert json.loads((out / "summary.json").read_text())["complete"]
    assert np.load(out / "run_000" / "population.npz")["genomes"].shape == (10, 114)
