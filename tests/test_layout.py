"""The package's layers: every import runs from a folder to itself or to one below it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast  # make test-fast: this module's tests are all quick

PACKAGE = Path(__file__).resolve().parents[1] / "mjx_biped"
# Lowest first; the package's own top-level modules are the ground (config, genotype, runtime,
# cpu_linalg), but for cli, the top, which may import anything, and __main__ (python -m mjx_biped), which runs it.
LAYERS = ("", "physics", "storage", "evolution", "outputs", "studies")


def _layer(module: str) -> int:
    """Rank of a dotted module name inside the package (``mjx_biped.physics.model`` -> 1)."""
    parts = module.split(".")[1:]
    if parts in (["cli"], ["__main__"]):
        return len(LAYERS)
    return LAYERS.index(parts[0]) if len(parts) > 1 and parts[0] in LAYERS else 0


def _imports(path: Path) -> set[str]:
    """Every module of the package that ``path`` imports, at any depth of its code."""
    name = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    here = name.split(".")[:-1]  # the package the module sits in (for __init__: itself)
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = here[:len(here) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else []))
            if node.level == 0 and not target.startswith("mjx_biped"):
                continue
            for alias in node.names:  # `from . import model` names a module; `from .model import X` does not
                sub = f"{target}.{alias.name}"
                found.add(sub if (PACKAGE.parent / sub.replace(".", "/")).with_suffix(".py").exists()
                          or (PACKAGE.parent / sub.replace(".", "/")).is_dir() else target)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("mjx_biped")}
    return found


def test_no_import_runs_upward():
    modules = [p for p in PACKAGE.rglob("*.py")]
    assert len(modules) > 25 and any(p.parent.name == "physics" for p in modules)
    upward = []
    for path in modules:
        name = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        for target in _imports(path):
            if _layer(target) > _layer(name):
                upward.append(f"{name} imports {target}")
    assert not upward, "imports from a lower layer to a higher one:\n" + "\n".join(sorted(upward))


def test_every_module_sits_in_a_layer():
    """A new module goes into one of the layer folders (or is one of the ground's few)."""
    ground = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__"}
    assert ground == {"cli", "__main__", "config", "genotype", "runtime", "cpu_linalg"}, ground
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders <= set(LAYERS), folders - set(LAYERS)


LEGACY = Path(__file__).resolve().parent / "data" / "legacy" / "def-e05b54a"


def test_an_experiment_saved_before_the_layout_change_still_loads():
    """tests/data/legacy/def-e05b54a: a finished tiny def evolution (2 runs x 8 x 3 generations) written by
    the flat package of commit e05b54a; its checkpoint, config and results read back under the layers."""
    import numpy as np

    from mjx_biped.evolution import checkpoint
    from mjx_biped.outputs import analysis
    from mjx_biped.storage import runs

    cfg = runs.read_config(LEGACY)
    saved, state, curves, _ = checkpoint.load_checkpoint(LEGACY / runs.CHECKPOINT, cfg)
    assert saved == cfg and int(state.generation) == cfg.ga.generations == 3 and curves.shape == (4, 2, 8)
    cond = analysis.load_condition(LEGACY.parent, LEGACY.name)
    assert cond is not None and cond.winners.shape == (2,)
    for r, w in enumerate(runs.read_winners(LEGACY)):
        assert np.float32(w["fitness"]) == state.winner_fitness[r]
        with np.load(LEGACY / f"run_{r:03d}" / "population.npz") as pop:
            assert np.array_equal(pop["genomes"], np.asarray(state.genomes[r]))
