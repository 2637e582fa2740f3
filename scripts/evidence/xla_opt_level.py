"""What LLVM's optimisation level and XLA's CPU compile flags cost and save on the test suite's tiny evolution
(tests/conftest.py's choice).

The conftest TINY shape's Evaluator (2 runs x 10 walkers, 1 s), built in a fresh compile cache and called three
times, at ``--xla_backend_optimization_level=LEVEL`` (``default``: XLA's own) with any further XLA FLAGs. Prints
XLA's own compile time (jax.monitoring's backend_compile_duration), the first call (trace, build and run), the
next two (run), and the fitness sum (whether the flags change the numbers). results/cpu/test-suite-times.md
(2026-12-24, 2026-12-25 session 29) has the figures and what the whole suite did.

    python scripts/evidence/xla_opt_level.py 0|1|default [FLAG ...]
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
for flag in sys.argv[2:]:
    runtime.add_xla_flag(flag)
runtime.configure(tempfile.mkdtemp())

import jax  # noqa: E402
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
built = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, seconds, **_: built.append(seconds) if event == "/jax/core/compile/backend_compile_duration" else None)
times = []
for _ in range(3):
    t = time.perf_counter()
    out = ev([g], [None])[0]
    times.append(time.perf_counter() - t)
print(f"level {level} {' '.join(sys.argv[2:])}: XLA compile {sum(built):.1f} s, first {times[0]:.1f} s, then "
      f"{times[1]:.2f} / {times[2]:.2f} s, fitness sum {float(jnp.sum(out.fitness)):.6f}")
