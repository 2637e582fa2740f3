"""Process-level JAX settings: call :func:`configure` before the first JAX computation."""

from __future__ import annotations

import math
import os
import platform
import signal
import sys
import threading
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from .config import ConfigError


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


def check_gl_variable(env: Mapping[str, str] = os.environ) -> None:
    """ConfigError naming ``MUJOCO_GL`` where MuJoCo would refuse its value at import (a RuntimeError traceback
    from whichever module imports it first). Only a set variable is tried: the import is what checks it."""
    value = env.get("MUJOCO_GL")
    if value is None or value.strip().lower() in ("", "disable", *GL_BACKENDS):
        return
    try:
        import mujoco  # noqa: F401  (MuJoCo checks the variable as it loads its OpenGL module)
    except RuntimeError as e:
        if "MUJOCO_GL" not in str(e):
            raise
        raise ConfigError(f"MUJOCO_GL={value}: MuJoCo does not take it ({e}); name {', '.join(GL_BACKENDS)}, glfw "
                          "or disable, or unset it (render then picks a back-end that works here)") from None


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
      when set, :func:`join` makes this process one of a multi-host run (:func:`multihost`).
    - The persistent cache (``MJX_BIPED_CACHE`` or ``~/.cache/mjx_biped/jax``) makes a second
      run of the same shapes skip the 7-40 s MJX compile; MJX-Warp's compiled kernels go to its
      ``warp`` subfolder (``WARP_CACHE_PATH``, unless set).
    """
    path = Path(cache_dir) if cache_dir else cache_path()  # a bad MJX_BIPED_CACHE is refused before anything
    # Headless rendering back-end, read when MuJoCo is first imported (which fails for a broken one).
    if rendering:
        choose_gl()
    add_xla_flag("--xla_cpu_multi_thread_eigen=false")
    import jax

    if not cpu_lapack:
        from . import cpu_linalg

        cpu_linalg.install()
    # Multi-host: every process runs the same command; JAX joins them into one device mesh.
    launch = multihost()
    if launch is not None:
        join(launch)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{_cache_source(cache_dir)}: cannot make the directory ({e.strerror or e})") from None
    os.environ.setdefault("WARP_CACHE_PATH", str(path / "warp"))
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Every program is cached, however quick to build, so a second run of the same shapes compiles nothing.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    import_mjx()


CACHE_VAR = "MJX_BIPED_CACHE"  # the persistent compilation cache's directory


def _cache_source(cache_dir=None) -> str:
    """How the cache directory was named, for a message: the variable and its value, or the path."""
    if cache_dir:
        return f"cache {cache_dir}"
    value = os.environ.get(CACHE_VAR)
    return f"{CACHE_VAR}={value}" if value else f"the compilation cache {cache_path()}"


def cache_path(env: Mapping[str, str] = os.environ) -> Path:
    """The persistent compilation cache's directory (``MJX_BIPED_CACHE``, else ``~/.cache/mjx_biped/jax``),
    checked without creating it: ConfigError naming the variable where it is empty, or it or a directory above it
    is a file."""
    value = env.get(CACHE_VAR)
    default = Path.home() / ".cache" / "mjx_biped" / "jax"
    if value is not None and not value.strip():  # an unset shell variable in CACHE=$DIR gave the default silently
        raise ConfigError(f"{CACHE_VAR} is set but empty: name a directory, or unset it for the default {default}")
    path = Path(value) if value else default
    name = f"{CACHE_VAR}={value}" if value else f"the compilation cache {path}"
    base = next((p for p in (path, *path.parents) if os.path.lexists(p)), None)
    if base is not None and not base.is_dir():
        where = "names a file" if base == path else f"lies under {base}, a file"
        raise ConfigError(f"{name}: {where}, not a directory (the compilation cache is a directory)")
    return path


MULTIHOST_VARS = ("MJX_BIPED_COORDINATOR", "MJX_BIPED_NUM_PROCESSES", "MJX_BIPED_PROCESS_ID")
CONNECT_TIMEOUT_VAR = "MJX_BIPED_CONNECT_TIMEOUT"
DEFAULT_CONNECT_TIMEOUT = 300.0  # seconds a process waits for its coordinator and peers
EXIT_CONNECT = 2  # exit code of a process whose coordinator or peers did not all join in time


@dataclass(frozen=True)
class MultiHost:
    """One process's place in a multi-host run, from the ``MJX_BIPED_*`` variables."""

    coordinator: str  # host:port of process 0's coordination service
    num_processes: int
    process_id: int
    timeout: float  # seconds to wait for every process to join


