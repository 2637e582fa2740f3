"""Process-level JAX settings: call :func:`configure` before the first JAX computation."""

from __future__ import annotations

import os
import platform
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path


def _gl_library_present(name: str) -> bool:
    import ctypes.util

    return ctypes.util.find_library(name) is not None


def configure(cache_dir: str | os.PathLike | None = None, rendering: bool = False,
              cpu_lapack: bool = False) -> None:
    """Set XLA flags, CPU linear algebra and JAX's persistent compilation cache.

    - CPU Cholesky / triangular solves without LAPACK (:mod:`mjx_biped.cpu_linalg`): jaxlib's
      batched LAPACK calls can deadlock XLA-CPU's thread pool (issue 13). ``cpu_lapack=True``
      keeps JAX's LAPACK path, only to reproduce that (``scripts/cpu_hang_stress.py``).

    - ``--xla_cpu_multi_thread_eigen=false``: a vmapped ``mjx.step`` inside ``lax.scan`` wedges
      XLA-CPU's Eigen pool at batch >= 600. It only affects CPU.
    - ``MUJOCO_GL`` (``rendering=True``): headless rendering, EGL with a GPU, else OSMesa, unless set.
    - ``MJX_BIPED_COORDINATOR`` (host:port), ``MJX_BIPED_NUM_PROCESSES``, ``MJX_BIPED_PROCESS_ID``:
      when set, ``jax.distributed.initialize`` joins this process to a multi-host run.
    - The persistent cache (``MJX_BIPED_CACHE`` or ``~/.cache/mjx_biped/jax``) makes a second
      run of the same shapes skip the 7-40 s MJX compile; MJX-Warp's compiled kernels go to its
      ``warp`` subfolder (``WARP_CACHE_PATH``, unless set).
    """
    # Headless rendering backend, read when MuJoCo is first imported: EGL on a GPU, else OSMesa.
    # Only where the library exists: MuJoCo's import fails for a backend whose library is missing.
    if rendering and "MUJOCO_GL" not in os.environ:
        for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
            if (backend != "egl" or Path("/dev/nvidia0").exists()) and _gl_library_present(lib):
                os.environ["MUJOCO_GL"] = backend
                os.environ.setdefault("PYOPENGL_PLATFORM", backend)
                break
    flag = "--xla_cpu_multi_thread_eigen=false"
    flags = os.environ.get("XLA_FLAGS", "")
    if flag not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + flag).strip()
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
