"""Albatross bodies, the leg-length gene as batched model fields, preloading and condition groups."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from conftest import TINY, put_alone, random_genomes
from mjx_biped import config, genotype
from mjx_biped.evolution import experiment
from mjx_biped.physics import model, native, rollout

MULTS = (1.0, 1.37, 1.81, 2.0)


def _cfg(body, **over):
    return config.resolve(overrides={**TINY, "body.morphology": body, **over})


def _gid(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


@pytest.mark.parametrize("body,leg_gene", [("sq", False), ("bt", False), ("sq", True), ("bt", True)])
def test_body_builds_and_stands_without_nan(body, leg_gene):
    cfg = _cfg(body, **{"body.leg_gene": leg_gene})
    for mult in (1.0, 2.0) if leg_gene else (1.0,):
        m, idx = model.build(cfg, mult)
        traj = native.replay(m, idx, cfg, np.zeros(114, np.float32), n_steps=40, stop_on_done=False)
        assert np.isfinite(traj.qpos).all() and not traj.fell
        assert traj.qpos[-1, 2] > 0.1  # still up after 0.2 s


def test_albatross_body_tables():
    sq, _ = model.build(_cfg("sq"))
    bt, _ = model.build(_cfg("bt"))
    assert np.isclose(sq.geom_size[_gid(sq, "sphere"), 0], 0.4) and np.isclose(bt.geom_size[_gid(bt, "sphere"), 0], 20.0)
    assert np.allclose(2 * sq.geom_size[_gid(sq, "base")], [0.3, 0.3, 0.05])
    assert np.isclose(2 * bt.geom_size[_gid(bt, "foot_R"), 0], 0.10)  # shortened feet
    assert np.isclose(2 * sq.geom_size[_gid(sq, "thigh_R"), 2], 0.1575)
    assert np.isclose(2 * bt.geom_size[_gid(bt, "shank_R"), 2], 0.2457)
    d = mujoco.MjData(bt)
    mujoco.mj_kinematics(bt, d)
    # bt: sphere bottom 0.1 m above the floor, counterweight between the legs at z = 0.15.
    sph = _gid(bt, "sphere")
    assert np.isclose(d.geom_xpos[sph, 2] - 20.0, 0.1, atol=1e-6)
    assert np.isclose(d.geom_xpos[_gid(bt, "counterweight"), 2], 0.15, atol=1e-6)
    # bt inverted knees: the knee range allows positive (forward) flexion.
    kr = bt.jnt_range[mujoco.mj_name2id(bt, mujoco.mjtObj.mjOBJ_JOINT, "knee_R")]
    assert np.allclose(np.degrees(kr), [-90, 45])
    # Total masses: walker 10.99 + sphere 0.001 + base 5 (sq); + 1e-5 + 10 (bt).
    assert np.isclose(sq.body_subtreemass[1], 15.991, atol=1e-3) and np.isclose(bt.body_subtreemass[1], 20.99001, atol=1e-4)


@pytest.mark.parametrize("body", ["sq", "bt"])
def test_attachments_never_trigger_a_fall(body):
    """Tipped over onto its sphere, the walker touches the floor only with exempt geoms."""
    cfg = _cfg(body)
    m, idx = model.build(cfg)
    q = m.qpos0.copy()
    tilt = 1.2
    q[3:7] = [np.cos(tilt / 2), 0, np.sin(tilt / 2), 0]
    q[2] += 0.05
    touched = set()

    def watch(mm, dd, t):
        for i in range(dd.ncon):
            pair = (dd.contact[i].geom1, dd.contact[i].geom2)
            touched.update({mujoco.mj_id2name(mm, mujoco.mjtObj.mjOBJ_GEOM, g) for g in pair})

    traj = native.replay(m, idx, cfg, np.zeros(114, np.float32), n_steps=300, qpos0=q, frame_callback=watch)
    assert not traj.fell and traj.steps == 300
    assert "sphere" in touched


def test_leg_multiplier_is_clamped():
    lf = model.LegFields(_cfg("sq", **{"body.leg_gene": True}))
    a, b = lf(np.array([2.7, 0.2])), lf(np.array([2.0, 1.0]))
    assert set(a) == set(lf.fields) and "body_invweight0" in a
    for f in lf.fields:
        assert np.array_equal(a[f], b[f])


@pytest.mark.parametrize("body,leg_gene", [("sq", True), ("bt", True), ("bt", False)])
def test_batched_fields_equal_individually_compiled_models(body, leg_gene):
    cfg = _cfg(body, **{"body.leg_gene": leg_gene})
    lf = model.LegFields(cfg)
    fields = lf(np.array(MULTS))
    for i, k in enumerate(MULTS):
        ref, _ = model.build(cfg, k)
        mx_ref = mjx.put_model(ref)
        for f in mx_ref.__dataclass_fields__:
            v = getattr(mx_ref, f)
            if isinstance(v, jax.Array) and hasattr(ref, f) and getattr(ref, f).size:
                got = fields[f][i] if f in fields else getattr(lf.m1, f)
                assert np.allclose(got, getattr(ref, f), rtol=1e-6, atol=1e-7), f"{f} at multiplier {k}"
    # The multiplier really reaches the physics: legs and start height scale.
    th = _gid(lf.m1, "thigh_R")
    assert np.allclose(fields["geom_size"][:, th, 2] / fields["geom_size"][0, th, 2], MULTS)


@pytest.mark.slow
def test_batched_model_trajectory_equals_compiled_models():
    """One vmapped MJX program over per-world fields vs MJX on each individually compiled model."""
    cfg = _cfg("bt", **{"body.leg_gene": True, "sim.lifetime": 0.5})
    lf = model.LegFields(cfg)
    mx = mjx.put_model(lf.m1)
    mb, axes = model.batch_model(mx, lf(np.array(MULTS)))
    traj = rollout.make_trajectory(cfg, lf.idx, cfg.n_steps)
    w = genotype.weights(jnp.asarray(random_genomes(np.random.default_rng(3), (len(MULTS),))), genotype.Layout())
    d0 = mjx.make_data(mx)
    batched = jax.jit(jax.vmap(traj, in_axes=(axes, 0, 0)))(mb, jax.vmap(lambda q: d0.replace(qpos=q))(mb.qpos0), w)[0]
    for i, k in enumerate(MULTS):
        mk = put_alone(model.build(cfg, k)[0], mx)
        single = traj(mk, mjx.make_data(mk), w[i])[0]
        assert np.allclose(np.asarray(batched[i]), np.asarray(single), atol=2e-5), f"multiplier {k}"


def _fake_experiment(path, n_runs, rng):
    winners = []
    for r in range(n_runs):
        d = path / f"run_{r:03d}"
        d.mkdir(parents=True)
        g = random_genomes(rng, ())
        winners.append(g)
        (d / "winner.json").write_text(json.dumps({"run": r, "fitness": 1.0, "generation": 3,
                                                    "genome": g.tolist(), "body": [1.0, 0.01]}))
    (path / "summary.json").write_text(json.dumps({"complete": True, "generations_target": 3,
                                                   "runs": [{"run": r, "generations": 3} for r in range(n_runs)]}))
    return np.array(winners)


@pytest.mark.slow
def test_preloaded_run_starts_from_the_named_winner(tmp_path):
    src = _fake_experiment(tmp_path / "src", 2, np.random.default_rng(9))
    cfg = config.resolve(overrides={**TINY, "ga.generations": 0, "preload": str(tmp_path / "src"),
                                    "body.morphology": "sq", "body.leg_gene": True})
    experiment.evolve(cfg, tmp_path / "p", log=lambda s: None)
    for r in range(2):
        pop = np.load(tmp_path / "p" / f"run_{r:03d}" / "population.npz")
        assert np.array_equal(pop["genomes"], np.broadcast_to(src[r], pop["genomes"].shape))
        assert np.all(pop["body"][:, 0] == 1.0)


def test_preload_missing_or_too_few_runs_fails_at_once(tmp_path, capsys, monkeypatch):
    from mjx_biped import cli, runtime

    monkeypatch.setattr(runtime, "configure", lambda *a, **k: (_ for _ in ()).throw(AssertionError("computed")))
    assert cli.main(["evolve", "configs/sq-p.toml", "--preload", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "preload:" in err and "no summary.json" in err
    _fake_experiment(tmp_path / "two", 2, np.random.default_rng(0))
    assert cli.main(["evolve", "configs/sq-p.toml", "--preload", str(tmp_path / "two")]) == 2
    assert "has 2 runs, 20 needed" in capsys.readouterr().err


@pytest.mark.slow
def test_conditions_of_one_topology_batch_together(tmp_path):
    """sq and sq-r evolved in one batched rollout give the results of evolving them apart."""
    a = config.resolve(overrides={**TINY, "condition": "sq", "body.morphology": "sq", "ga.generations": 2})
    b = config.resolve(overrides={**TINY, "condition": "sq-r", "body.morphology": "sq", "body.leg_gene": True,
                                  "ga.generations": 2, "seed": 4})
    experiment.evolve_group([a, b], [tmp_path / "ga", tmp_path / "gb"], log=lambda s: None)
    experiment.evolve(a, tmp_path / "aa", log=lambda s: None, per_world_fields=True)
    experiment.evolve(b, tmp_path / "ab", log=lambda s: None)
    experiment.evolve(a, tmp_path / "as", log=lambda s: None)  # shared-model fast path
    for grouped, alone in (("ga", "aa"), ("gb", "ab"), ("ga", "as")):
        for r in range(2):
            x, y = (np.load(tmp_path / d / f"run_{r:03d}" / "population.npz") for d in (grouped, alone))
            # Same GA trajectory (selection saw the same ranking) ...
            if alone != "as":
                assert np.array_equal(x["genomes"], y["genomes"]) and np.array_equal(x["body"], y["body"])
            # ... and fitness equal to float rounding: XLA-CPU picks batch-size-dependent kernels,
            # so a 40-world batch rounds differently from a 20-world one (not bit for bit).
            assert np.allclose(x["fitness"], y["fitness"], rtol=1e-4, atol=1e-4), (grouped, alone)
