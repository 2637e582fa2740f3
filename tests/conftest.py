"""Shared, session-scoped fixtures: a few fixed shapes so each MJX program compiles once."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mjx_biped import runtime

# Tests build dozens of small programs and run each for a few hundred steps: LLVM at -O0 builds a tiny
# evolution's rollout in 41 s instead of 60 s and runs it ~3x slower (1.0 -> 3.5 s a generation), a net gain
# at these sizes (results/cpu/test-suite-times.md). The same HLO; the tiny run printed the same fitness. -O1
# (builds 23 s, runs 0.22 s a generation) made the whole suite slower, 34.2 against 28.5 min cold: most of its
# time is spent building programs, not running them (test-suite-times.md, 2026-12-24). Child
# processes and xdist workers inherit it through XLA_FLAGS. MJX_BIPED_TEST_FULL_OPT=1 keeps XLA's defaults (both flags below).
# XLA's newer CPU fusion emitters (MLIR) build the same program ~40 % slower than its older emitters: the tiny
# evolution's XLA compile 13.6 against 8.3 s, the same fitness to the last printed digit and no slower to run
# (scripts/evidence/xla_opt_level.py, test-suite-times.md 2026-12-25). Tests only: the product keeps XLA's defaults.
if not os.environ.get("MJX_BIPED_TEST_FULL_OPT"):
    runtime.add_xla_flag("--xla_backend_optimization_level=0")
    runtime.add_xla_flag("--xla_cpu_use_fusion_emitters=false")
runtime.configure(os.environ.get("MJX_BIPED_CACHE") or Path(__file__).resolve().parents[1] / ".jax_cache",
                  rendering=True)

# Tiny shape shared by every test that simulates: 2 runs x 10 walkers, 1 s (200 steps).
# Elites are re-simulated so that every generation has one shape (one compile per program); the
# default (elites keep their outcome) has its own test in test_experiment.py.
TINY = {"runs": 2, "ga.population": 10, "ga.generations": 3, "sim.lifetime": 1.0, "sim.chunk_steps": 50,
        "checkpoint_every": 1, "condition": "tiny", "ga.reevaluate_elites": True}


# A worker's memory maps above which a finished file's compiled programs are freed (runtime.release_programs).
# An xdist worker runs dozens of files: one that kept every program reached 33,609 maps and its next program's
# load failed ("Cannot allocate memory", Linux allows 65,530; what else ran short is not known); a file adds at
# most ~12,000-15,000 here, so a worker stays near 25,000 at most. Below the mark programs stay for the next
# file (freeing after every file cost ~1,300 more cache loads, ~6 % of the workers' time).
RELEASE_ABOVE_MAPS = 10_000


@pytest.fixture(scope="module", autouse=True)
def _release_programs_after_a_file_past_the_mark():
    yield
    maps = runtime.memory_maps()
    if maps is None or maps > RELEASE_ABOVE_MAPS:
        runtime.release_programs()


@pytest.fixture(scope="session")
def tiny_cfg():
    from mjx_biped import config

    return config.resolve(overrides=TINY)


@pytest.fixture(scope="session")
def built(tiny_cfg):
    from mjx_biped.physics import model

    return model.build(tiny_cfg)


@pytest.fixture(scope="session")
def evaluator(tiny_cfg):
    from mjx_biped.evolution.evaluator import make_evaluator

    return make_evaluator(tiny_cfg)


@pytest.fixture(scope="session")
def trajectory(tiny_cfg, built):
    from mjx_biped.physics import rollout

    return rollout.make_trajectory(tiny_cfg, built[1], tiny_cfg.n_steps)


def pytest_collection_modifyitems(config, items):
    """Tests marked ``gpu`` run only where JAX's default backend is a GPU (``pytest -m gpu`` there)."""
    marked = [item for item in items if "gpu" in item.keywords]
    if not marked:
        return
    import jax

    if jax.default_backend() != "gpu":
        skip = pytest.mark.skip(reason="needs a GPU (pytest -m gpu on a GPU machine: scripts/gpu_run.sh gpu-tests)")
        for item in marked:
            item.add_marker(skip)


def random_genomes(rng, shape, sigma=0.03):
    """Paper-layout genomes drawn like the GA's initial population (genotype.random_genomes)."""
    from mjx_biped import genotype

    return genotype.random_genomes(rng, shape, genotype.Layout(), sigma)


def put_alone(m, like):
    """``mjx.put_model(m)`` of a body compiled alone, in the same trace as ``like`` (the table body's MJX model).

    MJX keeps a static copy of the geoms' bounding radii (``_impl.geom_rbound_hfield``) that it reads only
    for geoms paired with a height field (the size of their patch of cells); every other entry is set to
    ``like``'s, so bodies of one topology share one compiled program instead of a trace each (~4 s here).
    The entries MJX reads stay ``m``'s own."""
    import numpy as np
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver

    mx = mjx.put_model(m)
    rb = np.array(like._impl.geom_rbound_hfield)
    own = [g for key, pairs in collision_driver._geom_groups(mx).items() if key.subgrid_size for p in pairs
           for g in p[:2]]
    rb[own] = mx._impl.geom_rbound_hfield[own]
    return mx.replace(_impl=mx._impl.replace(geom_rbound_hfield=rb))


# MJX_BIPED_TEST_PROFILE=FILE: one JSON line per test phase (setup, call) with its XLA compiles (builds and
# cache loads) and their seconds, the worker (pid) and its memory after the phase (RSS, maps), to find the tests that
# build programs of their own and a worker that grows (results/cpu/test-suite-times.md).
_PROFILE = os.environ.get("MJX_BIPED_TEST_PROFILE")
if _PROFILE:
    import json
    import time

    def _memory():
        """This worker's resident memory (MiB) and memory maps, where /proc has them (a long worker's growth)."""
        try:
            with open("/proc/self/statm") as f:
                rss = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
        except OSError:
            return {}
        return {"rss_mb": round(rss), "maps": runtime.memory_maps()}

    def _profiled(item, when):
        t0 = time.perf_counter()
        with runtime.compile_events() as xla:
            yield
        with open(_PROFILE, "a") as f:
            f.write(json.dumps({"test": item.nodeid, "when": when, "wall": round(time.perf_counter() - t0, 2),
                                "compiles": xla.requests, "cache_hits": xla.cache_hits,
                                "compile_s": round(xla.seconds, 2), "pid": os.getpid(), **_memory()}) + "\n")

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_call(item):
        yield from _profiled(item, "call")

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_setup(item):
        yield from _profiled(item, "setup")
