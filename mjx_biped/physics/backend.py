"""The physics backend: which MJX implementation runs a config here, and everything that differs
between them.

``sim.impl = "auto"`` (the default) resolves here, once per evaluator: MJX-Warp on one NVIDIA GPU
when warp-lang is installed and the config supports Warp (flat ground), MJX-JAX otherwise. The
experiment's saved config keeps "auto"; the implementation used is in each run's config.json
(``impl``) and in the progress header.

:class:`Physics` holds the rest: model and data placement, the position stage and the rest of
the step (``sim.step`` fused or separate for MJX-JAX; ``sim.warp_step`` separate or merged for
MJX-Warp, which always steps whole), where the foot contacts are
read, Warp's buffer capacities and overflow counters, and the one-device rule. Nothing else in
the package branches on ``sim.impl`` or touches MJX's private ``_impl`` fields.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import threading
import time
import types
from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from .. import config, runtime
from ..config import ConfigError, ExperimentConfig

NAMES = {"jax": "MJX-JAX", "warp": "MJX-Warp"}
WARP_LANG = "1.18.0"  # the warp-lang release pyproject's warp extra pins (MuJoCo Warp 3.17's)
# One install line, the same for a source checkout and an installed package
WARP_INSTALL = f'pip install "warp-lang=={WARP_LANG}"'


def warp_installed() -> bool:
    from mujoco.mjx import warp as mjx_warp

    return bool(mjx_warp.WARP_INSTALLED)


def resolve_impl(cfg: ExperimentConfig) -> str:
    """The concrete implementation ("jax" or "warp") for ``cfg.sim.impl`` on this process's devices."""
    if cfg.sim.impl != "auto":
        return cfg.sim.impl
    nvidia = jax.default_backend() == "gpu" and "nvidia" in jax.devices()[0].device_kind.lower()
    # sim.dampers = "solver" changes the armature every step: tested on MJX-JAX (and native) only. Body genes:
    # see MORPH_ON_GPU_WARP.
    if (nvidia and jax.device_count() == 1 and not cfg.sim.rough and cfg.sim.dampers != "solver"
            and not cfg.morph.genes and warp_installed()):
        return "warp"
    return "jax"


# Body genes ([morph]) on MJX-Warp on a GPU: the project's GPU check (tests/test_warp.py, `pytest -m gpu`; 2026-12-24 on
# an H200, results/gpu/2026-12-24-h200/gpu-tests.log) found the mapped worlds 1-2.5 apart from the same bodies compiled
# alone within 0.25 s, where Warp's CPU backend agrees to 1e-5; again on an H100 (2026-12-25,
# results/gpu/2026-12-25-h100-s24/): the mapped worlds' state comes back all zeros from step 1 at 64 worlds
# (scripts/evidence/warp_batch_check.py, scripts/gpu_run.sh warp-diag take it apart). Session 26 (results/gpu/
# 2026-12-25-h100-s26/) found it the checking program's: XLA placed a Warp call's aliased qpos output straight into the
# stacked trajectory, which warp-lang never writes; stacked from the loop's carry (make_trajectories' default since)
# the 64 worlds agree with each body alone to 8.6e-6. Until the GPU test (scripts/gpu_run.sh gpu-tests) passes with
# it, "auto" picks MJX-JAX for them on a GPU and "warp" is refused there.
MORPH_ON_GPU_WARP = ("sim.impl: 'warp' with body genes ([morph]) on a GPU: the project's GPU check found the mapped "
                     "worlds apart from the same bodies compiled alone (results/gpu/2026-12-25-h100-s24/README.md); "
                     "allowed: 'jax', or 'auto', which picks it")


def determinism_note(impl: str, deterministic: bool) -> str | None:
    """What a user must know about repeating a run on ``impl`` (None where a rerun is bit-identical).

    MuJoCo Warp hands out contact and constraint slots and sums forces with GPU atomics, whose order
    changes from run to run: the same genomes agree to ~1e-4 but not bit for bit, and warp-lang's
    deterministic mode (``sim.warp_deterministic``) costs ~4x and still leaves some walkers differing
    (results/bench/2026-12-21-h100-warp-det.jsonl).
    """
    if impl != "warp":
        return None
    return ("MJX-Warp is not bit-deterministic" + (" even in warp-lang's deterministic mode" if deterministic else "")
            + ": a repeated or resumed run continues the same GA, its fitness equal to ~1e-4, not bit for bit; "
            "sim.impl = 'jax' is bit-exact")


def concrete(cfg: ExperimentConfig) -> ExperimentConfig:
    """``cfg`` with ``sim.impl`` resolved."""
    impl = resolve_impl(cfg)
    return cfg if impl == cfg.sim.impl else dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, impl=impl))


def require(cfgs: list[ExperimentConfig]) -> None:
    """Refuse (ConfigError) a ``sim.impl = "warp"`` condition where warp-lang is missing, before anything is
    written: a refused command must leave nothing that blocks it once the extra is installed."""
    if any(c.sim.impl == "warp" for c in cfgs):
        _require_warp()
    if any(c.sim.impl == "warp" and c.morph.genes for c in cfgs) and jax.default_backend() == "gpu":
        raise ConfigError(MORPH_ON_GPU_WARP)


