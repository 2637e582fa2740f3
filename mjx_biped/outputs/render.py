"""Replay a stored winner in native MuJoCo and draw its gait: a filmstrip PNG and an mp4.

Headless: the first OpenGL back-end that works here, EGL (on a GPU or, through Mesa, a CPU) or OSMesa
(``MUJOCO_GL``, chosen by :func:`runtime.choose_gl` before MuJoCo is first imported).

Both files are written whole or not at all: where the file system refuses, a
:class:`~mjx_biped.storage.runs.StorageError` names the file and the one there before stays.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import genotype, runtime
from ..physics import body_genes, native
from ..storage import runs, store


class RenderError(RuntimeError):
    """Headless rendering is not available here; the message says what to install or set."""


def _renderer(m, height: int, width: int):
    """A ``mujoco.Renderer``, or a :class:`RenderError` saying which OpenGL back-ends were tried."""
    import os

    import mujoco

    if os.environ.get("MUJOCO_GL") == "disable":
        raise RenderError(f"render: {runtime.gl_note()}")
    try:
        return mujoco.Renderer(m, height=height, width=width)
    except (mujoco.FatalError, RuntimeError, AttributeError, ImportError) as e:
        raise RenderError(f"render: no OpenGL context with MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset)')} "
                          f"({e}); {runtime.gl_note()}; set MUJOCO_GL to another back-end ({', '.join(runtime.GL_BACKENDS)}) "
                          f"or {runtime.GL_INSTALL}") from e


@dataclass(frozen=True)
class Rendered:
    filmstrip: Path
    video: Path | None
    replayed_fitness: float
    stored_fitness: float


def render(run_dir: str | Path, seconds: float = 5.0, frames: int = 8, width: int = 480, height: int = 352,
           fps: int = 30, video: bool = True, out_dir: str | Path | None = None, log=print) -> Rendered:
    """Filmstrip of ``frames`` snapshots over the first ``seconds`` s, and a video of them."""

    run = Path(run_dir)
    out = Path(out_dir or run)
    cfg, winner = runs.read_run(run)
    out.mkdir(parents=True, exist_ok=True)
    # The winner's own body (its [morph] genes or leg gene); on rough ground the run's own terrain.
    m, idx = body_genes.stored_model(cfg, winner["body"], run=int(winner.get("run", 0)))
    genome = np.asarray(winner["genome"], np.float32)
    full = native.replay(m, idx, cfg, genome)
    n_steps = min(int(round(seconds / cfg.sim.timestep)), cfg.n_steps)
    every = max(1, int(round(1.0 / (fps * cfg.sim.timestep))))
    strip_at = set(np.linspace(0, n_steps - 1, frames).round().astype(int).tolist())
    renderer = _renderer(m, height, width)
    log(runtime.gl_note())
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
    store.atomic_write(film, iio.imwrite("<bytes>", np.concatenate(strip, axis=1), extension=".png"))
    vid = None
    if video:
        vid = out / "gait.mp4"
        _write_video(vid, np.stack(clip), fps=int(round(1.0 / (every * cfg.sim.timestep))))
    stored = float(winner["fitness"])
    log(f"replayed fitness {full.fitness:.3f} (native MuJoCo, float64) vs stored {stored:.3f} (MJX, float32)"
        + (f"; fell after {full.steps * cfg.sim.timestep:.2f} s" if full.fell else ""))
    if full.nonfinite or not np.isfinite(stored):
        which = "the native replay" if full.nonfinite else "the stored MJX episode"
        log(f"note: {which} reached a non-finite state (the simulation diverged"
            + (f" after {full.steps * cfg.sim.timestep:.2f} s" if full.nonfinite else "") + "): the fitnesses "
            "are not comparable; the filmstrip shows the native replay")
    elif abs(full.fitness - stored) > max(0.5, 0.1 * abs(stored)):
        log("note: the replay differs from the stored fitness by more than 10 %. That is expected for long "
            "lifetimes: the gaits are chaotic, so float64 vs float32 rounding grows into a neighbouring "
            "trajectory within seconds (the engines agree to float rounding over the first second, tests/); "
            "the filmstrip shows the native replay")
    else:
        log("the replay agrees with the stored fitness (within 10 %: float64 vs float32 rounding)")
    log(f"wrote {film}" + (f" and {vid}" if vid else ""))
    return Rendered(film, vid, full.fitness, stored)


def bodies(exp_dir: str | Path, top: int = 4, at: float = 1.0, width: int = 360, height: int = 352,
           out_dir: str | Path | None = None, log=print) -> Path:
    """bodies.png: the ``top`` best winners of a finished condition side by side (best first), each on its own
    body (its ``[morph]`` genes or leg gene): a label (rank, run, fitness, body genes), its start pose below
    it, and ``at`` seconds into its native replay at the bottom. The columns are logged too."""
    exp = Path(exp_dir)
    winners = sorted(runs.read_winners(exp), key=lambda w: -w["fitness"])[:top]
    cfg = runs.read_config(exp)
    n_steps = max(1, min(int(round(at / cfg.sim.timestep)), cfg.n_steps))
    cols = []
    for w in winners:
        m, idx = body_genes.stored_model(cfg, w["body"], run=int(w.get("run", 0)))
        renderer = _renderer(m, height, width)
        frames = {}

        def grab(mm, dd, t, frames=frames, renderer=renderer):
            if t in (0, n_steps - 1):
                renderer.update_scene(dd, camera="side")
                frames[t] = renderer.render().copy()

        native.replay(m, idx, cfg, np.asarray(w["genome"], np.float32), n_steps=n_steps, stop_on_done=False,
                      frame_callback=grab)
        renderer.close()
        genes = w.get("body_genes") or {}
        if not genes and cfg.body.leg_gene:
            genes = {"leg": float(w["body"][genotype.LEG_MULTIPLIER])}
        label = [f"#{len(cols) + 1}  run {w.get('run')}  {w['fitness']:.2f} m"] + [
            ", ".join(f"{k} {v:.2f}" for k, v in genes.items())]
        cols.append(np.concatenate([_label_band(label, width), frames[0], frames[n_steps - 1]], axis=0))
        log(f"column {len(cols)}: run {w.get('run')} (fitness {w['fitness']:.3f})"
            + (f": {', '.join(f'{k} {v:.2f}' for k, v in genes.items())}" if genes else ""))
    import imageio.v3 as iio

    path = Path(out_dir or exp) / "bodies.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    store.atomic_write(path, iio.imwrite("<bytes>", np.concatenate(cols, axis=1), extension=".png"))
    log(f"wrote {path} (top: start poses; bottom: {n_steps * cfg.sim.timestep:g} s in)")
    return path


LABEL_HEIGHT = 48  # px: bodies.png's band of text above each column


def _label_band(lines: list[str], width: int) -> np.ndarray:
    """(LABEL_HEIGHT, width, 3) white band with ``lines`` of text (the last one wrapped to the width), which
    names a column of bodies.png: its rank, run, fitness and body genes."""
    import textwrap

    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default()
    im = Image.new("RGB", (width, LABEL_HEIGHT), "white")
    draw = ImageDraw.Draw(im)
    chars = max(8, width // 6)  # the default font's ~6 px per character
    rows = lines[:-1] + (textwrap.wrap(lines[-1], chars) if lines[-1] else [])
    for i, row in enumerate(rows[:LABEL_HEIGHT // 12]):
        draw.text((4, 2 + 12 * i), row, fill="black", font=font)
    return np.asarray(im)


def _write_video(path: Path, frames: np.ndarray, fps: int) -> None:
    """An H.264 mp4 of ``frames`` at ``path``, whole or not at all.

    ffmpeg (a child process) writes the file by name, so it writes a temporary one beside ``path``, renamed
    into place once its frames are counted back: where ffmpeg's writes fail (no space left, a file-size
    limit) it may stop without an error and leave a truncated video. The temporary file never stays.
    """
    import imageio.v3 as iio
    import imageio_ffmpeg

    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # the suffix tells ffmpeg the container
    try:
        with warnings.catch_warnings():
            # imageio-ffmpeg starts ffmpeg with subprocess (fork + exec): the child execs at once and runs
            # no JAX code, so the deadlock JAX's os.fork() warning is about cannot happen here.
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            try:
                iio.imwrite(tmp, frames, fps=fps, codec="libx264")
            except OSError as e:  # ffmpeg ended early (a broken pipe): the reason is in its output, not here
                why = (str(e).splitlines() or [type(e).__name__])[0]
                raise runs.StorageError(f"{path}: cannot be written (ffmpeg stopped: {why}; "
                                        "no space left or a file-size limit?)") from e
            try:
                n = imageio_ffmpeg.count_frames_and_secs(str(tmp))[0]
            except RuntimeError:
                n = 0
        if n != len(frames):
            raise runs.StorageError(f"{path}: cannot be written (ffmpeg's video came out incomplete, {n} of "
                                    f"{len(frames)} frames readable: no space left or a file-size limit?)")
        try:
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except OSError as e:
            raise runs.StorageError(f"{path}: cannot be written ({e.strerror or e})") from e
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
