"""Other optimisers (ga.strategy, mjx_biped.evolution.strategies): every evosax strategy evolves, checkpoints and resumes
bit for bit through the real generation loop; bad names and parameters are refused before compute; the
paper's GA is called unchanged."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import TINY
from mjx_biped.evolution import checkpoint, evaluator, experiment, ga, strategies
from mjx_biped.evolution.watchdog import NO_STALL
from mjx_biped import cli, config, genotype
from mjx_biped.physics import rollout
from mjx_biped.storage import store
from mjx_biped.studies import sweep

EVOSAX = [name for name, s in config.STRATEGIES.items() if s.family != "paper"]
# A tiny evolution: 2 runs x 8, 3 generations, a checkpoint every generation.
SMALL = {"runs": 2, "ga.population": 8, "ga.generations": 3, "checkpoint_every": 1, "condition": "small"}


class Scorer:
    """Stands in for the MJX rollout (no physics: a smooth score of the genotypes, and one world of every run
    non-finite), so that each strategy goes through the real loop, checkpoints and resume in seconds."""

    impl = "jax"
    shard = SimpleNamespace(n_devices=1)

    def __init__(self, cfgs, per_world_fields=None):
        pass

    def __call__(self, genomes, bodies):
        out = []
        for g, b in zip(genomes, bodies):
            g, b = np.asarray(g, np.float64), np.asarray(b, np.float64)
            f = (1.0 - np.sum((g - 0.04) ** 2, -1) - (b[..., 0] - 1.6) ** 2).astype(np.float32)
            f[:, -1] = -np.inf
            zero = np.zeros(f.shape, np.int32)
            out.append(rollout.Outcome(fitness=f, fell=f < 0.5, nonfinite=~np.isfinite(f), steps=zero + 10,
                                       foot_steps=zero))
        return out


@pytest.fixture
def scorer(monkeypatch):
    monkeypatch.setattr(evaluator, "Evaluator", Scorer)
    monkeypatch.setattr(evaluator, "preflight", lambda cfgs, worlds: {})


def _files(d):
    return sorted(p.relative_to(d) for p in d.rglob("*") if p.is_file() and p.name != ".lock")


def _same_files(a, b):
    """Every result file of two experiment directories equal (timings and the process's versions aside)."""
    assert _files(a) == _files(b)
    for f in _files(a):
        if f.suffix == ".npz":
            za, zb = np.load(a / f), np.load(b / f)
            assert za.files == zb.files
            for k in za.files:
                x, y = za[k], zb[k]
                assert k in ("elapsed", "checksum") or np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (f, k)
        elif f.suffix == ".json":
            clean = lambda d: {k: v for k, v in d.items() if k not in ("elapsed", "versions")}
            assert clean(json.loads((a / f).read_text())) == clean(json.loads((b / f).read_text())), f
        else:
            assert (a / f).read_bytes() == (b / f).read_bytes(), f


@pytest.mark.parametrize("name", EVOSAX)
def test_each_strategy_evolves_and_resumes_bit_identically(tmp_path, scorer, name):
    cfg = config.resolve(overrides={**SMALL, "ga.strategy": name, "body.leg_gene": True})
    quiet = lambda s: None
    experiment.evolve(cfg, tmp_path / "a", log=quiet, stall=NO_STALL)
    experiment.evolve(cfg, tmp_path / "b", log=quiet, stall=NO_STALL, stop_after=1)
    experiment.evolve(cfg, tmp_path / "b", log=quiet, stall=NO_STALL, resume=True)
    _same_files(tmp_path / "a", tmp_path / "b")
    pop = np.load(tmp_path / "a/run_000/population.npz")
    g, legs = pop["genomes"], pop["body"][:, genotype.LEG_MULTIPLIER]
    assert np.isfinite(g).all() and ((legs >= 1) & (legs <= 2)).all()  # the NaN told for -inf stays out
    # Only the optimised genes move: each run's other genes (sigma included) are its first individual's.
    fixed = np.setdiff1d(np.arange(g.shape[1]), strategies.genes(cfg))
    assert (g[:, fixed] == g[0, fixed]).all() and not (g[:, strategies.genes(cfg)] == g[0, strategies.genes(cfg)]).all()
    meta = json.loads((tmp_path / "a/run_000/config.json").read_text())
    assert meta["versions"]["evosax"] == strategies.EVOSAX and meta["config"]["ga"]["strategy"] == name
    ckpt = np.load(tmp_path / "a/checkpoint.npz")
    assert any(k.startswith("state.es.") for k in ckpt.files) and ckpt["elites.fitness"].shape == (2, 0)


MORPH = {"thigh": {"lo": 0.8, "hi": 1.5}, "foot_mass": {"lo": 0.9, "hi": 1.05}}


@pytest.mark.parametrize("name", EVOSAX)
def test_each_strategy_evolves_body_genes_within_their_ranges(tmp_path, scorer, name):
    """[morph] genes are search coordinates of every evosax strategy: their values move (the scorer pulls the
    first gene, foot_mass, to 1.6, past its range's 1.05), are put back into their ranges as the paper GA puts them back (counted
    in body.csv), their mutation rates stay; a run stopped and resumed is the same run."""
    cfg = config.resolve({"morph": MORPH}, {**SMALL, "ga.strategy": name, "ga.generations": 4})
    assert strategies.search(cfg).dims == len(strategies.genes(cfg)) + 2
    quiet = lambda s: None
    experiment.evolve(cfg, tmp_path / "a", log=quiet, stall=NO_STALL)
    experiment.evolve(cfg, tmp_path / "b", log=quiet, stall=NO_STALL, stop_after=1)
    experiment.evolve(cfg, tmp_path / "b", log=quiet, stall=NO_STALL, resume=True)
    _same_files(tmp_path / "a", tmp_path / "b")
    lay = genotype.body_layout_of(cfg)
    for r in ("run_000", "run_001"):
        body = np.load(tmp_path / f"a/{r}/population.npz")["body"]
        v = lay.values(body)
        assert ((v >= np.array(lay.lo)) & (v <= np.array(lay.hi))).all()
        assert (v != 1.0).any(axis=0).all()  # both genes searched: they left their start value
        assert (lay.sigmas(body) == lay.sigmas(body)[0]).all()  # the strategy adapts its own step size
    head, *rows = (row.split(",") for row in (tmp_path / "a/run_000/body.csv").read_text().splitlines())
    repaired = sum(int(row[head.index("repaired")]) for row in rows)
    # a value at the bound was put back there (a sample exactly on it has probability 0), and counted
    at_bound = any(float(row[head.index("foot_mass_max")]) == np.float32(1.05) for row in rows)
    assert (repaired > 0) == at_bound, rows


@pytest.mark.fast
def test_frozen_body_genes_are_not_searched():
    cfg = config.resolve({"morph": {**MORPH, "frozen": True}}, {**SMALL, "ga.strategy": "CMA_ES"})
    assert strategies.body_genes(cfg) == () and strategies.search(cfg).dims == len(strategies.genes(cfg))


@pytest.mark.slow
def test_a_real_walker_evolution_with_cma_es_resumes_bit_identically(tmp_path):
    """The same through the MJX rollout (the TINY shape of the other tests: its program is compiled once)."""
    cfg = config.resolve(overrides={**TINY, "ga.strategy": "CMA_ES", "ga.generations": 1})
    quiet = lambda s: None
    experiment.evolve(cfg, tmp_path / "a", log=quiet)
    experiment.evolve(cfg, tmp_path / "b", log=quiet, stop_after=0)
    experiment.evolve(cfg, tmp_path / "b", log=quiet, resume=True)
    _same_files(tmp_path / "a", tmp_path / "b")
    s = json.loads((tmp_path / "a/summary.json").read_text())
    assert s["complete"] and all(np.isfinite(r["winner_fitness"]) for r in s["runs"])


@pytest.mark.fast
def test_genes_each_strategy_optimises():
    paper = config.resolve()
    read = strategies.genes(paper)
    lay = genotype.Layout()
    assert len(read) == 18  # 6 controllers x (own angle, own rate, bias)
    assert all(lay.mask().reshape(-1)[i] for i in read) and not {i % lay.n_inputs for i in read} & {lay.sigma}
    assert len(strategies.genes(config.resolve(overrides={"es.genes": "all"}))) == 6 * 18
    assert len(strategies.genes(config.resolve(overrides={"body.lateral": True}))) == 7 * 3
    assert len(strategies.genes(config.resolve(overrides={"controller.inputs": "full"}))) == 6 * 15
    assert strategies.search(config.resolve(overrides={"body.leg_gene": True})).dims == 19


def test_the_paper_ga_is_called_unchanged():
    cfg = config.resolve(overrides={**SMALL, "ga.strategy": "paper_ga"})
    lay, key = genotype.layout_of(cfg), jax.random.PRNGKey(4)
    a, b = ga.init(key, cfg.ga, cfg.runs, lay), strategies.init(key, cfg)
    assert type(b) is ga.GAState and jax.tree.all(jax.tree.map(jnp.array_equal, a, b))
    fit = jnp.arange(16.0).reshape(2, 8)
    ta, oa = ga.tell(a, a.genomes, a.legs, fit, cfg.ga)
    tb, ob = strategies.tell(b, b.genomes, b.legs, fit, cfg)
    assert jnp.array_equal(oa, ob) and jax.tree.all(jax.tree.map(jnp.array_equal, ta, tb))
    g, legs, same, repaired = strategies.ask(key, tb, cfg)
    assert same is tb and all(jnp.array_equal(x, y) for x, y in zip((g, legs, repaired), ga.ask(key, ta, cfg.ga, lay)))
    assert strategies.kept_elites(cfg.ga) == ga.sizes(cfg.ga)[1] > 0
    assert strategies.kept_elites(config.resolve(overrides={"ga.strategy": "CMA_ES"}).ga) == 0


@pytest.mark.parametrize("over, message", [
    ({"ga.strategy": "CMA"}, "ga.strategy: 'CMA' is not one of paper_ga, CMA_ES"),
    ({"ga.strategy": "CMA_ES", "es.std_init": 0.0}, "es.std_init: 0.0 is out of range (0.0, 10.0]"),
    ({"ga.strategy": "Open_ES", "es.learning_rate": -1}, "es.learning_rate: -1.0 is out of range"),
    ({"ga.strategy": "PGPE", "ga.population": 9}, "ga.population: 9 must be even with ga.strategy 'PGPE'"),
    ({"es.genes": "some"}, "es.genes: 'some' is not one of read, all"),
])
def test_bad_names_and_parameters_are_refused_before_compute(tmp_path, capsys, over, message):
    with pytest.raises(config.ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        config.resolve(overrides=over)
    sets = [x for k, v in over.items() for x in ("--set", f"{k}={v}")]
    assert cli.main(["evolve", "configs/def.toml", *sets, "--out", str(tmp_path / "x")]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_without_evosax_the_strategy_is_refused_with_the_install_line(tmp_path, capsys, monkeypatch):
    def missing(name):
        raise strategies.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(strategies.metadata, "version", missing)
    strategies.require([config.resolve()])  # the paper GA needs no evosax
    assert cli.main(["evolve", "configs/def.toml", "--set", "ga.strategy=SNES", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "ga.strategy: 'SNES' needs evosax" in err and 'pip install "evosax==0.3.2"' in err
    assert not (tmp_path / "x").exists()
    monkeypatch.setattr(strategies.metadata, "version", lambda name: "0.2.0")
    with pytest.raises(config.ConfigError, match="adapted to evosax 0.3.2; this Python has evosax 0.2.0"):
        strategies.require([config.resolve(overrides={"ga.strategy": "SNES"})])


def test_damaged_and_foreign_strategy_checkpoints_are_refused(tmp_path, scorer):
    cfg = config.resolve(overrides={**SMALL, "ga.strategy": "SNES"})
    experiment.evolve(cfg, tmp_path / "a", log=lambda s: None, stall=NO_STALL)
    ckpt = tmp_path / "a/checkpoint.npz"
    state = checkpoint.load_checkpoint(ckpt, cfg)[1]
    assert isinstance(state, strategies.StrategyState)
    longer = strategies.retarget(state, dataclasses.replace(cfg.ga, generations=30))  # resume --set ga.generations=30
    assert isinstance(longer, strategies.StrategyState) and longer.es is state.es and int(longer.winner_generation[0]) == -1
    other = config.resolve(overrides={**SMALL, "ga.strategy": "CMA_ES"})
    with pytest.raises(store.CheckpointError, match=r"belongs to another config \(differs in ga.strategy"):
        checkpoint.load_checkpoint(ckpt, other)
    z = dict(np.load(ckpt))
    for name, change, why in (("lacks", lambda z: z.pop("state.es.std"), "lacks state.es.std"),
                              ("shape", lambda z: z.update({"state.es.std": z["state.es.std"][:1]}), "state.es.std (1,"),
                              ("dtype", lambda z: z.update({"state.es.std": z["state.es.std"].astype(np.float64)}),
                               "state.es.std is float64, expected float32")):
        d = dict(z)
        change(d)
        d.pop("checksum")
        d["checksum"] = np.array(store._checksum(d))  # a consistent but foreign file, not a flipped byte
        np.savez(tmp_path / f"{name}.npz", **d)
        with pytest.raises(store.DamagedCheckpoint, match=re.escape(why)):
            checkpoint.load_checkpoint(tmp_path / f"{name}.npz", cfg)
    shutil.copy(ckpt, tmp_path / "a/checkpoint.prev.npz")  # the fallback still resumes
    (tmp_path / "a/checkpoint.npz").write_bytes(b"PK\x03\x04 damaged")
    _, (_, state, _, _), _ = checkpoint.resume_point(tmp_path / "a", cfg, lambda s: None)
    assert isinstance(state, strategies.StrategyState)


def test_saved_configs_without_a_strategy_load_as_the_paper_ga():
    d = config.resolve().to_dict()
    del d["ga"]["strategy"], d["es"]
    old = config.from_dict(d)
    assert old.ga.strategy == "paper_ga" and old.es == config.ESConfig()


def test_a_sweep_over_strategies_is_one_batch(tmp_path):
    p = sweep.plan("configs/def.toml", ["ga.strategy=paper_ga,CMA_ES,Open_ES", "es.std_init=0.03,0.05"],
                   {"runs": 2, "ga.population": 8})
    assert len(p.points) == 6 and len(p.batches) == 1  # one compiled rollout for every optimiser
    assert p.baseline == "strategy=paper_ga,std_init=0.03"
    assert {pt.cfg.ga.strategy for pt in p.points} == {"paper_ga", "CMA_ES", "Open_ES"}