def _require_warp() -> None:
    if not warp_installed():
        why = runtime.warp_missing()
        raise ConfigError(f"sim.impl: 'warp' needs warp-lang ({WARP_INSTALL})"
                          + (f", which MJX could not import here ({why})" if why else "")
                          + "; allowed without it: 'jax', 'auto'")
    keep_external_streams()


def keep_external_streams() -> None:
    """Make warp-lang keep a CUDA stream it did not create registered for the process's life (idempotent).

    Why: warp-lang 1.18.0's FFI callback wraps XLA's stream in a new ``wp.Stream(cuda_stream=...)`` on each call
    that captures a graph, which registers the stream, and the wrapper's ``__del__`` unregisters it, uncounted. A
    wrapper of an earlier call, collected by Python's garbage collector while a later call captures, so takes
    XLA's stream from Warp mid-call: ``Warp error: unknown stream`` in ``capture_begin``. On one H100 (2026-12-25,
    ``scripts/gpu_run.sh warp-diag``) the first Warp program of 3 of 4 processes without it failed so (the
    evolution's own program among them), and none of 4 runs with this in place or with the collector off
    (results/gpu/2026-12-25-h100-s25/). Streams Warp creates itself are destroyed as before; an external stream's
    entry is a few bytes, and XLA uses a handful of streams.
    """
    try:  # warp-lang's internals as of the pinned 1.18.0; another layout is left as it is
        from warp._src.context import Stream as stream
    except ImportError:
        return
    if getattr(stream.__del__, "_mjx_biped_keeps_external", False):
        return
    release = stream.__del__

    def __del__(self):
        if getattr(self, "owner", True):
            release(self)

    __del__._mjx_biped_keeps_external = True
    stream.__del__ = __del__


# warp-lang's JaxCallableGraphMode names: how a Warp call inside a JAX program is captured as a CUDA graph.
# MJX's own choice (graph=None, what every run uses) is WARP on a GPU and JAX on the CPU.
GRAPH_MODES = ("NONE", "JAX", "WARP", "WARP_STAGED", "WARP_STAGED_EX")


def check_graph(graph: str | None, impl: str | None = None) -> str | None:
    """A Warp graph mode name (:data:`GRAPH_MODES`; None: MJX's default), refused as a config error where
    unknown or where ``impl`` is not Warp."""
    if graph is None:
        return None
    if graph not in GRAPH_MODES:
        raise ConfigError(f"warp graph mode: {graph!r} is not one of {', '.join(GRAPH_MODES)}")
    if impl is not None and impl != "warp":
        raise ConfigError(f"warp graph mode {graph}: needs sim.impl = 'warp' (this is {impl!r})")
    return graph


def check_capacity(capacity: tuple[int, int] | None) -> tuple[int, int] | None:
    """Per-world (contacts, constraint rows) for MJX-Warp's buffers, both >= 1 (None: :func:`warp_capacity`)."""
    if capacity is None:
        return None
    c, r = (int(x) for x in capacity)
    if c < 1 or r < 1:
        raise ConfigError(f"warp capacity: contacts and constraint rows per world must be >= 1 (got {c}/{r})")
    return c, r


def put_model(m: Any, impl: str, deterministic: bool = False, graph: str | None = None,
              rbound: np.ndarray | None = None, solver_loop: str = "conditional") -> mjx.Model:
    """``mjx.put_model`` for a concrete ``sim.impl``; a missing warp-lang is reported as a config error.

    ``deterministic`` (``sim.warp_deterministic``) switches warp-lang's atomics to their fixed-order
    mode before any Warp kernel is built; it is process-wide, as warp-lang's config is. ``graph`` (a
    :data:`GRAPH_MODES` name, for benchmarks; None: MJX's default) is how each Warp call is captured.
    ``rbound`` (ngeom,): the largest bounding radius each geom takes in any world, where worlds carry
    bodies of their own. MJX-JAX sizes the patch of height-field cells a geom is tested against from a
    static copy of ``m``'s radii (``_impl.geom_rbound_hfield``, mjx collision_driver), so on rough ground
    a world's larger foot would miss the cells past ``m``'s patch; the patch then covers the largest.
    MJX-Warp reads each world's own ``geom_rbound``. ``solver_loop`` (``sim.warp_solver_loop``): MJX-Warp's
    solver iterations in a CUDA graph conditional node ("conditional", MuJoCo Warp's ``opt.graph_conditional``)
    or as a fixed loop of ``opt.iterations`` in which converged worlds skip ("fixed").
    """
    check_graph(graph, impl)
    if impl == "warp":
        _require_warp()
        set_warp_determinism(deterministic)
        from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

        kw = {}
        if graph is not None:
            import warp as wp

            kw["graph_mode"] = getattr(wp.JaxCallableGraphMode, graph)
        mx = mjx.put_model(m, impl=impl, device=local_device(), **kw)
        # A solver that stops at its iteration limit is the fixed-cost setting we chose (as in MJX-JAX,
        # which is silent about it); buffer overflows still warn.
        quiet = int(mx.opt._impl.warn_overflow) & ~int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
        return mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(
            warn_overflow=quiet, graph_conditional=config.check("sim.warp_solver_loop", solver_loop) == "conditional")))
    if impl != "jax":
        raise ValueError(f"put_model: resolve sim.impl {impl!r} first (backend.concrete)")
    mx = mjx.put_model(m, impl=impl, device=local_device())
    if rbound is None or m.nhfield == 0:
        return mx
    reach = np.maximum(mx._impl.geom_rbound_hfield, np.asarray(rbound, mx._impl.geom_rbound_hfield.dtype))
    return mx.replace(_impl=mx._impl.replace(geom_rbound_hfield=reach))


