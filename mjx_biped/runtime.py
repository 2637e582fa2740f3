"""Process-level JAX settings: call :func:`configure` before the first JAX computation."""

from __future__ import annotations

import os
import platform
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path


# Headless OpenGL back-ends of MuJoCo, tried in this order: EGL works on a GPU and, through Mesa, on a CPU.
GL_BACKENDS = ("egl", "osmesa")
GL_INSTALL = ("install Mesa's EGL, which needs no GPU (Debian/Ubuntu: apt-get install libegl1 libgl1-mesa-dri), "
              "or OSMesa (apt-get install libosmesa6)")
_gl: dict = {}  # what choose_gl found: the back-end used (or None) and a note on what was tried


def _gl_problem(backend: str) -> str | None:
    """None if MuJoCo makes an OpenGL context with ``MUJOCO_GL=backend`` here, else the error's last line.

    Tried in a child process: MuJoCo and PyOpenGL fix their back-end at their first import.
    """
    import subprocess
    import sys

    code = "import mujoco; c = mujoco.GLContext(8, 8); c.make_current(); c.free()"
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.SubprocessError) as e:
        return str(e)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    return None if r.returncode == 0 else (lines[-1] if lines else f"exit code {r.returncode}")


def choose_gl() -> str | None:
    """Set ``MUJOCO_GL`` (before MuJoCo's import) to the first back-end that works here, the user's own
    first; returns it (None if none works: rendering is then disabled and :func:`gl_note` says why)."""
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    if _gl.get("backend") and _gl["backend"] == user:  # chosen before in this process
        return user
    tried = []
    for backend in dict.fromkeys([b for b in (user,) if b] + list(GL_BACKENDS)):
        problem = _gl_problem(backend)
        if problem is None:
            os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = backend
            note = f"; {'; '.join(tried)}" if tried else ""
            _gl.update(backend=backend, note=f"rendering with MUJOCO_GL={backend}{note}")
            return backend
        tried.append(f"MUJOCO_GL={backend} does not work here ({problem})")
    os.environ["MUJOCO_GL"] = "disable"  # MuJoCo imports without a back-end; rendering is refused instead
    _gl.update(backend=None, note="no OpenGL back-end works here: " + "; ".join(tried) + f"; {GL_INSTALL}")
    return None


def gl_note() -> str:
    """What :func:`choose_gl` found: the back-end used and the ones that failed, or why none works."""
    return _gl.get("note", "no OpenGL back-end chosen (runtime.configure(rendering=True) was not called)")


