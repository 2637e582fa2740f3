"""Replay a stored winner in native MuJoCo and draw its gait: a filmstrip PNG and an mp4.

Headless: EGL where a GPU is, OSMesa on CPU (``MUJOCO_GL``, set by :func:`runtime.configure` before
MuJoCo is first imported).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import genotype, model, native, runs


@dataclass(frozen=True)
class Rendered:
    filmstrip: Path
    video: Path | None
    replayed_fitness: float
    stored_fitness: float


def render(run_dir: str | Path, seconds: float = 5.0, frames: int = 8, width: int = 480, height: int = 352,
           fps: int = 30, video: bool = True, out_dir: str | Path | None = None, log=print) -> Rendered:
    """Filmstrip of ``frames`` snapshots over the first ``seconds`` s, and a video of them."""
    import mujoco

    run = Path(run_dir)
    out = Path(out_dir or run)
    cfg, winner = runs.read_run(run)
    leg = winner["body"][genotype.LEG_MULTIPLIER] if cfg.body.leg_gene else None
    m, idx = model.build(cfg, leg, run=int(winner.get("run", 0)))  # on rough ground: the run's own terrain
    genome = np.asarray(winner["genome"], np.float32)
    full = native.replay(m, idx, cfg, genome)
    n_steps = min(int(round(seconds / cfg.sim.timestep)), cfg.n_steps)
    every = max(1, int(round(1.0 / (fps * cfg.sim.timestep))))
    strip_at = set(np.linspace(0, n_steps - 1, frames).round().astype(int).tolist())
    renderer = mujoco.Renderer(m, height=height, width=width)
    strip, clip = [], []

    def grab(mm, dd, t):
        if t % every == 0 or t in strip_at:
            renderer.update_scene(dd, camera="side")
            img = renderer.render().copy()
            if t % every == 0:
                clip.append(img)
            if t in strip_at:
                strip.append(img)

    native.replay(m, idx, cfg, genome, n_steps=n_steps, stop_on_done=False, frame_callback=grab)
    renderer.close()
    import imageio.v3 as iio

    film = out / "filmstrip.png"
    iio.imwrite(film, np.concatenate(strip, axis=1))
    vid = None
    if video:
        vid = out / "gait.mp4"
        iio.imwrite(vid, np.stack(clip), fps=int(round(1.0 / (every * cfg.sim.timestep))), codec="libx264")
    stored = float(winner["fitness"])
    log(f"replayed fitness {full.fitness:.3f} (native MuJoCo, float64) vs stored {stored:.3f} (MJX)"
        + (f"; fell after {full.steps * cfg.sim.timestep:.2f} s" if full.fell else ""))
    if abs(full.fitness - stored) > max(0.5, 0.1 * abs(stored)):
        log("warning: the replay differs from the stored fitness by more than 10 %: the gait is sensitive to "
            "float32 vs float64 rounding (chaotic contacts), so the replay shows a neighbouring trajectory")
    log(f"wrote {film}" + (f" and {vid}" if vid else ""))
    return Rendered(film, vid, full.fitness, stored)
