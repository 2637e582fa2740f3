"""Figures of scripts/evidence/fidelity_departure.py's traces: the original, the original 1 um up and here.

    python scripts/evidence/fidelity_departure_plot.py DIR/LABEL_wK.npz [more.npz ...] --out fig.png \
        [--quantities hipblock_L.x base.lowest knee_L.angle ...] [--t0 0] [--t1 60]

One column per trace file (walker and model), one row per quantity, time in seconds; the original black,
its 1 um twin grey, here red.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("traces", nargs="+")
    p.add_argument("--out", required=True)
    p.add_argument(
        "--quantities",
        nargs="+",
        default=[
            "hipblock_L.x",
            "hipblock_L.z",
            "base.lowest",
            "torso.pitch",
            "knee_L.angle",
            "knee_R.angle",
            "stance_left",
        ],
    )
    p.add_argument("--t0", type=float, default=0.0)
    p.add_argument("--t1", type=float, default=60.0)
    a = p.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nq, nt = len(a.quantities), len(a.traces)
    fig, ax = plt.subplots(nq, nt, figsize=(4.2 * nt, 1.6 * nq), sharex="col", squeeze=False)
    for c, f in enumerate(a.traces):
        z = np.load(f)
        names = list(z["names"])
        t = (np.arange(z["ode"].shape[1]) + 1) * 0.005
        k = (t >= a.t0) & (t <= a.t1)
        for r, q in enumerate(a.quantities):
            i = names.index(q)
            for key, col, lw in (("ode", "k", 1.0), ("z", "0.6", 0.8), ("mj", "tab:red", 0.9)):
                ax[r, c].plot(
                    t[k], z[key][i, k], color=col, lw=lw, label={"ode": "original", "z": "original 1 um", "mj": "here"}[key]
                )
            ax[r, c].set_ylabel(q, fontsize=7)
            ax[r, c].tick_params(labelsize=7)
        ax[0, c].set_title(Path(f).stem, fontsize=8)
        ax[-1, c].set_xlabel("t (s)", fontsize=7)
    ax[0, 0].legend(fontsize=6, loc="best")
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)


if __name__ == "__main__":
    main()