def add_xla_flag(flag: str) -> None:
    """Append ``flag`` to ``XLA_FLAGS`` unless it is there already (read by XLA when JAX first starts a backend)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if flag not in flags.split():
        os.environ["XLA_FLAGS"] = (flags + " " + flag).strip()


def configure(cache_dir: str | os.PathLike | None = None, rendering: bool = False,
              cpu_lapack: bool = False) -> None:
    """Set XLA flags, CPU linear algebra and JAX's persistent compilation cache.

    - CPU Cholesky / triangular solves without LAPACK (:mod:`mjx_biped.cpu_linalg`): jaxlib's
      batched LAPACK calls can deadlock XLA-CPU's thread pool (issue 13). ``cpu_lapack=True``
      keeps JAX's LAPACK path, only to reproduce that (``scripts/evidence/cpu_hang_stress.py``).

    - ``--xla_cpu_multi_thread_eigen=false``: a vmapped ``mjx.step`` inside ``lax.scan`` wedges
      XLA-CPU's Eigen pool at batch >= 600. It only affects CPU.
    - ``MUJOCO_GL`` (``rendering=True``): headless rendering, the first back-end that works here
      (:func:`choose_gl`: the user's own, else EGL, else OSMesa).
    - ``MJX_BIPED_COORDINATOR`` (host:port), ``MJX_BIPED_NUM_PROCESSES``, ``MJX_BIPED_PROCESS_ID``:
      when set, ``jax.distributed.initialize`` joins this process to a multi-host run.
    - The persistent cache (``MJX_BIPED_CACHE`` or ``~/.cache/mjx_biped/jax``) makes a second
      run of the same shapes skip the 7-40 s MJX compile; MJX-Warp's compiled kernels go to its
      ``warp`` subfolder (``WARP_CACHE_PATH``, unless set).
    """
    # Headless rendering back-end, read when MuJoCo is first imported (which fails for a broken one).
    if rendering:
        choose_gl()
    add_xla_flag("--xla_cpu_multi_thread_eigen=false")
    import jax

    if not cpu_lapack:
        from . import cpu_linalg

        cpu_linalg.install()
    # Multi-host: every process runs the same command; JAX joins them into one device mesh.
    coordinator = os.environ.get("MJX_BIPED_COORDINATOR")
    if coordinator:
        jax.distributed.initialize(coordinator_address=coordinator,
                                   num_processes=int(os.environ["MJX_BIPED_NUM_PROCESSES"]),
                                   process_id=int(os.environ["MJX_BIPED_PROCESS_ID"]))
    path = Path(cache_dir or os.environ.get("MJX_BIPED_CACHE") or Path.home() / ".cache" / "mjx_biped" / "jax")
    path.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("WARP_CACHE_PATH", str(path / "warp"))
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Every program is cached, however quick to build, so a second run of the same shapes compiles nothing.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    _import_mjx()


_warp_missing: list[str] = []  # why MJX could not import warp-lang here (its own lines), if it could not


def _import_mjx() -> None:
    """Import MJX, holding back the ``Failed to import warp`` lines it prints where warp-lang is absent:
    MJX-JAX needs no Warp, and ``sim.impl = "warp"`` says it needs warp-lang, with this reason
    (:func:`warp_missing`), only where it is asked for."""
    import contextlib
    import io

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        from mujoco import mjx  # noqa: F401
    lines = printed.getvalue().splitlines()
    _warp_missing[:] = [ln for ln in lines if ln.startswith("Failed to import")]
    for ln in lines:  # anything else it printed
        if ln not in _warp_missing:
            print(ln)


def warp_missing() -> str:
    """Why warp-lang could not be imported here ("" if it was, or if MJX was imported before :func:`configure`)."""
    return "; ".join(_warp_missing)


def compiling(what: str) -> str:
    """The line said before a program is first run: building one takes seconds to a minute."""
    import jax

    return f"compiling {what} (or loading it from the JAX cache in {jax.config.jax_compilation_cache_dir}) ..."


@dataclass
class CompileEvents:
    """XLA compilations and persistent-cache loads seen while a :func:`compile_events` block ran."""

    requests: int = 0        # programs jit needed (built or loaded)
    seconds: float = 0.0     # spent building or loading them
    cache_hits: int = 0      # of which loaded from the persistent cache

    @property
    def compiled(self) -> int:
        """Programs XLA had to build."""
        return self.requests - self.cache_hits

    def summary(self) -> str:
        return (f"XLA: {self.compiled} program(s) compiled, {self.cache_hits} loaded from the persistent "
                f"cache ({self.seconds:.1f} s)")


@contextmanager
def compile_events():
    """Count compilations and cache hits through ``jax.monitoring`` (so a warm-cache run can show
    that it compiled nothing)."""
    from jax import monitoring

    ev = CompileEvents()

    def on_duration(event: str, duration: float, **_):
        if event == "/jax/core/compile/backend_compile_duration":  # a build or a cache load
            ev.requests += 1
            ev.seconds += duration

    def on_event(event: str, **_):
        if event == "/jax/compilation_cache/cache_hits":
            ev.cache_hits += 1

    monitoring.register_event_duration_secs_listener(on_duration)
    monitoring.register_event_listener(on_event)
    try:
        yield ev
    finally:
        monitoring.unregister_event_duration_listener(on_duration)
        monitoring.unregister_event_listener(on_event)


def versions() -> dict[str, str]:
    """Versions and device of this process, for the records saved with every run."""
    import jax
    import mujoco
    import numpy

    dev = jax.devices()[0]
    return {
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": getattr(__import__("jaxlib"), "__version__", "?"),
        "mujoco": mujoco.__version__,
        "numpy": numpy.__version__,
        "backend": jax.default_backend(),
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '?')}",
        "device_count": str(jax.device_count()),
        "host": platform.node(),
    }