def multihost(env: Mapping[str, str] = os.environ) -> MultiHost | None:
    """The multi-host launch ``env`` asks for (None: a single process), its variables checked together.

    Raises:
        ConfigError: naming the variable, where one of the three is set without the others, a count or id
            is not an integer, the count is below 1, the id outside ``[0, count)``, the coordinator not
            ``host:port`` with a port in 1-65535, or ``MJX_BIPED_CONNECT_TIMEOUT`` not a number > 0.
    """
    raw = env.get(CONNECT_TIMEOUT_VAR, "").strip()
    try:
        timeout = float(raw) if raw else DEFAULT_CONNECT_TIMEOUT
    except ValueError:
        timeout = math.nan
    if not (0 < timeout < math.inf):
        raise ConfigError(f"{CONNECT_TIMEOUT_VAR}={raw}: not a number of seconds in (0, inf)")
    given = {v: env[v].strip() for v in MULTIHOST_VARS if env.get(v, "").strip()}
    if not given:
        return None
    missing = [v for v in MULTIHOST_VARS if v not in given]
    if missing:
        raise ConfigError(f"{missing[0]} is not set, but {', '.join(given)} {'is' if len(given) == 1 else 'are'}: "
                          f"a multi-host run needs all three of {', '.join(MULTIHOST_VARS)} (docs/multi-host.md)")
    host, colon, port = given[MULTIHOST_VARS[0]].rpartition(":")
    if not (host and colon and port.isdigit() and 1 <= int(port) <= 65535):
        raise ConfigError(f"{MULTIHOST_VARS[0]}={given[MULTIHOST_VARS[0]]}: not host:port with a port in 1-65535")
    count, pid = (_integer(v, given[v]) for v in MULTIHOST_VARS[1:])
    if count < 1:
        raise ConfigError(f"{MULTIHOST_VARS[1]}={count}: out of range [1, inf) (the number of processes)")
    if not 0 <= pid < count:
        raise ConfigError(f"{MULTIHOST_VARS[2]}={pid}: out of range [0, {count}) ({MULTIHOST_VARS[1]}={count})")
    return MultiHost(given[MULTIHOST_VARS[0]], count, pid, timeout)


def process_index() -> int:
    """This process's index in the multi-host run (0 in a single process), from the ``MJX_BIPED_*`` variables:
    equal to ``jax.process_index()`` once joined, without starting a JAX backend (file writers ask it)."""
    launch = multihost()
    return 0 if launch is None else launch.process_id


