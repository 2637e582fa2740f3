"""What LLVM's optimisation level costs and saves on the test suite's tiny evolution (tests/conftest.py's choice).

The conftest TINY shape's Evaluator (2 runs x 10 walkers, 1 s), built in a fresh compile cache and called three
times, at ``--xla_backend_optimization_level=LEVEL`` (``default``: XLA's own). Prints the first call (build and run)
and the next two (run). results/cpu/test-suite-times.md (2026-12-24) has the figures and what the whole suite did.

    python scripts/evidence/xla_opt_level.py 0|1|default
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from mjx_biped import runtime  # noqa: E402

level = sys.argv[1] if len(sys.argv) > 1 else "0"
if level != "default":
    runtime.add_xla_flag(f"--xla_backend_optimization_level={level}")
runtime.configure(tempfile.mkdtemp())

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mjx_biped import config, genotype  # noqa: E402
from mjx_biped.evolution import evaluator  # noqa: E402

# tests/conftest.py's TINY, written out: importing conftest would set its own level first
TINY = {"runs": 2, "ga.population": 10, "ga.generations": 3, "sim.lifetime": 1.0, "sim.chunk_steps": 50,
        "checkpoint_every": 1, "condition": "tiny", "ga.reevaluate_elites": True}
cfg = config.resolve(overrides=TINY)
ev = evaluator.make_evaluator(cfg)
g = jnp.asarray(genotype.random_genomes(np.random.default_rng(0), (cfg.runs, cfg.ga.population), genotype.Layout(), 0.03))
times = []
for _ in range(3):
    t = time.perf_counter()
    ev([g], [None])
    times.append(time.perf_counter() - t)
print(f"level {level}: first {times[0]:.1f} s, then {times[1]:.2f} / {times[2]:.2f} s")