def put_model_of(m: Any, cfg: Any, graph: str | None = None, rbound: np.ndarray | None = None) -> mjx.Model:
    """:func:`put_model` as ``cfg`` (a concrete config) runs it: its ``sim.impl``, Warp's determinism, solver loop
    and graph capture (``sim.warp_graph``: "xla" is warp-lang's graph mode JAX, "warp" MJX's default); ``graph``,
    a benchmark's :data:`GRAPH_MODES` name, takes the place of ``sim.warp_graph``."""
    sim = cfg.sim
    if graph is None and sim.impl == "warp" and sim.warp_graph == "xla":
        graph = "JAX"
    return put_model(m, sim.impl, sim.warp_deterministic, graph, rbound=rbound, solver_loop=sim.warp_solver_loop)


def set_warp_determinism(on: bool) -> None:
    """warp-lang's determinism mode for this process (RUN_TO_RUN or its default, NOT_GUARANTEED; the
    pinned warp-lang 1.18 has both)."""
    import warp as wp

    wp.config.deterministic = wp.DeterministicMode.RUN_TO_RUN if on else wp.DeterministicMode.NOT_GUARANTEED


def make_data(m: Any) -> mjx.Data:
    """One world's MJX-JAX ``mjx.Data`` on this process's first device."""
    return mjx.make_data(m, impl="jax", device=local_device())


def local_device() -> jax.Device:
    """This process's first device. MJX's default, ``jax.devices()[0]``, belongs to process 0 in a
    multi-host run, where the other processes cannot address it."""
    return jax.local_devices()[0]


def check_devices(impl: str, n_devices: int) -> None:
    """MJX-Warp runs on one device (its contact buffer is shared by the worlds of one call)."""
    if impl == "warp" and n_devices > 1:
        raise ConfigError(f"sim.impl: 'warp' runs on one device (found {n_devices}); allowed on several: 'jax'")


# What one batched step costs, measured (fixed ms, ms per world; early exit off): a run's ceiling, its walkers all
# living the whole lifetime. CPU: 16.6 ms at 240 worlds on this project's 2-core machine
# (results/bench/2026-12-22-cpu-body-genes.md); GPU: one H100 at 3,000 and 21,000 worlds (results/bench/2026-12-21-gpu.md:
# MJX-JAX 1.81 / 5.56 ms, MJX-Warp 0.744 / 2.02 ms).
STEP_COST = {("cpu", "jax"): (0.0, 0.069), ("gpu", "jax"): (1.2, 0.000206), ("gpu", "warp"): (0.53, 0.0000705)}


def expected_seconds(impl: str, worlds: int, steps: int, platform: str | None = None) -> float | None:
    """At most how long ``steps`` batched steps of ``worlds`` worlds take on ``impl`` here (STEP_COST; None where
    nothing was measured, e.g. Warp's CPU backend)."""
    cost = STEP_COST.get((platform or jax.default_backend(), impl))
    return None if cost is None else steps * (cost[0] + cost[1] * worlds) / 1000.0


def warp_shared(fields) -> list[str]:
    """The model fields among ``fields`` that MJX-Warp reads but keeps once for all worlds.

    MuJoCo Warp batches only some model fields per world (its ``_BATCH_DIM`` table); a per-world value
    of any other field it reads would silently give every world the first world's. Fields Warp does not
    read at all (``dof_M0``: MJX-JAX's own) are not among them.
    """
    from mujoco.mjx.warp import types as warp_types

    reads, batched = warp_types._NDIM["Model"], warp_types._BATCH_DIM["Model"]
    return sorted(f for f in fields if f in reads and not batched.get(f, False))


def check_per_world(mx: mjx.Model, fields) -> None:
    """Refuse (ConfigError) per-world ``fields`` that ``mx``'s implementation would share across worlds."""
    if mx.impl != mjx.Impl.WARP:
        return
    shared = warp_shared(fields)
    if shared:
        raise ConfigError(f"sim.impl: 'warp' keeps {', '.join(shared)} once for all worlds, and this run gives "
                          "every world its own (body genes or a per-world body); allowed with them: 'jax'")


def warp_capacity(mj_model: Any) -> tuple[int, int]:
    """(contacts, constraint rows) per world for MJX-Warp's buffers: twice what MJX-JAX allocates
    statically for the same model (the maxima of its collision functions), so nothing overflows."""
    d = make_data(mj_model)
    return 2 * int(d._impl.contact.dist.shape[0]), 2 * int(d._impl.efc_J.shape[0])


