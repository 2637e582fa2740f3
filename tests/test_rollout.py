"""The batched MJX episode: per-individual equivalence, native reference, termination, NaN handling."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import random_genomes
from mjx_biped.physics import native, rollout
from mjx_biped import genotype


@pytest.fixture(scope="module")
def genomes(tiny_cfg):
    return random_genomes(np.random.default_rng(0), (tiny_cfg.runs, tiny_cfg.ga.population))


@pytest.fixture(scope="module")
def batched(evaluator, genomes):
    return evaluator([jnp.asarray(genomes)], [None])[0]


def _episode_from_trajectory(traj_fn, evaluator, idx, genome):
    w = genotype.weights(jnp.asarray(genome), genotype.Layout())
    qpos, fallen = (np.asarray(a) for a in traj_fn(evaluator.mx, evaluator.data0, w))
    end = int(np.argmax(fallen)) + 1 if fallen.any() else len(fallen)
    return float(rollout.hip_block_x(jnp.asarray(qpos[end]), idx)), bool(fallen.any()), end


def test_batched_rollout_equals_single_world_rollouts(batched, genomes, trajectory, evaluator, built):
    """Every world of the (runs x population) vmapped rollout behaves as if simulated alone."""
    _, idx = built
    r, p = genomes.shape[:2]
    for i in range(r):
        for j in range(0, p, 3):
            fit, fell, steps = _episode_from_trajectory(trajectory, evaluator, idx, genomes[i, j])
            assert int(batched.steps[i, j]) == steps
            assert bool(batched.fell[i, j]) == fell
            # To XLA:CPU's batch-layout rounding (~1e-5 m after 1 s, results/cpu/batch-position-rounding.txt).
            assert np.isclose(float(batched.fitness[i, j]), fit, rtol=0, atol=5e-5)


def test_mjx_matches_native_mujoco(genomes, trajectory, evaluator, built, tiny_cfg):
    """Same model, same controller code: MJX float32 vs MuJoCo C float64 over 1 s (200 steps)."""
    m, idx = built
    for g in genomes[0, :3]:
        q_mjx = np.asarray(trajectory(evaluator.mx, evaluator.data0, genotype.weights(jnp.asarray(g), genotype.Layout()))[0])
        nat = native.replay(m, idx, tiny_cfg, g, n_steps=len(q_mjx) - 1, stop_on_done=False)
        err = np.abs(q_mjx - nat.qpos)
        assert err[:, :3].max() < 0.01          # pelvis position within 1 cm
        assert err[:, 7:].max() < 0.05          # joint angles within 0.05 rad
        assert err[:100, :3].max() < 1e-3      # and within 1 mm over the first 0.5 s


def test_nonfinite_individual_gets_worst_fitness_and_others_go_on(evaluator, genomes, batched):
    bad = genomes.copy()
    bad[1, 2, 0 * 19 + 0] = np.nan  # upper-body angle weight -> NaN target velocities
    out = evaluator([jnp.asarray(bad)], [None])[0]
    assert bool(out.nonfinite[1, 2]) and out.fitness[1, 2] == -np.inf and not bool(out.fell[1, 2])
    mask = np.ones(genomes.shape[:2], bool)
    mask[1, 2] = False
    assert np.array_equal(np.asarray(out.fitness)[mask], np.asarray(batched.fitness)[mask])
    assert not np.asarray(out.nonfinite)[mask].any()


def test_lying_walker_falls_at_once(evaluator, genomes):
    """A thigh/torso on the ground is a fall; the episode ends on the first step."""
    q = np.asarray(evaluator.data0.qpos).copy()
    q[2] = 0.03
    q[3:7] = [np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0]  # lying on its back along x
    d0 = evaluator.data0.replace(qpos=jnp.asarray(q))
    out = evaluator.fn(evaluator.mx, d0, genotype.weights(jnp.asarray(genomes.reshape(-1, 114)), genotype.Layout()))
    assert np.all(np.asarray(out.fell)) and np.all(np.asarray(out.steps) == 1)


def test_early_exit_stops_when_all_are_done(evaluator, genomes, batched):
    assert batched.steps.max() <= 200 and np.all(np.asarray(batched.steps)[~np.asarray(batched.fell)] == 200)


def test_contact_model_sinkage_and_coulomb_friction(built):
    """The A16 choice: Coulomb mu = 10 with impratio 200 gives ODE-like stiff contacts.

    Standing still, the stance foot sinks about a millimetre (ODE: ~1.2 mm); a 10 N push on a
    1.1 kg box does not slide it (ODE's slip friction would creep at ~0.25 m/s), while friction
    below the push does.
    """
    m, idx = built
    d = mujoco.MjData(m)
    depth = 0.0
    for _ in range(200):
        mujoco.mj_step(m, d)  # ctrl 0: the servos hold the joints
        depth = max([depth] + [-d.contact[i].dist for i in range(d.ncon)])
    assert 2e-4 < depth < 3e-3

    def slide(mu):
        xml = f"""<mujoco><option timestep="0.005" integrator="implicitfast" cone="pyramidal" impratio="200"/>
          <worldbody><geom type="plane" size="0 0 1" friction="{mu} 0.005 0.0001" solref="0.01 1"/>
          <body pos="0 0 0.007"><freejoint/><geom type="box" size="0.1 0.05 0.007" mass="1.1"
          friction="{mu} 0.005 0.0001" solref="0.01 1"/></body></worldbody></mujoco>"""
        mm = mujoco.MjModel.from_xml_string(xml)
        dd = mujoco.MjData(mm)
        for _ in range(400):
            dd.xfrc_applied[1, 0] = 10.0
            mujoco.mj_step(mm, dd)
        return dd.qvel[0]

    assert abs(slide(10.0)) < 1e-3
    assert slide(0.5) > 1.0


def test_fused_and_separate_steps_give_the_same_trajectory(genomes, trajectory, evaluator, built, tiny_cfg):
    """sim.step = "fused" (one position stage per step) and "separate" (mjx.kinematics + mjx.step)."""
    from mjx_biped import config

    sep_cfg = config.resolve(tiny_cfg.to_dict(), {"sim.step": "separate"})
    assert tiny_cfg.sim.step == "fused"
    separate = rollout.make_trajectory(sep_cfg, built[1], 100)
    for g in genomes[0, :2]:
        w = genotype.weights(jnp.asarray(g), genotype.Layout())
        q_fused = np.asarray(trajectory(evaluator.mx, evaluator.data0, w)[0])[:101]
        q_sep = np.asarray(separate(evaluator.mx, evaluator.data0, w)[0])
        assert np.abs(q_fused - q_sep).max() < 1e-5  # float rounding (1e-6 over 200 steps, NOTES try 4)


def _dot_precisions(jaxpr) -> list:
    """The precision of every dot_general in a traced program, inside its loops too."""
    out = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            out.append(eqn.params["precision"])
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                if isinstance(sub, jax.extend.core.ClosedJaxpr):
                    out += _dot_precisions(sub.jaxpr)
                elif isinstance(sub, jax.extend.core.Jaxpr):
                    out += _dot_precisions(sub)
    return out


@pytest.mark.parametrize("make", ["evaluate", "trajectories"])
def test_sim_matmul_float32_reaches_every_matrix_product_of_the_program(make):
    """sim.matmul = "float32" traces every float32 matrix product of the episode (MJX-JAX's physics and the
    controller, in the chunk's scan) at full precision, where XLA's default would let a GPU use TF32; the default
    leaves them as they were."""
    from mujoco import mjx

    from mjx_biped import config
    from mjx_biped.physics import model

    prec = {}
    for setting in ("default", "float32"):
        cfg = config.resolve(overrides={"body.morphology": "def", "sim.chunk_steps": 2, "sim.impl": "jax",
                                        "sim.matmul": setting})
        m, idx = model.build(cfg)
        mx, d0 = mjx.put_model(m), mjx.make_data(m)
        w = genotype.weights(jnp.asarray(random_genomes(np.random.default_rng(0), (2,))), genotype.Layout())
        fn = (rollout.make_evaluate(cfg, idx, early_exit=False, n_steps=2) if make == "evaluate"
              else rollout.make_trajectories(cfg, idx, 2))
        prec[setting] = _dot_precisions(fn.trace(mx, d0, w).jaxpr.jaxpr)
    highest = jax.lax.Precision.HIGHEST
    assert len(prec["float32"]) == len(prec["default"]) >= 5
    assert all(p == (highest, highest) for p in prec["float32"]), prec["float32"]
    assert sum(p == (highest, highest) for p in prec["default"]) < len(prec["default"]) / 2


def test_trajectories_read_before_the_step_are_the_same_array(tiny_cfg, built, evaluator, genomes):
    """make_trajectories(record="before"): each step's qpos stacked from the state the step starts from, the last
    appended, is the array stacked from each step's result (record="after"), bit for bit; an unknown mode is
    refused."""
    _, idx = built
    w = genotype.weights(jnp.asarray(genomes[0, :3]), genotype.Layout())
    out = {r: [np.asarray(a) for a in rollout.make_trajectories(tiny_cfg, idx, 40, record=r)(
        evaluator.mx, evaluator.data0, w)] for r in ("after", "before")}
    assert out["after"][0].shape == (41, 3, built[0].nq)
    for a, b in zip(out["after"], out["before"]):
        assert np.array_equal(a, b)
    assert np.abs(out["after"][0][-1] - out["after"][0][0]).max() > 1e-3  # the walkers moved: equality is not vacuous
    with pytest.raises(ValueError, match="record 'during'"):
        rollout.make_trajectories(tiny_cfg, idx, 40, record="during")