def _integer(name: str, value: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise ConfigError(f"{name}={value}: not an integer") from None


def join(launch: MultiHost) -> None:
    """Join the multi-host run ``launch`` (``jax.distributed.initialize``), saying at once whom it waits for.

    JAX's own deadline aborts the process with a C++ stack trace; a timer thread (the wait releases the GIL)
    ends it first, after ``launch.timeout`` seconds, with one line and :data:`EXIT_CONNECT`.
    """
    import inspect
    import threading

    import jax

    who = f"process {launch.process_id} of {launch.num_processes}"
    print(f"mjx-biped: {who}: joining the coordinator at {launch.coordinator}, waiting for all "
          f"{launch.num_processes} processes (at most {launch.timeout:g} s, {CONNECT_TIMEOUT_VAR})",
          file=sys.stderr, flush=True)

    def give_up() -> None:
        print(f"mjx-biped: error: {who}: not every process joined the coordinator at {launch.coordinator} within "
              f"{launch.timeout:g} s ({CONNECT_TIMEOUT_VAR}); start all {launch.num_processes} with the same "
              f"{MULTIHOST_VARS[0]} and {MULTIHOST_VARS[1]} and ids 0 to {launch.num_processes - 1}",
              file=sys.stderr, flush=True)
        os._exit(EXIT_CONNECT)

    timer = threading.Timer(launch.timeout, give_up)
    timer.daemon = True
    timer.start()
    extra = {}
    if "initialization_timeout" in inspect.signature(jax.distributed.initialize).parameters:
        extra["initialization_timeout"] = int(launch.timeout) + 60  # JAX's abort comes after ours
    try:
        jax.distributed.initialize(coordinator_address=launch.coordinator, num_processes=launch.num_processes,
                                   process_id=launch.process_id, **extra)
        open_collectives()
    finally:
        timer.cancel()


def open_collectives() -> None:
    """Open the CPU collectives' context over every device now, while the processes stand together.

    gloo (JAX's CPU collectives) builds a device set's context at its first collective and gives up if a peer
    comes more than 30 s later (``Gloo context initialization failed: DEADLINE_EXCEEDED: GetKeyValue()``),
    a deadline that ``--xla_cpu_collective_timeout_seconds`` does not move; once the context is open, a
    collective waits for a late peer (150 s measured, results/cpu/2026-12-23-gloo-late-peer.md). Right after
    ``jax.distributed.initialize`` every process is at the same point: one all-gather of one number per
    device opens the context that the evaluator's gathers over all devices use. GPUs (NCCL) need none.
    """
    import jax

    if jax.process_count() == 1 or jax.default_backend() != "cpu":
        return
    import numpy as np
    from jax.experimental import multihost_utils
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    n = jax.device_count()
    every = NamedSharding(Mesh(np.array(jax.devices()), ("all",)), PartitionSpec("all"))
    ones = np.ones(n, np.float32)
    multihost_utils.process_allgather(jax.make_array_from_callback((n,), every, lambda i: ones[i]), tiled=True)


FINISH_TIMEOUT_S = 3600  # how long a finished process waits for the others to finish (multi-host runs)


def leave_together(code: int, timeout_s: float = FINISH_TIMEOUT_S) -> int:
    """A finished command of a multi-host run (exit code ``code``): wait at a barrier until every process has
    finished, at most ``timeout_s`` (process 0 writes the files while the others wait), then leave JAX's
    distributed runtime together, so that no process meets JAX's own shutdown barrier (300 s, then SIGABRT)
    alone behind a slower peer. A peer that does not come in time is said in one line; this process's work is
    done (process 0's files are written) and it ends with ``code``. A single process returns ``code`` at once."""
    if multihost() is None:
        return code
    import jax

    initialized = getattr(jax.distributed, "is_initialized", lambda: jax.process_count() > 1)
    if not initialized():  # a command that computes nothing joined no runtime
        return code
    from jax._src import distributed  # the runtime's client: no public barrier without a collective

    who = f"process {jax.process_index()} of {jax.process_count()}"
    try:
        distributed.global_state.client.wait_at_barrier("mjx_biped_finished", timeout_in_ms=int(timeout_s * 1000))
    except Exception as e:  # noqa: BLE001 - the runtime's errors are not one type
        print(f"mjx-biped: {who}: not every process finished within {timeout_s:g} s ({type(e).__name__}); this "
              "process's work is done", file=sys.stderr, flush=True)
        leave(code)  # without JAX's shutdown barrier, which would abort the process
    jax.distributed.shutdown()
    return code


_warp_missing: list[str] = []  # why MJX could not import warp-lang here (its own lines), if it could not


def import_mjx() -> None:
    """Import MJX, holding back the ``Failed to import warp`` lines it prints where warp-lang is absent:
    MJX-JAX needs no Warp, and ``sim.impl = "warp"`` says it needs warp-lang, with this reason
    (:func:`warp_missing`), only where it is asked for. Once: a later call (configure's) keeps the reason."""
    import contextlib
    import io

    if "mujoco.mjx" in sys.modules:
        return

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        from mujoco import mjx  # noqa: F401
    lines = printed.getvalue().splitlines()
    _warp_missing[:] = [ln for ln in lines if ln.startswith("Failed to import")]
    for ln in lines:  # anything else it printed
        if ln not in _warp_missing:
            print(ln)


def warp_missing() -> str:
    """Why warp-lang could not be imported here ("" if it was, or if MJX was imported before :func:`import_mjx`)."""
    return "; ".join(_warp_missing)


def compiling(what: str, cost: str | None = None) -> str:
    """The line said before a program is first run, with what building it costs here (``cost``, in words:
    physics.rollout.compile_cost; loading it from the cache takes seconds)."""
    import jax

    more = f"; {cost}" if cost else ""
    return f"compiling {what} (or loading it from the JAX cache in {jax.config.jax_compilation_cache_dir}{more}) ..."


def about(seconds: float) -> str:
    """An estimate's span in words: "about 12 min", or "under 1 s" (never "about under 1 s")."""
    d = duration(seconds)
    return d if d.startswith("under") else f"about {d}"


def duration(seconds: float) -> str:
    """A span in the unit a reader wants: under 1 s, 45 s, 12 min, 3.4 h, 2.1 days."""
    if seconds < 0.5:
        return "under 1 s"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    if seconds < 172800:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


COMPUTE_THREAD = "mjx_biped-compute"  # interruptible's worker


_pending_stop: list[type] = []  # a stop raised by a signal handler, until it is handled (:func:`stop_handled`)


def stop(exc: type) -> None:
    """Raise a stop (Ctrl-C, SIGTERM: ``exc``) from a signal handler in the main thread, remembered first. Raised
    inside a garbage-collection callback (jax frees device buffers in one) or a ``__del__``, Python prints the
    exception and drops it, and the run went on for hours; :func:`interruptible` raises it again at its next
    poll."""
    _pending_stop[:] = [exc]
    raise exc


def stop_handled() -> None:
    """The stop has been caught (cli.main): nothing is pending any more."""
    _pending_stop.clear()


def interruptible(fn, *args):
    """``fn(*args)`` in a worker thread while this (main) thread waits, so that Ctrl-C and SIGTERM stop the process
    within a fraction of a second even while XLA compiles for minutes: a compile or a batched episode holds the
    thread that called it until it returns, and Python runs signal handlers in the main thread only between
    bytecodes. A stop raises here, in the main thread, with ``abandoned = True`` set on the exception: the work
    still in flight is left to the process's end (:func:`leave`), nothing of it is kept. Elsewhere than the main
    thread ``fn`` just runs."""
    if threading.current_thread() is not threading.main_thread():
        return fn(*args)
    box: dict = {}

    def run():
        try:
            box["out"] = fn(*args)
        except BaseException as e:  # noqa: BLE001 - re-raised in the caller's thread
            box["err"] = e

    worker = threading.Thread(target=run, name=COMPUTE_THREAD, daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.1)
            if _pending_stop:  # a stop raised where Python swallowed it (see stop)
                raise _pending_stop[0]()
    except KeyboardInterrupt as e:
        e.abandoned = True  # the caller leaves (cli.main: runtime.leave); a second stop changes nothing now
        raise
    if "err" in box:
        raise box["err"]
    return box["out"]


def wait_for(call):
    """``call()``'s jitted result, computed to the end in :func:`interruptible`: a stop while XLA runs the program
    leaves at once instead of after it (a program dispatched from the main thread holds the interpreter's exit
    until it ends, minutes for a long bench)."""
    import jax

    return interruptible(lambda: jax.block_until_ready(call()))


def computing() -> bool:
    """Whether work that :func:`interruptible` abandoned is still in flight (the process must then :func:`leave`:
    an orderly exit under a running XLA program can end in C++'s ``terminate``)."""
    return any(t.name == COMPUTE_THREAD and t.is_alive() for t in threading.enumerate())


def hold_stops() -> dict:
    """Ignore Ctrl-C and SIGTERM while a stop is being handled, and return the handlers to put back
    (:func:`release_stops`): ``timeout`` and a terminal's Ctrl-C signal the process and its group, so one stop
    often arrives twice, and a second KeyboardInterrupt raised inside the first one's handler loses its resume
    line. Outside the main thread nothing changes (an empty dict)."""
    held = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            held[sig] = signal.signal(sig, signal.SIG_IGN)
    return held


def release_stops(held: dict) -> None:
    """Put back the handlers :func:`hold_stops` replaced."""
    for sig, handler in held.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def leave(code: int) -> None:
    """End the process now with ``code``, its output flushed: after a stop that :func:`interruptible` abandoned
    (an orderly exit would wait for XLA's compile, or its thread pools' teardown, which can take minutes)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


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


def memory_maps() -> int | None:
    """How many memory maps this process holds (Linux's /proc; None elsewhere): see :func:`release_programs`."""
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:
        return None


def release_programs() -> None:
    """Free every compiled program that no live object holds: JAX's in-memory caches, then a collection.

    XLA:CPU maps each loaded program's code in many small pieces: a body-genes evaluator or trajectory here
    takes 2,500-3,300 of the 65,530 memory maps Linux allows a process (``vm.max_map_count``). A process that
    builds programs by the dozen and keeps them all (a pytest worker over many test files: 33,609 maps, 4.8 GB)
    had the next program's load fail with "LLVM compilation error: Cannot allocate memory", whose C++ error then
    crashed the process in the unwinder (results/cpu/test-suite-times.md, 2026-12-24). A later call of a freed
    program loads it again from the persistent cache.
    """
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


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