def _rest_of_step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """``mjx.step`` after its position stage (``mjx.fwd_position``): velocity, actuation,
    acceleration, constraint solve and the integration (implicitfast, or Euler with
    ``sim.dampers = "solver"``), as ``mjx.forward`` + ``mjx.step``."""
    d = mjx.sensor_pos(m, d)
    d = mjx.fwd_velocity(m, d)
    d = mjx.sensor_vel(m, d)
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    if d._impl.efc_J.size == 0:
        d = d.replace(qacc=d.qacc_smooth)
    else:
        d = mjx.sensor_acc(m, mjx.solve(m, d))
    return mjx.euler(m, d) if m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER else mjx.implicit(m, d)


@dataclass(frozen=True)
class Physics:
    """How one world's step is computed by a concrete implementation (see :func:`of`).

    A step is :meth:`position` (kinematics at q_t, which the controller reads), then
    :meth:`finish` (the rest of the step). ``fused`` (``sim.step = "fused"``, MJX-JAX only) runs
    MJX's whole position stage (kinematics, collisions, constraints) once and finishes from there;
    otherwise the kinematics are computed for the controller and ``mjx.step`` computes them again.
    """

    impl: str        # "jax" | "warp"
    fused: bool
    slip: bool       # the ODE slip force is applied at q_t (sim.slip_force), which needs com_pos there
    remass: bool = False  # the controller changes the armature each step (sim.dampers = "solver")
    # MJX-Warp (sim.warp_step = "merged"): the next step's position stage runs in the step's own Warp call
    # (:func:`warp_step_then_position`), so a step is one Warp call, not three; the world's data then always
    # leaves :meth:`finish` with its position stage done, and :meth:`start` does it once for the first step.
    merged: bool = False
    # MJX-Warp (sim.warp_step = "split"): the step cut where the controller acts (:func:`warp_step_halves`): the
    # position stage is the step's own first half, computed once, and :meth:`finish` its second half.
    split: bool = False
    # MJX-Warp with sim.warp_graph = "xla": the project's Warp calls (split, merged) keep their temporary arrays
    # from call to call (:func:`kept_allocations`), so a call XLA records holds no memory nodes.
    kept: bool = False
    # MJX-Warp (sim.warp_step = "chunk"): a whole chunk of split steps in one Warp call, the controller and the
    # outcome's bookkeeping as Warp kernels (physics.warp_control, :func:`warp_chunk_call`); the episode's program
    # (rollout.make_evaluate) then loops over chunks, not steps. Other programs (trajectories) run split steps.
    chunk: bool = False

    @property
    def warp_step(self) -> str:
        """The MJX-Warp step this backend runs, as ``sim.warp_step`` names it (what a record of it says)."""
        return "merged" if self.merged else "chunk" if self.chunk else "split" if self.split else "separate"

    @property
    def contacts_per_world(self) -> bool:
        """Whether each world's contacts can be read after its step (MJX-Warp keeps one buffer for
        all worlds, so the feet are read geometrically instead: rollout.feet_touching)."""
        return self.impl == "jax"

    def position(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """The position stage at q_t that the controller reads (with ``merged``, already done: ``d`` as is)."""
        if self.merged:
            return d
        if self.split:
            return warp_step_halves(self.kept)[0](m, d)
        return self.position_stage(m, d)

    def position_stage(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """MJX's position stage of ``d`` (kinematics, and com_pos for the slip force; MJX-JAX fused: fwd_position)."""
        if self.fused:
            return mjx.fwd_position(m, d)
        d = mjx.kinematics(m, d)
        return mjx.com_pos(m, d) if self.slip else d

    def start(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """A world's data before its first step: with ``merged``, its first position stage (the later ones
        come out of each step's Warp call); otherwise ``d`` as is (every step begins with :meth:`position`)."""
        return self.position_stage(m, d) if self.merged else d

    def finish(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        """The rest of the step with ``m`` (the step's actuator gains and, with ``remass``, armature:
        the fused position stage's mass matrix is then rebuilt and factorised with it); with ``merged``
        the next step's position stage too, in the same Warp call."""
        if self.merged:
            return warp_step_then_position(self.slip, self.kept)(m, d)
        if self.split:
            return warp_step_halves(self.kept)[1](m, d)
        if not self.fused:
            return mjx.step(m, d)
        if self.remass:
            d = mjx.factor_m(m, mjx.tendon_armature(m, mjx.crb(m, d)))
        return _rest_of_step(m, d)

    def foot_contacts(self, d: mjx.Data, foot_geoms: jax.Array) -> jax.Array:
        """(2,) bool: any penetrating floor contact of foot L / R's geoms ``foot_geoms`` (2, K), read
        from a world's contacts after its step (it collided at q_t); MJX-JAX only."""
        c = d._impl.contact
        active = c.dist < 0.0
        hit = jnp.any((c.geom[:, 0, None, None] == foot_geoms) | (c.geom[:, 1, None, None] == foot_geoms), axis=-1)
        return jnp.any(active[:, None] & hit, axis=0)

    def data_batcher(self, mj_model: Any = None, capacity: tuple[int, int] | None = None
                     ) -> Callable[[mjx.Data, int], mjx.Data]:
        """``batch(data0, n)``: ``n`` copies of one world's initial data, for use inside jit.

        MJX-Warp data is allocated under ``vmap`` from the compiled ``mj_model`` (one contact buffer
        serves all worlds); its start state (qpos, qvel) is taken from ``data0``. ``capacity``: per-world
        (contacts, constraint rows) of its buffers (for benchmarks; default :func:`warp_capacity`).
        """
        def broadcast(x, n):
            return jnp.broadcast_to(x, (n,) + jnp.shape(x))

        if self.impl == "jax":
            return lambda data0, n: jax.tree.map(lambda x: broadcast(x, n), data0)
        if mj_model is None:
            raise ValueError("sim.impl = 'warp' needs the compiled MjModel (mj_model=...)")
        ncon, nefc = check_capacity(capacity) or warp_capacity(mj_model)

        def batch(data0: mjx.Data, n: int) -> mjx.Data:
            d = jax.vmap(lambda _: mjx.make_data(mj_model, impl="warp", naconmax=n * ncon, njmax=nefc))(jnp.arange(n))
            return d.replace(qpos=broadcast(data0.qpos, n).astype(d.qpos.dtype),
                             qvel=broadcast(data0.qvel, n).astype(d.qvel.dtype))

        return batch

    def overflowed(self, d: mjx.Data) -> jax.Array:
        """Whether a batch's shared buffers overflowed this step: Warp's per-world overflow bitmask
        (broadphase, narrowphase, constraint rows, ...; the solver's iteration limits are not buffer
        overflows) or its counters past their capacity; always False with MJX-JAX's static buffers."""
        if self.impl != "warp":
            return jnp.array(False)
        from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

        buffers = sum(int(f) for f in OverflowType) & ~int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
        return (jnp.any((d._impl.overflow & buffers) != 0) | jnp.any(d._impl.nacon > d._impl.naconmax)
                | jnp.any(d._impl.nefc > d._impl.njmax))


def of(cfg: Any) -> Physics:
    """The physics backend of a config (or physics spec) on this machine (``sim.impl`` resolved)."""
    impl = resolve_impl(cfg)
    remass = cfg.sim.dampers == "solver"
    # The split step's first half builds M with the model before the controller, whose armature remass then
    # changes for the step: that combination runs the three-call step, which builds M once with the step's model.
    return Physics(impl=impl, fused=cfg.sim.step == "fused" and impl == "jax", slip=cfg.sim.slip_force,
                   remass=remass, merged=impl == "warp" and cfg.sim.warp_step == "merged",
                   split=impl == "warp" and cfg.sim.warp_step in ("split", "chunk") and not remass,
                   chunk=impl == "warp" and cfg.sim.warp_step == "chunk" and not remass,
                   kept=impl == "warp" and cfg.sim.warp_graph == "xla")


# The Warp allocation functions MuJoCo Warp's step calls (results/cpu/2026-12-25-warp-step-allocations.txt), and what
# a kept array needs on each later call to be what a new one would be.
_KEPT_FUNCTIONS = ("empty", "zeros", "full", "empty_like")
_KEEPING = threading.local()  # .store, .k: the kept arrays of the Warp call running on this thread and its next request


def _kept_allocation(name: str, allocate: Callable) -> Callable:
    """``allocate`` (``wp.empty``, ...), but inside :func:`kept_allocations` the call's k-th request returns the
    array kept from its k-th request of the same shape, type and device (refilled for ``zeros`` and ``full``)."""
    signature = inspect.signature(allocate)

    def alloc(*args, **kw):
        store = getattr(_KEEPING, "store", None)
        if store is None:
            return allocate(*args, **kw)
        import warp as wp

        bound = signature.bind(*args, **kw)
        bound.apply_defaults()  # each function's own defaults (wp.empty's dtype float, wp.full's None)
        a = bound.arguments
        src = a.get("src")
        shape = tuple(src.shape) if src is not None else a["shape"]
        shape = (shape,) if isinstance(shape, int) else tuple(shape or ())
        dtype = src.dtype if src is not None else a["dtype"]
        if dtype is None:  # wp.full infers it from the value; MuJoCo Warp always names it
            raise NotImplementedError(f"kept_allocations: wp.{name} without a dtype")
        device = wp.get_device(a["device"] or (src.device if src is not None else None))
        key = (_KEEPING.k, shape, dtype, str(device))
        _KEEPING.k += 1
        arr = store.get(key)
        if arr is None:
            arr = store[key] = _allocate_outside_capture(wp, shape, dtype, device)
        if name == "zeros":
            arr.zero_()
        elif name == "full":
            arr.fill_(a["value"])
        return arr

    alloc._mjx_biped_kept = True
    return alloc


def _allocate_outside_capture(wp: Any, shape: tuple, dtype: Any, device: Any) -> Any:
    """A new array made outside any capture (:func:`outside_capture`)."""
    try:
        return outside_capture(device, lambda: wp.empty(shape, dtype=dtype, device=device))
    except RuntimeError as e:
        raise RuntimeError(f"kept_allocations: a Warp array {shape} {dtype} on {device} could not be allocated") from e


def outside_capture(device: Any, make: Callable[[], Any]) -> Any:
    """``make()``, the Warp arrays it creates allocated and filled outside any CUDA graph capture.

    Why: a Warp call's body runs while its thread's stream (XLA's) is being captured (warp-lang's graph mode), where
    an allocation becomes a memory node and a copy from a NumPy array a memcpy node that every replay repeats from
    the host address it was given, long after that temporary is freed (warp-lang says so for ``wp.array(data=...)``
    in a capture). On a CUDA device ``make`` runs on another thread and its own stream, which it waits for: warp-lang
    captures thread-locally, so another thread allocates and copies as usual. The device's current stream is the
    capturing call's while that call waits here; it is set back without a synchronisation. On a CPU too ``make`` runs
    on another thread, outside the calling thread's :func:`kept_allocations`.
    """
    import warp as wp

    device = wp.get_device(device)
    out: list = []

    def run():
        try:
            with wp.ScopedDevice(device):
                if device.is_cuda:
                    stream = wp.Stream(device)
                    with wp.ScopedStream(stream, sync_enter=False, sync_exit=False):
                        result = make()
                    stream.synchronize()
                else:
                    result = make()
            out.append(result)
        except BaseException as e:  # raised in the caller's thread below
            out.append(e)

    t = threading.Thread(target=run, name="mjx_biped-warp-outside-capture")
    t.start()
    t.join()
    if isinstance(out[0], BaseException):
        raise RuntimeError(f"Warp arrays on {device} could not be made outside the capture") from out[0]
    return out[0]


def install_kept_allocations() -> None:
    """Route MuJoCo Warp's allocations through :func:`_kept_allocation` (idempotent; outside
    :func:`kept_allocations` every call allocates as before)."""
    import warp as wp

    for name in _KEPT_FUNCTIONS:
        f = getattr(wp, name)
        if not getattr(f, "_mjx_biped_kept", False):
            setattr(wp, name, _kept_allocation(name, f))


def kept_allocations(body: Callable) -> Callable:
    """``body(m, d)`` whose Warp temporaries are kept from call to call (its own store, by request order).

    Why: one MuJoCo Warp step allocates 40 temporary arrays (25 of them its solver's context;
    results/cpu/2026-12-25-warp-step-allocations.txt). Under ``sim.warp_graph = "xla"`` XLA records each Warp call
    into its command buffers by stream capture, where an allocation becomes a memory node, and CUDA refuses a graph
    with memory nodes as a child node (graph-ab, results/gpu/2026-12-25-h100-s26/: "Failed to create a child graph
    node" with the fixed solver loop). Kept, the step allocates nothing after its first call; the first call's
    arrays are made on another thread. Safe because a call's temporaries die with it and the calls of one program
    run in order on XLA's stream; the kept arrays live as long as the body (one per Warp call kind and shape).
    """
    install_kept_allocations()
    store: dict = {}

    def keeping(m, d, *arrays):
        if getattr(_KEEPING, "store", None) is not None:
            raise RuntimeError("kept_allocations: a Warp call inside another")
        _KEEPING.store, _KEEPING.k = store, 0
        try:
            return body(m, d, *arrays)
        finally:
            _KEEPING.store = None

    return keeping


_EXTRAS = threading.local()  # a Warp call's extra arrays while MJX's generated code traces and runs it


@dataclass(frozen=True)
class HostRuns:
    """How often this process ran the Python bodies of its Warp calls, and their host seconds in all.

    Under Warp's graph mode on a GPU a body runs only while a CUDA graph is captured (a replay runs no Python:
    warp-lang keys its graphs by the call's buffer addresses), so runs that grow with the calls say that XLA hands
    the call new buffers and every call is captured again, its host time then a cost of every call; on a CPU
    every call runs its body. The bench records both per timed run (:func:`warp_host_runs`).
    """
    runs: int = 0
    seconds: float = 0.0


_HOST_RUNS = {"runs": 0, "seconds": 0.0}  # this process's tally behind warp_host_runs (diagnostic only)
_HOST_LOCK = threading.Lock()


def warp_host_runs() -> HostRuns:
    """This process's Warp call bodies' runs so far (:class:`HostRuns`)."""
    with _HOST_LOCK:
        return HostRuns(**_HOST_RUNS)


def _tallied(body: Callable) -> Callable:
    """``body`` counting its runs and host time into :func:`warp_host_runs`."""
    def run(*args):
        t0 = time.perf_counter()
        try:
            return body(*args)
        finally:
            with _HOST_LOCK:
                _HOST_RUNS["runs"] += 1
                _HOST_RUNS["seconds"] += time.perf_counter() - t0

    return run


def _warp_call(body: Callable, name: str, kept: bool = False, extras: tuple = ()) -> Callable:
    """One Warp call running ``body(m, d)`` (MuJoCo Warp functions on the model and data) where MJX-Warp's step
    runs ``mjwarp.step``; with ``kept``, its temporaries kept from call to call (:func:`kept_allocations`).
    ``extras``: the Warp annotations of arrays the call also reads and writes in place (leading axis: the
    worlds); the call is then ``(m, d, *arrays) -> (d, arrays)`` and runs ``body(m, d, *warp_arrays)``.

    How: MJX-Warp (MuJoCo 3.17.0, pinned) builds ``step`` from a generated shim (``_step_shim``: every model and
    data field in, the data fields out, then ``mjwarp.step``) and ``_step_jax_impl`` (the FFI call and its
    outputs). Both are rebuilt here from their own code with ``mjwarp.step`` standing for ``body``, so the FFI
    signature, outputs and vmap rule are MJX's own. The extra arrays are appended to the shim's signature and to
    its FFI call as in-out arguments (MJX's generated code never sees them: they pass it in ``_EXTRAS``).
    """
    from mujoco.mjx.warp import ffi
    from mujoco.mjx.warp import forward as wf

    def rebuilt(f, **names):
        g = types.FunctionType(f.__code__, {**wf.__dict__, **names}, f"{f.__name__}_{name}", f.__defaults__,
                               f.__closure__)
        g.__annotations__, g.__kwdefaults__ = dict(f.__annotations__), f.__kwdefaults__
        return g

    body = _tallied(kept_allocations(body) if kept else body)
    if not extras:
        shim = ffi.format_args_for_warp(rebuilt(wf._step_shim.__wrapped__, mjwarp=types.SimpleNamespace(step=body)))
        impl = rebuilt(wf._step_jax_impl, _step_shim=shim)

        @jax.custom_batching.custom_vmap
        @ffi.marshal_jax_warp_callable
        def step(m, d):
            return impl(m, d)

        @step.def_vmap
        @ffi.marshal_custom_vmap
        def step_vmap(unused_axis_size, is_batched, m, d):
            return step(m, d), is_batched[1]

        return step

    n = len(extras)
    names = [f"extra{i}_{name}" for i in range(n)]
    raw = rebuilt(wf._step_shim.__wrapped__,
                  mjwarp=types.SimpleNamespace(step=lambda m, d: body(m, d, *_EXTRAS.warp)))
    sig = inspect.signature(raw)
    params = list(sig.parameters.values()) + [
        inspect.Parameter(k, inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=a) for k, a in zip(names, extras)]

    def shim(*args):
        _EXTRAS.warp = args[-n:]
        try:
            return raw(*args[:-n])
        finally:
            _EXTRAS.warp = None

    shim.__signature__ = sig.replace(parameters=params)
    shim.__annotations__ = {**raw.__annotations__, **dict(zip(names, extras))}
    shim = ffi.format_args_for_warp(shim)

    def callable_with_extras(func, num_outputs, output_dims, in_out_argnames, **kw):
        """MJX's FFI callable, with the extra arrays appended to its arguments and outputs."""
        jf = ffi.jax_callable_variadic_tuple(
            func, num_outputs=num_outputs + n, in_out_argnames=set(in_out_argnames) | set(names),
            output_dims={**output_dims, **{k: x.shape for k, x in zip(names, _EXTRAS.jax)}}, **kw)

        def call(*args):
            out = jf(*args, *_EXTRAS.jax)
            _EXTRAS.jax_out = tuple(out[-n:])
            return out[:-n]

        return call

    ffi_extras = types.SimpleNamespace(**{k: getattr(ffi, k) for k in dir(ffi) if not k.startswith("__")})
    ffi_extras.jax_callable_variadic_tuple = callable_with_extras
    impl = rebuilt(wf._step_jax_impl, _step_shim=shim, ffi=ffi_extras)

    def flat(m, d, *arrays):
        # an unbatched trace: one world (a Warp vector dtype is a trailing axis in JAX)
        one = [x.ndim < a.ndim + len(getattr(a.dtype, "_shape_", ())) for x, a in zip(arrays, extras)]
        _EXTRAS.jax = tuple(x[None] if o else x for x, o in zip(arrays, one))
        try:
            d = ffi.marshal_jax_warp_callable(impl)(m, d)
            out = tuple(x[0] if o else x for x, o in zip(_EXTRAS.jax_out, one))
        finally:
            _EXTRAS.jax = _EXTRAS.jax_out = None
        return d, out

    @jax.custom_batching.custom_vmap
    def step_extras(m, d, *arrays):
        return flat(m, d, *arrays)

    @step_extras.def_vmap
    def step_extras_vmap(axis_size, is_batched, m, d, *arrays):
        arrays = tuple(x if b else jnp.broadcast_to(x, (axis_size,) + x.shape)
                       for x, b in zip(arrays, is_batched[2:]))
        held = {}

        def rule(unused_axis_size, b, m_flat, d_flat):
            d_out, held["out"] = flat(m_flat, d_flat, *arrays)
            return d_out, b[1]

        d_out, d_batched = ffi.marshal_custom_vmap(rule)(axis_size, is_batched[:2], m, d)
        return (d_out, held["out"]), (d_batched, (True,) * n)

    return step_extras


@functools.cache
def warp_step_then_position(com_pos: bool, kept: bool = False) -> Callable[[mjx.Model, mjx.Data], mjx.Data]:
    """``mjx.step`` on MJX-Warp followed by the next step's position stage (kinematics, and ``com_pos`` for
    the slip force) at q_t+1, in ONE Warp call (``sim.warp_step = "merged"``).

    Why: each Warp call inside the episode's scan is a host callback (warp-lang's FFI handler, in Python)
    that launches a CUDA graph; on one H200 at 3,000 worlds the episode's three calls per step left the GPU
    idle 236 of 851 us per step, MJX's bare step (one call) 54 of 495 (results/bench/2026-12-24-step-anatomy.md).
    The same kernels run on the same buffers in the same order as ``mjx.step`` then ``mjx.kinematics`` /
    ``mjx.com_pos`` (kinematics and com_pos read no actuator gain or armature, so the step's model serves);
    tests/test_warp.py checks the result against the three calls. (Measured: 0-3.5 % faster, not adopted:
    results/bench/2026-12-24-warp-ab.md.)
    """
    from mujoco.mjx.warp import forward as wf

    mjwarp = wf.mjwarp

    def step_then_position(m, d):
        mjwarp.step(m, d)
        mjwarp.kinematics(m, d)
        if com_pos:
            mjwarp.com_pos(m, d)

    return _warp_call(step_then_position, "then_position", kept)


@functools.cache
def warp_step_halves(kept: bool = False) -> tuple[Callable, Callable]:
    """MuJoCo Warp's step cut where the controller acts, as two Warp calls (``sim.warp_step = "split"``): the
    first half (``mjwarp.forward`` up to its control callback: the position stage with collisions and
    constraints, sensors, velocities) at q_t, then, after the controller has set the controls, the applied
    force and the step's actuator gains, the rest of ``forward`` and the integration.

    Why: today's step computes the kinematics (and com_pos) twice, once for the controller and again at the
    start of ``mjx.step``; on one H200 that stage costs 0.073 ms of a 0.736 ms step at 3,000 worlds
    (results/bench/2026-12-24-step-anatomy.md, (b')). Cut here, each kernel runs once, in ``mjwarp.step``'s own
    order, with M factorised where ``forward`` factorises it (``fwd_acceleration(factorize=True)``), not where
    MuJoCo Warp's own ``step1`` does. The first half reads no actuator gain (transmission, passive forces and
    actuator velocities only), so the model before the controller's per-step gains serves it; the second half
    takes the step's model. Sleeping, RK4 and the discrete integrator (which the biped does not use) are refused.
    """
    first, second = warp_step_bodies()
    return _warp_call(first, "first_half", kept), _warp_call(second, "second_half", kept)


@functools.cache
def warp_step_bodies() -> tuple[Callable, Callable]:
    """The two halves of :func:`warp_step_halves` as MuJoCo Warp functions ``half(m, d)`` (for a Warp call of
    one's own: :func:`warp_chunk_call`)."""
    from mujoco.mjx.third_party.mujoco_warp._src import forward as mf
    from mujoco.mjx.third_party.mujoco_warp._src import sensor, smooth, solver
    from mujoco.mjx.third_party.mujoco_warp._src.types import DisableBit, EnableBit, IntegratorType

    def supported(m):
        if m.opt.enableflags & EnableBit.SLEEP or m.opt.integrator in (IntegratorType.RK4, IntegratorType.DISCRETE):
            raise NotImplementedError("sim.warp_step = 'split': no sleeping, RK4 or discrete integrator")

    def first(m, d):  # mjwarp.forward up to its control callback
        supported(m)
        mf.fwd_position(m, d, factorize=False)
        d.sensordata.zero_()
        sensor.sensor_pos(m, d)
        mf._energy_pos(m, d)
        mf.fwd_velocity(m, d)
        sensor.sensor_vel(m, d)
        mf._energy_vel(m, d)

    def second(m, d):  # the rest of mjwarp.forward, then mjwarp.step's integration
        supported(m)
        if not (m.opt.disableflags & DisableBit.ACTUATION) and m.callback.control:
            m.callback.control(m, d)
        mf.fwd_actuation(m, d)
        mf.fwd_acceleration(m, d, factorize=True)
        solver.solve(m, d)
        if m.opt.run_rne_postconstraint or (not (m.opt.disableflags & DisableBit.SENSOR) and m.sensor_rne_postconstraint):
            smooth.rne_postconstraint(m, d)
        sensor.sensor_acc(m, d, skip_rne_postconstraint=True)
        if m.opt.integrator == IntegratorType.EULER:
            mf.euler(m, d)
        else:
            mf.implicit(m, d)

    return first, second


def warp_chunk_call(body: Callable, kept: bool = False) -> Callable:
    """One Warp call running ``body(m, d, block, gainprm, biasprm)`` (``sim.warp_step = "chunk"``:
    physics.warp_control.chunk_body), as ``(m, d, block, gainprm, biasprm) -> (d, (block, gainprm, biasprm))``:
    ``block`` (N, S) float32 each world's state, ``gainprm`` / ``biasprm`` (N, nu, 10) the step's actuator
    parameters, all read and written in place."""
    import warp as wp
    from mujoco.mjx.third_party.mujoco_warp._src.types import vec10

    return _warp_call(body, "chunk", kept, extras=(wp.array2d(dtype=float), wp.array2d(dtype=vec10),
                                                   wp.array2d(dtype=vec10)))
