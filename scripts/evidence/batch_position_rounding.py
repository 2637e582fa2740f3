"""Does a world's result depend on its position in the batch? (XLA:CPU rounding; issue 3 note.)

Evaluates the same 20 sq genomes (1 s) alone as a 20-world batch, and twice within one 40-world batch,
and prints the largest fitness differences.
Usage: python scripts/evidence/batch_position_rounding.py
"""

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
from mjx_biped import runtime  # noqa: E402

runtime.configure()
from conftest import TINY, random_genomes  # noqa: E402
from mjx_biped import config  # noqa: E402
from mjx_biped.evolution import evaluator  # noqa: E402

a = config.resolve(overrides={**TINY, "body.morphology": "sq"})
ev20 = evaluator.Evaluator([a], per_world_fields=True)
ev40 = evaluator.Evaluator([a, a])
g = jnp.asarray(random_genomes(np.random.default_rng(0), (2, 10)))
b = np.ones((2, 10, 2), np.float32)
o20 = ev20([g], [b])[0]
o40 = ev40([g, g], [b, b])
print("max |fitness(20-world batch) - fitness(first half of 40)|:", float(np.abs(o20.fitness - o40[0].fitness).max()))
print("max |fitness(first half of 40) - fitness(second half of 40)|:", float(np.abs(o40[0].fitness - o40[1].fitness).max()))
