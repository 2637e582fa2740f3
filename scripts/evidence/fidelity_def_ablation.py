"""Which physics choice moves def's replay: 8 walkers of the original's def lineages (3 and 4), one choice at a time.

    python scripts/evidence/fidelity_def_ablation.py > results/fidelity/def-ablation.txt

Native MuJoCo, 60 s, the walkers of ``tests/data/fidelity/lineages_def.npz`` at rows 40, 41, 42, 60, 61, 80, 100,
120; per set of overrides: their fitness, how many keep >= 75 % of the original's distance, and the median of
fitness / original fitness.
"""

from __future__ import annotations

import datetime
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from mjx_biped import config  # noqa: E402
from mjx_biped.physics import model, native  # noqa: E402

ROWS = [40, 41, 42, 60, 61, 80, 100, 120]
GEOM = {"body.start_height": "literal", "body.leg_geometry": "code"}
FAITHFUL = {**GEOM, "body.welds": "ode", "sim.dampers": "solver", "body.joint_compliance": "ode_each"}
SETS = {"default": {}, "geom": GEOM, "welds": {"body.welds": "ode"}, "dampers": {"sim.dampers": "solver"},
        "each": {"body.joint_compliance": "ode_each"}, "welds+dampers": {"body.welds": "ode", "sim.dampers": "solver"},
        "faithful": FAITHFUL, "faithful_3d": {**FAITHFUL, "body.welds": "ode_3d"}}

if __name__ == "__main__":
    d = np.load(ROOT / "tests" / "data" / "fidelity" / "lineages_def.npz")
    print(f"# python scripts/evidence/fidelity_def_ablation.py ({datetime.date.today()}, native MuJoCo, CPU)")
    print("orig", np.round(d["fitness"][ROWS], 1))
    for label, over in SETS.items():
        cfg = config.resolve(overrides={"body.morphology": "def", **over})
        m, idx = model.build(cfg)
        f = np.array([native.replay(m, idx, cfg, d["genomes"][k].astype(np.float32)).fitness for k in ROWS])
        r = f / d["fitness"][ROWS]
        print(f"{label:14s}", np.round(f, 1), "kept", int((r >= 0.75).sum()), "median ratio", round(float(np.median(r)), 2))
