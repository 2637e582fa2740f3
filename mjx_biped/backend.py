"""Which MJX implementation runs a config on this machine, and its model placement.

``sim.impl = "auto"`` (the default) resolves here, once per evaluator: MJX-Warp on one NVIDIA GPU
when warp-lang is installed and the config supports Warp (flat ground), MJX-JAX otherwise. The
experiment's saved config keeps "auto"; the implementation used is in each run's config.json
(``impl``) and in the progress header.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
from mujoco import mjx

from .config import ConfigError, ExperimentConfig

NAMES = {"jax": "MJX-JAX", "warp": "MJX-Warp"}


def warp_installed() -> bool:
    from mujoco.mjx import warp as mjx_warp

    return bool(mjx_warp.WARP_INSTALLED)


def resolve_impl(cfg: ExperimentConfig) -> str:
    """The concrete implementation ("jax" or "warp") for ``cfg.sim.impl`` on this process's devices."""
    if cfg.sim.impl != "auto":
        return cfg.sim.impl
    nvidia = jax.default_backend() == "gpu" and "nvidia" in jax.devices()[0].device_kind.lower()
    if nvidia and jax.device_count() == 1 and cfg.sim.terrain == "flat" and warp_installed():
        return "warp"
    return "jax"


def concrete(cfg: ExperimentConfig) -> ExperimentConfig:
    """``cfg`` with ``sim.impl`` resolved."""
    impl = resolve_impl(cfg)
    return cfg if impl == cfg.sim.impl else dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, impl=impl))


def put_model(m: Any, impl: str) -> mjx.Model:
    """``mjx.put_model`` for a concrete ``sim.impl``; a missing warp-lang is reported as a config error."""
    if impl == "warp":
        if not warp_installed():
            raise ConfigError("sim.impl: 'warp' needs warp-lang (pip install 'mujoco-mjx[warp]'); "
                              "allowed without it: 'jax', 'auto'")
        from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

        mx = mjx.put_model(m, impl=impl)
        # A solver that stops at its iteration limit is the fixed-cost setting we chose (as in MJX-JAX,
        # which is silent about it); buffer overflows still warn.
        quiet = int(mx.opt._impl.warn_overflow) & ~int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
        return mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(warn_overflow=quiet)))
    if impl != "jax":
        raise ValueError(f"put_model: resolve sim.impl {impl!r} first (backend.concrete)")
    return mjx.put_model(m, impl=impl)
