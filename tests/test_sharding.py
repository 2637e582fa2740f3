"""A sharded evolution (4 CPU devices) gives the same results as an unsharded one."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

SCRIPT = """
import sys
from mjx_biped import runtime
runtime.configure(sys.argv[2])
import jax
from mjx_biped import config, experiment
over = {"runs": 3, "ga.population": 10, "ga.generations": 2, "sim.lifetime": 0.5, "sim.chunk_steps": 50,
        "body.morphology": "sq", "body.leg_gene": True}
experiment.evolve(config.resolve(overrides=over), sys.argv[1])
print("devices", jax.device_count())
"""


def _run(out: Path, devices: int, cache: str) -> str:
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}" if devices > 1 else ""
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(out), cache], env=env, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_sharded_evolution_equals_unsharded(tmp_path):
    cache = os.environ.get("MJX_BIPED_CACHE") or str(Path(__file__).resolve().parents[1] / ".jax_cache")
    one = _run(tmp_path / "one", 1, cache)
    four = _run(tmp_path / "four", 4, cache)
    assert "devices 1" in one and "devices 4" in four
    assert "sharded over 4 devices" in four and "sharded over" not in one
    for r in range(3):
        a, b = (np.load(tmp_path / d / f"run_{r:03d}" / "population.npz") for d in ("one", "four"))
        # 30 worlds do not divide 4 devices: the batch is padded to 32 and the padding dropped.
        assert np.array_equal(a["genomes"], b["genomes"]) and np.array_equal(a["body"], b["body"])
        assert np.allclose(a["fitness"], b["fitness"], rtol=1e-4, atol=1e-4)
