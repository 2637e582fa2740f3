"""Experiment configuration: frozen dataclasses, loaded from TOML, validated once.

A config is resolved in four layers, later layers winning:
dataclass defaults < the preset's choices (``ga.preset``) < the config file < ``--set`` overrides.
Every difference between the paper's text and the authors' code is a named field, so one
difference at a time can be ablated (docs/deviations.md lists them, A1-A30).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any, Mapping

from .genotype import INERTIA_LAWS, LEG_MAX, LEG_MIN


class ConfigError(ValueError):
    """A config value, file or override is invalid; the message names the field."""


def _f(default, *, lo=None, hi=None, choices=None, lo_open=False, pattern=None, doc=""):
    meta = {"lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open, "pattern": pattern, "doc": doc}
    return field(default=default, metadata=meta)


# A condition names the default directory (runs/CONDITION, runs/sweep-CONDITION) and leads progress
# lines: a short name of characters every file system takes (sweep point names use = and ,).
CONDITION_MAX = 200
_CONDITION = re.compile(rf"[A-Za-z0-9_.+,=-]{{1,{CONDITION_MAX}}}")


@dataclass(frozen=True)
class BodyConfig:
    """Morphology of the walker (the original code's body table; mjx_biped.physics.morphology)."""

    morphology: str = _f("def", choices=("def", "sq", "bt"), doc="body topology")
    # A14: the code's hard-coded hip height puts the stance foot 5-12 mm into the floor.
    start_height: str = _f("flush", choices=("flush", "literal"))
    # A5: the literal inertia tensors are ~10^3 x a box of that mass; "box" is the ablation.
    inertia: str = _f("literal", choices=("literal", "box"))
    # Leg-length multiplier of thigh and shank (1 = the table's length; for sq/bt 1 = albatross,
    # 2 = about the default length). Fixed unless leg_gene evolves it per individual.
    leg_multiplier: float = _f(1.0, lo=LEG_MIN, hi=LEG_MAX)
    leg_gene: bool = _f(False, doc="evolve the leg multiplier (incremental conditions)")
    # A18: bt-i's counterweight sits ~20 m up (literal); "relative" keeps it between the legs.
    counterweight: str = _f("literal", choices=("literal", "relative"))
    # Beyond the paper (its section 3.1 and future work): Solomon et al.'s 3D additions, an actuated
    # lateral (roll) hip joint between the upper body and the pelvis, driven by a 7th controller,
    # and passive spring-damper lateral (roll) ankle joints.
    lateral: bool = _f(False, doc="add Solomon's lateral hip actuator and passive lateral ankles")
    hip_roll_range: float = _f(30.0, lo=1.0, hi=90.0, doc="+- degrees of the lateral hip joint")
    ankle_roll_range: float = _f(20.0, lo=1.0, hi=60.0, doc="+- degrees of the passive lateral ankles")
    ankle_roll_stiffness: float = _f(50.0, lo=0.0, doc="N m/rad, spring of the passive lateral ankles")
    ankle_roll_damping: float = _f(1.0, lo=0.0, doc="N m s/rad, damper of the passive lateral ankles")
    # A24: ODE's joints are soft (every row ERP sim.ode_erp / CFM sim.ode_cfm): "ode" adds each leg's
    # translational compliance (hip, knee and ankle rows in series: two sagittal slides at the hip) and
    # ODE's soft joint stops; "rigid" = MuJoCo's exact hinges (model.py, docs/physics-fidelity.md).
    # "ode_each" (issue 27): each hinge's own two sagittal rows as slides at that joint instead.
    # "ode_3d": all five locked rows of each hinge (three slides, two turns across its axis) as ODE's
    # spring-dampers; "ode_rows": the same rows as ODE's soft rows in the solver (joint equalities).
    joint_compliance: str = _f("ode", choices=("ode", "ode_each", "ode_3d", "ode_rows", "rigid"))
    # A24 (issue 27): the locked hinges (lo = hi = 0) that weld the hip blocks to the torso and to each
    # other are soft too. "ode": the hip blocks pitch against the torso and each other on spring-damper
    # hinges (ODE's row law; block R's weld to the torso as a tendon), their translational rows join the
    # legs' series compliance, the sq base / bt counterweight hangs on two welds; "rigid": one pelvis group.
    # "ode_3d": the welds' roll and yaw rows too (the same ODE row law about x and z: the hip blocks roll
    # and yaw against the torso and each other as in the original, where the sagittal model keeps them rigid).
    welds: str = _f("rigid", choices=("ode", "ode_3d", "rigid"))
    # Section 2.4: the legs as the code builds them ("code": def and sq's raised left leg has its foot
    # ~7.8 mm up the shank, which shortens it for good; bt's shanks sit 14 mm further in, its ankles and
    # feet a few mm off), or as the body table says, the left leg the right one mirrored ("clean").
    leg_geometry: str = _f("clean", choices=("clean", "code"))


GENE_ATTRS = ("lo", "hi", "start")
SCALE_MAX = 10.0  # a body parameter's scale factor lies in (0, SCALE_MAX]


@dataclass(frozen=True)
class Gene:
    """One body gene of the ``[morph]`` table: the scale factor of a body parameter (1 = the table's
    value; genotype.gene_keys names them), its range and its start value."""

    name: str
    lo: float
    hi: float
    start: float = 1.0


@dataclass(frozen=True)
class MorphConfig:
    """Body genes (the ``[morph]`` table): which body dimensions and masses evolve with the controllers.

    Each ``[morph.NAME]`` sub-table (``lo``, ``hi``, ``start``) makes one body parameter a gene; the
    genes are mapped to every world's own model fields inside the compiled rollout (physics.body_genes).
    """

    symmetric: bool = _f(True, doc="a sided gene (thigh, foot_mass, ...) sets both sides; false: one gene per side")
    # How inertia tensors follow sizes and masses: "scaled" (each axis as a uniform box's would) or
    # "table" (the tensors never change, as the paper's leg gene: A5).
    inertia: str = _f("scaled", choices=INERTIA_LAWS)
    init: str = _f("start", choices=("start", "uniform"),
                   doc="generation 0's body genes: every individual at the start values, or uniform in the ranges")
    frozen: bool = _f(False, doc="keep every body gene at its start value: the body-frozen control")
    # How far bodies move per mutation: a body gene mutates as a weight does, gene += N(0, ga.mutation_scale) *
    # sigma, its rate sigma by N(0, ga.mutation_scale) * sigma (relative to itself), so generation 0's rate sets
    # the scale of every later step. Drawn as the controllers' (0.1 in the paper preset: 0.005 of a scale factor
    # per mutation) the population's bodies collapse to one within ~15 generations; 3 keeps them ~10x further
    # apart and evolved better walkers (results/cpu/morph-diversity/README.md).
    init_sigma: float = _f(3.0, lo=0.0, doc="generation 0's mutation rate of every body gene; 0: drawn as the "
                                            "controllers' (ga.init_sigma_mode, ga.init_sigma)")
    genes: tuple[Gene, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.genes)

    def to_table(self) -> dict[str, Any]:
        """The ``[morph]`` table as a config file writes it (one sub-table per gene)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "genes"}
        return {**d, **{g.name: {a: getattr(g, a) for a in GENE_ATTRS} for g in self.genes}}


def _genes(table: Mapping[str, Mapping[str, Any]], body: str, symmetric: bool) -> tuple[Gene, ...]:
    """The validated genes of a ``[morph]`` table's sub-tables (name -> {lo, hi, start}), in name order;
    with ``symmetric`` off a sided gene becomes one per side."""
    from . import genotype

    genes: dict[str, Gene] = {}
    source: dict[str, str] = {}  # gene -> the sub-table that made it
    for name, attrs in table.items():
        key = f"morph.{name}"
        try:
            genotype.gene_keys(name, body)
        except ValueError as e:
            raise ConfigError(f"{key}: {e}") from None
        if not attrs:
            raise ConfigError(f"{key}: an empty table; a body gene needs its range lo, hi (start optional, "
                              "default 1.0)")
        for a in attrs:
            if a not in GENE_ATTRS:
                raise ConfigError(f"{key}.{a}: unknown; a body gene takes {', '.join(GENE_ATTRS)}")
        for a in ("lo", "hi"):
            if a not in attrs:
                raise ConfigError(f"{key}.{a}: missing (a body gene needs its range lo, hi)")
        v = {}
        for a in GENE_ATTRS:
            x = attrs.get(a, 1.0)
            if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
                raise ConfigError(f"{key}.{a}: expected a finite number, got {x!r}")
            v[a] = float(x)
        lo, hi, start = v["lo"], v["hi"], v["start"]
        lo_ok = 0 < lo <= SCALE_MAX or lo == 0.0 and name.partition("_")[0] in genotype.ZERO_OK  # tuck 0: straight
        if not lo_ok or not 0 < hi <= SCALE_MAX:
            bad = "lo" if not lo_ok else "hi"
            raise ConfigError(f"{key}.{bad}: {v[bad]!r} is out of range (0, {SCALE_MAX}] (a scale factor of the "
                              "table's value: at 0 the part vanishes)")
        if not lo < hi:
            raise ConfigError(f"{key}: range [{lo}, {hi}] is empty or inverted (lo < hi)")
        if not lo <= start <= hi:
            raise ConfigError(f"{key}.start: {start!r} is out of range [{lo}, {hi}]")
        sided = name == "leg" or name in genotype.SIDED
        names = [f"{name}_L", f"{name}_R"] if sided and not symmetric else [name]
        for n in names:
            if n in genes:
                raise ConfigError(f"morph.{source[n]}, {key}: both set gene {n} (with morph.symmetric = false, "
                                  f"morph.{n[:-2]} is the genes {n[:-2]}_L and {n[:-2]}_R: give it or the sided ones)")
            genes[n], source[n] = Gene(n, lo, hi, start), name
    owner: dict[str, str] = {}
    for n in sorted(genes):
        for k in genotype.gene_keys(n, body):
            if k in owner:
                raise ConfigError(f"morph.{n}: scales {k}, as morph.{owner[k]} does (one gene per body parameter)")
            owner[k] = n
    return tuple(genes[n] for n in sorted(genes))


@dataclass(frozen=True)
class ControllerConfig:
    """Linear reactive controllers and the velocity motors they drive (section 3)."""

    speed: float = _f(25.0, lo=0.0, lo_open=True, hi=1000.0, doc="desired angle x speed = target rate (1/s)")
    force_gain: float = _f(10000.0, lo=0.0, doc="force cap = clip(gain*|y|, min, max)")
    force_min: float = _f(250.0, lo=0.0)
    force_max: float = _f(750.0, lo=0.0, lo_open=True)
    # ODE hinge-motor constraint-force mixing; the emulated servo has kv = 1/cfm.
    motor_cfm: float = _f(0.005, lo=0.0, lo_open=True)
    # A6: "minmax" = the code's min-max over all 19 raw inputs; "fixed" = angle/pi, rate/20.
    normalisation: str = _f("minmax", choices=("minmax", "fixed"))
    # A28: the paper's local configuration, or Solomon's fully connected one (every joint angle and rate).
    inputs: str = _f("local", choices=("local", "full"))
    # ODE's powered joint at a stop (joint.cpp addLimot): at or past its stop the motor row is dropped
    # and FMax is applied as a plain torque toward the target rate ("ode", issue 27: 97 % of sq's and
    # 95 % of bt's walkers of the original keep 75 % of their distance, against 85 / 77 % with "servo",
    # which keeps the servo; results/fidelity/round2.md).
    at_stop: str = _f("ode", choices=("ode", "servo"))


@dataclass(frozen=True)
class SimConfig:
    """Episode and physics settings (the original's ODE world, docs/physics-fidelity.md)."""

    lifetime: float = _f(60.0, lo=0.0, lo_open=True, hi=600.0, doc="seconds")
    timestep: float = _f(0.005, lo=0.0005, hi=0.02)
    iterations: int = _f(4, lo=1, hi=100, doc="Newton solver iterations")
    ls_iterations: int = _f(8, lo=1, hi=100)
    friction: float = _f(10.0, lo=0.0, lo_open=True, doc="Coulomb friction coefficient (ODE mu = 10; 0 lets nothing walk)")
    # Pyramidal-cone softness grows with mu^2 at impratio 1: the feet sink (hence impratio 200).
    impratio: float = _f(200.0, lo=1.0, hi=1e4)
    contact_timeconst: float = _f(0.01, lo=0.0, lo_open=True, hi=1.0)
    # A16: "coulomb" = MuJoCo's pyramid (sim.friction, sim.impratio, sim.contact_timeconst). The ODE models
    # emulate the original's contact joint (soft normal row, force-dependent slip friction rows):
    # "ode_slip" = frictionless solver contacts + the slip force at ODE's box-plane contact points
    # (rollout.slip_friction); "ode_slip_implicit" = elliptic cones whose friction rows are ODE's slip rows.
    friction_model: str = _f("ode_slip", choices=("ode_slip", "ode_slip_implicit", "coulomb"))
    # Issue 27: where the dampers of ODE's soft rows (joint and weld compliance, the motors' servo)
    # act. "implicit": implicitfast integrates them after the constraint solve, which then sees only
    # M; "solver": each enters the mass matrix as armature h b and acts explicitly (Euler), an exact
    # rewrite of the same step in which contacts and stops are solved against M + h D, as in ODE's one LCP.
    dampers: str = _f("implicit", choices=("implicit", "solver"))
    slip: float = _f(0.1, lo=0.0, lo_open=True, hi=100.0, doc="ODE dContactSlip1/2: (m/s)/N per friction row and point")
    # ODE's world ERP and CFM (also the contacts' soft_erp / soft_cfm and the stops'): the ODE models' rows.
    ode_erp: float = _f(0.8, lo=0.0, lo_open=True, hi=1.0)
    ode_cfm: float = _f(0.005, lo=0.0, lo_open=True, hi=1.0)
    chunk_steps: int = _f(50, lo=1, hi=10000, doc="steps per early-exit check")
    # "fused": one MJX position stage per step serves the controller and the step (rollout.world_step).
    step: str = _f("fused", choices=("fused", "separate"))
    # MJX's implementation: "jax" (XLA, any device) or "warp" (MuJoCo Warp kernels through XLA's FFI,
    # for NVIDIA GPUs; needs warp-lang, pyproject's warp extra). Warp runs its own whole step,
    # so sim.step does not apply to it, and it reads foot contacts geometrically (rollout.feet_touching).
    # "auto": resolved per machine by backend.resolve_impl.
    impl: str = _f("auto", choices=("auto", "jax", "warp"))
    # MJX-Warp's atomics in a fixed order (warp-lang's wp.config.deterministic = RUN_TO_RUN): bit-exact
    # repeats on one GPU where warp-lang supports the pattern, at a cost (results/bench, docs). No effect on "jax".
    warp_deterministic: bool = False
    # MJX-Warp's step, a speed-only choice (SPEED_ONLY; no effect on "jax"). "split", the default, cuts MuJoCo
    # Warp's step where the controller acts (backend.warp_step_halves): two Warp calls per step, the kinematics
    # computed once (9-10 % faster on one H100: results/bench/2026-12-25-split-ab.md; with sim.dampers = "solver",
    # whose armature changes between the halves, the three-call step runs: backend.of). "separate" computes the
    # controller's position stage in two Warp calls of its own before the step's (three per step; the default
    # before 2026-12-25). "merged" runs that stage inside the step's own call (backend.warp_step_then_position;
    # 0-3.5 % faster than separate on one H200, not adopted: 2026-12-24-warp-ab.md). "chunk" runs chunk_steps whole
    # steps in ONE Warp call, the controller, slip force and outcome bookkeeping as Warp kernels between split's
    # halves (physics.warp_control; with sim.dampers = "solver", where split does not apply, the three-call step runs).
    warp_step: str = _f("split", choices=("separate", "merged", "split", "chunk"))
    # MJX-Warp's solver iterations, a speed-only choice (SPEED_ONLY; no effect on "jax"). "conditional" (MuJoCo
    # Warp's own default, opt.graph_conditional) loops in a CUDA graph conditional node until every world has
    # converged; "fixed" runs sim.iterations passes, each world's kernels skipping once it has converged (MuJoCo
    # Warp's path without conditional nodes, and on a CPU), so a world's result does not depend on the choice. On
    # one H100 the conditional body's start idles the GPU ~0.11 ms per episode step, against ~8 us in a bare step
    # (results/bench/2026-12-24-step-anatomy.md, the idle gaps); "fixed" pays for the passes beyond the slowest world.
    warp_solver_loop: str = _f("conditional", choices=("conditional", "fixed"))
    # Who records each MJX-Warp call as a CUDA graph, a speed-only choice (SPEED_ONLY; no effect on "jax"). "warp",
    # MJX's default on a GPU: warp-lang captures and replays the call's own graph from a host callback, so XLA's
    # command buffers end at every Warp call and the host runs each step's calls and the XLA work between them.
    # "xla": warp-lang's graph mode JAX, the call a node XLA records into its own command buffers (and MJX's choice
    # on a CPU, where there are no graphs). MuJoCo Warp's conditional solver loop cannot be a node of another
    # graph (CUDA_ERROR_NOT_SUPPORTED, results/bench/2026-12-24-step-anatomy.md), so "xla" needs
    # sim.warp_solver_loop = "fixed". On one H100 (scripts/gpu_run.sh graph-ab, results/gpu/2026-12-25-h100-s26/) even
    # then every episode program failed to nest the step ("Failed to create a child graph node"), so "warp" stays;
    # since, under "xla" the split and merged steps keep their temporaries (backend.kept_allocations: no memory
    # nodes), which graph-ab measures next.
    warp_graph: str = _f("warp", choices=("warp", "xla"))
    # The precision of float32 matrix products in the project's JAX programs: MJX-JAX's physics, and the controller
    # on either implementation (MuJoCo Warp's kernels are its own). "default": XLA's, which on recent NVIDIA GPUs
    # computes them in TF32 (a 10-bit mantissa); "float32": full float32. On one H100, MJX-JAX at "default" parts a
    # body mapped in a batch from the same body compiled alone by ~1e-2 m within 0.25 s, at full float32 by 5.8e-6
    # (results/gpu/2026-12-25-h100-s24/). A CPU computes float32 either way. The body-gene configs set "float32".
    matmul: str = _f("default", choices=("default", "float32"))
    # Beyond the paper: uneven ground (a height field) as in Solomon et al.'s rough-terrain trials.
    terrain: str = _f("flat", choices=("flat", "rough"))
    terrain_step: float = _f(0.05, lo=0.0, lo_open=True, hi=0.5,
                             doc="largest terrain height as a fraction of the leg length (thigh + shank)")
    terrain_cell: float = _f(0.1, lo=0.02, hi=2.0, doc="m between terrain height samples")
    terrain_length: float = _f(40.0, lo=1.0, hi=400.0, doc="m of rough ground ahead of the start (flat beyond)")
    terrain_seed: int = _f(0, lo=0, hi=2**31 - 1, doc="run r walks on the terrain of seed terrain_seed + r")

    @property
    def matmul_precision(self) -> str | None:
        """``jax.default_matmul_precision``'s value for this config's programs (None: XLA's default)."""
        return "highest" if self.matmul == "float32" else None

    @property
    def rough(self) -> bool:
        """Whether the ground is a height field (the one test of the terrain kind)."""
        return self.terrain == "rough"

    @property
    def ode_contacts(self) -> bool:
        """Whether contacts follow ODE's (soft normal rows, box corner points): either ODE friction model."""
        return self.friction_model != "coulomb"

    @property
    def slip_force(self) -> bool:
        """Whether ODE's slip friction is applied as a force at q_t (rollout.slip_friction), the solver's
        contacts being frictionless ("ode_slip"), rather than solved as friction rows."""
        return self.friction_model == "ode_slip"


@dataclass(frozen=True)
class Strategy:
    """An optimiser ``ga.strategy`` can name; mjx_biped.evolution.strategies runs it (and says which genes it optimises)."""

    family: str           # "paper" (evolution.ga), or evosax's "distribution" (a sampled search distribution) / "population"
    even: bool = False    # antithetic sampling: ga.population must be even
    optimizer: str = ""   # how es.learning_rate moves the mean: "adam", "clipup" (max step 2 x rate); "": its own update


# The supported optimisers, each tested (tests/test_strategies.py): the paper's GA, and evosax strategies
# (the optional extra: pip install "evosax==0.3.2").
STRATEGIES = {
    "paper_ga": Strategy("paper"),
    "CMA_ES": Strategy("distribution"), "Sep_CMA_ES": Strategy("distribution"),
    "SNES": Strategy("distribution"), "xNES": Strategy("distribution"),
    "Open_ES": Strategy("distribution", even=True, optimizer="adam"),
    "PGPE": Strategy("distribution", even=True, optimizer="clipup"),
    "SimpleGA": Strategy("population"), "SAMR_GA": Strategy("population"), "GESMR_GA": Strategy("population"),
}


@dataclass(frozen=True)
class GAConfig:
    """The self-adaptive genetic algorithm (section 5). Preset fields default per ``preset``."""

    preset: str = _f("paper", choices=("paper", "original"))
    # Beyond the paper: the optimiser (STRATEGIES). The fields below are the paper GA's; an evosax strategy has its
    # own under [es] and uses of these the population, generations, winner rule and initial draw (where it starts).
    strategy: str = _f("paper_ga", choices=tuple(STRATEGIES), doc="the paper's GA or an evosax strategy")
    population: int = _f(150, lo=4, hi=1_000_000)
    generations: int = _f(500, lo=0, hi=1_000_000)
    parent_fraction: float = _f(0.2, lo=0.0, lo_open=True, hi=1.0)
    # A1: paper text "20 % elitism"; code ELITNUM = int(0.15 * POPSIZE).
    elite_fraction: float = _f(0.2, lo=0.0, hi=1.0)
    # A2: paper "single-point"; code: uniform gene-wise coin flips.
    crossover: str = _f("single_point", choices=("single_point", "uniform"))
    p_mutation_only: float = _f(0.25, lo=0.0, hi=1.0)
    p_crossover_only: float = _f(0.25, lo=0.0, hi=1.0)
    mutation_scale: float = _f(0.05, lo=0.0, doc="gene += N(0, scale) * sigma")
    # A3: paper "initialised at 0.1"; code N(c0, 0.01) with one c0 in {0, .01, ..., .05} per run.
    init_sigma_mode: str = _f("fixed", choices=("fixed", "per_run_centre"))
    init_sigma: float = _f(0.1, lo=0.0, lo_open=True)
    # ga.init draws round(max * 100) steps with an int32 randint: 1e7 keeps 2 x 1e9 + 1 steps within it.
    init_weight_max: float = _f(0.05, lo=0.0, hi=1e7, doc="weights ~ U{-max..max} in steps of 0.01")
    # A10: code overwrites slots in place, so later children may have unevaluated parents.
    parent_pool: str = _f("frozen", choices=("frozen", "in_place"))
    # A11: code takes sigma from the individual being replaced, not from the parent.
    sigma_source: str = _f("parent", choices=("parent", "slot"))
    sigma_floor: float = _f(0.01, lo=0.0, lo_open=True, doc="sigma <= 0 is reset to this")
    winner_last_fraction: float = _f(0.1, lo=0.0, lo_open=True, hi=1.0)
    # The elites pass unchanged into the next generation; the rollout is deterministic, so by default
    # their outcome is kept instead of simulating them again (20 % fewer worlds per generation).
    reevaluate_elites: bool = _f(False, doc="simulate the unchanged elites again every generation")


@dataclass(frozen=True)
class ESConfig:
    """The evosax strategy's parameters (``ga.strategy`` other than paper_ga; mjx_biped.evolution.strategies)."""

    # About the spread of the paper GA's initial weights (U{-0.05..0.05}: sd 0.029).
    std_init: float = _f(0.03, lo=0.0, lo_open=True, hi=10.0, doc="initial search standard deviation, in gene units")
    learning_rate: float = _f(0.01, lo=0.0, lo_open=True, hi=10.0,
                              doc="the mean's step (Open_ES: Adam; PGPE: ClipUp); the others adapt their own")
    # "read": the genes the controllers read (genotype.Layout.mask) but sigma: 6 x 3 = 18 in the paper's layout;
    # "all": every weight but sigma (6 x 18). The others keep their initial values. Plus the leg with body.leg_gene.
    genes: str = _f("read", choices=("read", "all"), doc="which controller genes an evosax strategy optimises")


@dataclass(frozen=True)
class ExperimentConfig:
    """One condition: ``runs`` independent GA runs batched into one rollout."""

    condition: str = _f("def", pattern=(_CONDITION, f"1-{CONDITION_MAX} letters, digits or _.+,=-"),
                        doc="label written to summary.json")
    runs: int = _f(1, lo=1, hi=100_000)
    seed: int = _f(0, lo=0, hi=2**31 - 1)
    checkpoint_every: int = _f(5, lo=1, hi=1_000_000)
    # Preloaded conditions: a finished experiment whose run r's winner seeds run r's controllers.
    preload: str = _f("", doc="experiment directory, or empty")
    body: BodyConfig = field(default_factory=BodyConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    ga: GAConfig = field(default_factory=GAConfig)
    es: ESConfig = field(default_factory=ESConfig)
    morph: MorphConfig = field(default_factory=MorphConfig)

    @property
    def n_steps(self) -> int:
        """Physics steps in one lifetime (:attr:`PhysicsSpec.n_steps`)."""
        return self.physics.n_steps

    @property
    def physics(self) -> PhysicsSpec:
        """The part of this condition that the simulation sees (no GA, no run count)."""
        return PhysicsSpec(self.body, self.controller, self.sim, self.condition, self.morph)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["morph"] = self.morph.to_table()
        return d


@dataclass(frozen=True)
class PhysicsSpec:
    """What an evaluator needs of a condition: its body, controller and physics.

    Model building and the rollout read only these sections (and ``n_steps``), so scoring stored
    genomes (``evaluate``, ``bench-physics``, ``score``) needs no GA settings; the batch width comes
    from the genome arrays. ``name`` labels the condition in messages.
    """

    body: BodyConfig
    controller: ControllerConfig
    sim: SimConfig
    name: str = ""
    morph: MorphConfig = field(default_factory=MorphConfig)  # body genes: every world's own body

    @property
    def n_steps(self) -> int:
        """Physics steps in one lifetime (A22: 12 000, not the code's 12 001)."""
        return int(round(self.sim.lifetime / self.sim.timestep))


PRESETS: dict[str, dict[str, Any]] = {
    # The text wherever it is explicit, the code wherever it is silent.
    "paper": {
        "ga.elite_fraction": 0.2,
        "ga.crossover": "single_point",
        "ga.init_sigma_mode": "fixed",
        "ga.init_sigma": 0.1,
        "ga.parent_pool": "frozen",
        "ga.sigma_source": "parent",
        "body.start_height": "flush",
        "body.leg_geometry": "clean",
    },
    # The authors' code, quirks included.
    "original": {
        "ga.elite_fraction": 0.15,
        "ga.crossover": "uniform",
        "ga.init_sigma_mode": "per_run_centre",
        "ga.parent_pool": "in_place",
        "ga.sigma_source": "slot",
        "body.start_height": "literal",
        "body.leg_geometry": "code",
    },
}

_SECTIONS = {"body": BodyConfig, "controller": ControllerConfig, "sim": SimConfig, "ga": GAConfig, "es": ESConfig,
             "morph": MorphConfig}
GENE_KEY = re.compile(r"morph\.([^.]+)\.([^.]+)")  # morph.NAME.ATTR: a body gene's range or start


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested sections -> flat dotted keys ({"ga": {"population": 3}} -> {"ga.population": 3})."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def flat(cfg: ExperimentConfig) -> dict[str, Any]:
    """``flatten(cfg.to_dict())`` without the deep copies: the same keys in the same order and equal values
    (a sweep's planning flattens every point of its grid)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(ExperimentConfig):
        v = getattr(cfg, f.name)
        if f.name == "morph":
            for k, x in v.to_table().items():
                if isinstance(x, dict):
                    out.update({f"morph.{k}.{a}": y for a, y in x.items()})
                else:
                    out[f"morph.{k}"] = x
        elif f.name in _SECTIONS:
            out.update({f"{f.name}.{g.name}": getattr(v, g.name) for g in dataclasses.fields(v)})
        else:
            out[f.name] = v
    return out


def _all_fields() -> dict[str, dataclasses.Field]:
    fields = {f.name: f for f in dataclasses.fields(ExperimentConfig) if f.name not in _SECTIONS}
    for sec, cls in _SECTIONS.items():
        fields.update({f"{sec}.{f.name}": f for f in dataclasses.fields(cls) if (sec, f.name) != ("morph", "genes")})
    return fields


def bounds(key: str) -> tuple[Any, Any]:
    """(lo, hi) of config field ``key`` (None where it has none)."""
    meta = _all_fields()[key].metadata
    return meta["lo"], meta["hi"]


def max_steps() -> int:
    """Physics steps in the longest episode a config allows: the longest lifetime at the shortest timestep."""
    return int(round(bounds("sim.lifetime")[1] / bounds("sim.timestep")[0]))


def _check(key: str, f: dataclasses.Field, value: Any) -> Any:
    """Coerce ``value`` to the field's type and check its range; raise naming ``key``."""
    kind = type(f.default)
    meta = f.metadata
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
        ok = ok and math.isfinite(value)
    else:
        ok = isinstance(value, str)
    if not ok:
        if kind is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            raise ConfigError(f"{key}: {value!r} is not a finite number (expected a finite float)")
        raise ConfigError(f"{key}: expected {kind.__name__}, got {value!r}")
    if meta.get("choices") and value not in meta["choices"]:
        raise ConfigError(f"{key}: {value!r} is not one of {', '.join(meta['choices'])}")
    if meta.get("pattern") and not meta["pattern"][0].fullmatch(value):
        shown = repr(value) if len(value) <= 60 else f"{value[:40]!r}... ({len(value)} characters)"
        raise ConfigError(f"{key}: {shown} is not {meta['pattern'][1]}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        top = hi if hi is not None else "inf"
        rng = f"({lo}, {top}]" if meta.get("lo_open") else f"[{lo}, {top}]"
        raise ConfigError(f"{key}: {value!r} is out of range {rng}")
    if hi is not None and value > hi:
        lb = "(" if meta.get("lo_open") else "["
        raise ConfigError(f"{key}: {value!r} is out of range {lb}{lo}, {hi}]")
    return value


def check(key: str, value: Any, flag: str | None = None) -> Any:
    """Check one value against config field ``key``'s type and range (the error names ``flag``, the
    command-line option that carries it, when given): flags that set a config field share its bounds."""
    try:
        return _check(key, _all_fields()[key], value)
    except ConfigError as e:
        if flag is None:
            raise
        raise ConfigError(f"{flag}{str(e)[len(key):]}") from None


def default(key: str) -> Any:
    """The default value of config field ``key`` (dotted, e.g. ``sim.lifetime``)."""
    return _all_fields()[key].default


SETTING_IMPLS = ("jax", "warp", "warp_det", "warp_merged", "warp_split", "warp_split_fixed", "warp_xla", "warp_chunk",
                 "warp_split32")


def parse_setting(text: str) -> dict:
    """'3/6' -> solver iterations 3, line-search iterations 6 (MJX-JAX); 'warp:3/6' -> the same on MJX-Warp's
    three-call step (``sim.warp_step = "separate"``, so that records before and after the default moved to
    "split" name the same physics); 'warp_det:3/6' -> that with ``sim.warp_deterministic``; 'warp_merged:3/6' and
    'warp_split:3/6' -> MJX-Warp with ``sim.warp_step = "merged"`` / ``"split"``; 'warp_split_fixed:3/6' -> the
    split step with ``sim.warp_solver_loop = "fixed"`` (every other setting's loop is "conditional"); 'warp_xla:3/6'
    -> that with ``sim.warp_graph = "xla"`` (every other setting's is "warp"); 'warp_chunk:3/6' -> ``sim.warp_step =
    "chunk"``, whose Warp kernels compute the controller's products at float32, and 'warp_split32:3/6' the split step
    with ``sim.matmul = "float32"``, its reference (every other setting keeps the experiment's sim.matmul).
    Bench-physics settings, as overrides."""
    impl, _, its = text.rpartition(":")
    try:
        it, ls = (int(x) for x in its.split("/"))
    except ValueError:
        raise ConfigError(f"{text!r}: expected ITERATIONS/LS_ITERATIONS, optionally prefixed by an implementation "
                          f"({', '.join(f'{i}:' for i in SETTING_IMPLS)})") from None
    if impl not in ("", *SETTING_IMPLS):
        raise ConfigError(f"{text!r}: implementation {impl!r} is not one of {', '.join(SETTING_IMPLS)}")
    for key, n in (("sim.iterations", it), ("sim.ls_iterations", ls)):
        check(key, n, f"{text!r}: {key.split('.')[1]}")
    matmul = {"sim.matmul": "float32"} if impl == "warp_split32" else {}
    return {**matmul, "sim.iterations": it, "sim.ls_iterations": ls,
            "sim.impl": "warp" if impl.startswith("warp") else impl or "jax",
            "sim.warp_deterministic": impl == "warp_det",
            "sim.warp_step": {"warp_merged": "merged", "warp_split": "split", "warp_split_fixed": "split",
                              "warp_xla": "split", "warp_chunk": "chunk", "warp_split32": "split"}.get(impl, "separate"),
            "sim.warp_solver_loop": "fixed" if impl in ("warp_split_fixed", "warp_xla") else "conditional",
            "sim.warp_graph": "xla" if impl == "warp_xla" else "warp"}


def parse_override(text: str) -> tuple[str, Any]:
    """Parse one ``KEY=VALUE`` override; VALUE is read as TOML, else as a bare string."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE")
    key, raw = (s.strip() for s in text.split("=", 1))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def override_text(value: Any) -> str:
    """``value`` as the VALUE of ``KEY=VALUE`` that :func:`parse_override` reads back as it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def resolve(values: Mapping[str, Any] | None = None, overrides: Mapping[str, Any] | None = None) -> ExperimentConfig:
    """Build a validated config from nested file ``values`` and flat dotted ``overrides``."""
    fields = _all_fields()
    flat = flatten(values or {})
    over = dict(overrides or {})
    gene_table: dict[str, dict[str, Any]] = {}  # the [morph] genes: morph.NAME.ATTR keys, file then --set
    for src in (flat, over):
        for key in [k for k in src if GENE_KEY.fullmatch(k)]:
            name, attr = GENE_KEY.fullmatch(key).groups()
            gene_table.setdefault(name, {})[attr] = src.pop(key)
    for name, sub in (values or {}).get("morph", {}).items():
        if isinstance(sub, Mapping) and not sub:  # an empty [morph.NAME] table: flatten drops it
            gene_table.setdefault(name, {})
    for key in list(flat) + list(over):
        if key.startswith("morph.") and key not in fields:
            own = ", ".join(k[6:] for k in fields if k.startswith("morph."))
            raise ConfigError(f"{key}: unknown config key (morph takes {own}, and body genes as morph.NAME.lo / .hi / .start)")
        if key not in fields:
            close = [k for k in fields if k.split(".")[-1] == key.split(".")[-1]] or difflib.get_close_matches(
                key, list(fields), n=1, cutoff=0.75)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ConfigError(f"{key}: unknown config key{hint}")
    preset = over.get("ga.preset", flat.get("ga.preset", "paper"))
    _check("ga.preset", fields["ga.preset"], preset)
    merged = {**PRESETS[preset], **flat, **over}
    checked = {k: _check(k, fields[k], v) for k, v in merged.items()}
    ga_probs = checked.get("ga.p_mutation_only", 0.25) + checked.get("ga.p_crossover_only", 0.25)
    if ga_probs > 1.0 + 1e-12:
        raise ConfigError(f"ga.p_mutation_only + ga.p_crossover_only: {ga_probs} is out of range [0, 1]")
    sections = {sec: cls(**{k.split(".", 1)[1]: v for k, v in checked.items() if k.startswith(sec + ".")})
                for sec, cls in _SECTIONS.items()}
    if gene_table:
        m = sections["morph"]
        sections["morph"] = dataclasses.replace(m, genes=_genes(gene_table, sections["body"].morphology, m.symmetric))
        if sections["morph"].inertia == "table" and sections["body"].inertia == "box":
            raise ConfigError("morph.inertia: 'table' with body.inertia = 'box' (a uniform box's inertia follows its "
                              "size and mass by definition; allowed: 'scaled')")
        if sections["body"].leg_gene:
            raise ConfigError("body.leg_gene: true together with [morph] genes; evolve the legs as the body gene "
                              "morph.leg instead (range lo, hi) and set body.leg_gene = false")
    elif sections["morph"].init_sigma != MorphConfig.init_sigma:
        # without body genes it sets nothing: one value, so that a run saved before the setting existed
        # (config.LEGACY: 0) and the same run's config today are the same config
        sections["morph"] = dataclasses.replace(sections["morph"], init_sigma=MorphConfig.init_sigma)
    top = {k: v for k, v in checked.items() if "." not in k}
    cfg = ExperimentConfig(**top, **sections)
    ga = cfg.ga
    if int(round(ga.parent_fraction * ga.population)) < 2:
        # The population's real lower bound is the one that leaves 2 parents at this parent fraction.
        need = next(p for p in range(2, 10**7) if int(round(ga.parent_fraction * p)) >= 2)
        if "ga.population" in over and "ga.parent_fraction" not in over:
            raise ConfigError(f"ga.population: {ga.population} is out of range [{need}, "
                              f"{fields['ga.population'].metadata['hi']}] with ga.parent_fraction "
                              f"{ga.parent_fraction} (at least 2 parents)")
        raise ConfigError(f"ga.parent_fraction: {ga.parent_fraction} x ga.population {ga.population} "
                          "gives fewer than 2 parents")
    c = cfg.controller
    if c.force_min > c.force_max:
        raise ConfigError(f"controller.force_min: {c.force_min} is out of range [0, controller.force_max = "
                          f"{c.force_max}] (the motor force range would be empty)")
    if int(ga.elite_fraction * ga.population) >= ga.population:
        raise ConfigError(f"ga.elite_fraction: {ga.elite_fraction} leaves no offspring (range [0, 1))")
    if cfg.n_steps < 1:
        raise ConfigError(f"sim.lifetime: {cfg.sim.lifetime} is shorter than one sim.timestep")
    unset = (0.0, MorphConfig.init_sigma)  # a saved config's (config.LEGACY) or the default: nothing was asked
    if ga.strategy != "paper_ga" and cfg.morph.init_sigma not in unset:
        # an evosax strategy moves the body genes with its own step sizes (evolution.strategies)
        raise ConfigError(f"morph.init_sigma: {cfg.morph.init_sigma!r} applies to the paper GA only "
                          f"(ga.strategy = 'paper_ga'); {ga.strategy!r} sets its own step sizes: leave it out")
    if STRATEGIES[ga.strategy].even and ga.population % 2:
        raise ConfigError(f"ga.population: {ga.population} must be even with ga.strategy {ga.strategy!r} "
                          "(antithetic sampling: pairs of mirrored samples)")
    if cfg.sim.warp_graph == "xla" and cfg.sim.warp_solver_loop != "fixed":
        raise ConfigError("sim.warp_graph: 'xla' needs sim.warp_solver_loop = 'fixed' (MuJoCo Warp's conditional "
                          "solver loop cannot be a node of XLA's graphs); allowed with 'conditional': 'warp'")
    if cfg.sim.impl == "warp" and cfg.sim.rough:
        # MJX-Warp keeps one height-field array for all worlds; the runs' own terrains need per-world data.
        raise ConfigError("sim.impl: 'warp' supports sim.terrain = 'flat' only (allowed with rough: 'jax')")
    return cfg


def load(path: str | Path, overrides: Mapping[str, Any] | None = None) -> ExperimentConfig:
    """Load a TOML (or resolved-JSON) config file, apply overrides, validate."""
    return resolve(read_file(path), overrides)


def read_file(path: str | Path) -> dict[str, Any]:
    """The values of a TOML (or resolved-JSON) config file, parsed, not yet resolved (:func:`load`)."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"config: {str(p)!r} is a directory (a config file is needed)")
    if not p.is_file():
        raise ConfigError(f"config: file {str(p)!r} not found")
    try:
        text = p.read_text()
        values = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"config: cannot parse {str(p)!r}: {e}") from e
    if not isinstance(values, dict):
        raise ConfigError(f"config: {str(p)!r} holds a JSON {type(values).__name__}, not an object of config tables")
    if not values:  # every default is the paper's full size: 20 runs x 150 walkers x 500 generations x 60 s
        raise ConfigError(f"config: {str(p)!r} sets nothing, which would be a paper-size run (150 walkers x 500 "
                          "generations x 60 s); start from a file in configs/ (configs/quick.toml: a short run; "
                          "configs/def.toml: the paper's default body)")
    return values


# Fields that change no result (only how often a checkpoint is written): a resume may change them.
RESULT_NEUTRAL = ("checkpoint_every",)
# Fields that change how fast, not what, a run computes: sim.warp_step computes the same step in one Warp call, two
# or three (merged: the same kernels; split: the kinematics once instead of twice), sim.warp_solver_loop the same
# solver iterations in a conditional node or a fixed loop; each bit-identical on Warp's CPU backend, on a GPU within
# Warp's run-to-run floor, which any two runs on MJX-Warp differ by. sim.warp_graph records the same kernels in
# Warp's graphs or XLA's (on a CPU there are none; its GPU check is bench-physics warp_xla). A resume, and a
# protocol's next part, may change them.
SPEED_ONLY = ("sim.warp_step", "sim.warp_solver_loop", "sim.warp_graph")
# What ``mjx-biped resume DIR --set`` may change: the neutral and speed-only fields, and ga.generations, the run's
# end (its winner is then drawn from the last generations of the new end: ga.retarget).
RESUME_SETTABLE = RESULT_NEUTRAL + SPEED_ONLY + ("ga.generations",)


# A directory a run reads only as it starts (preload: the source's winners, in the checkpoint from generation 0 on):
# two configs name the same source by its last component wherever it lies, so a protocol part started on the GPU
# machine (preload /tmp/mjx_biped_gpu/paper/sq) resumes from results/paper/sq-p here, and the next part there.
MOVABLE_PATHS = ("preload",)


def _compared(key: str, value: Any) -> Any:
    return PurePath(value).name if key in MOVABLE_PATHS and value else value


def differences(a: ExperimentConfig, b: ExperimentConfig, ignore: tuple[str, ...] = ()) -> list[str]:
    """The flat keys whose values differ between two configs, less ``ignore``, as ``key (a -> b)``
    (:data:`MOVABLE_PATHS` by their last component)."""
    fa, fb = flatten(a.to_dict()), flatten(b.to_dict())
    return [f"{k} ({fa.get(k)!r} -> {fb.get(k)!r})" for k in sorted(set(fa) | set(fb))
            if k not in ignore and _compared(k, fa.get(k)) != _compared(k, fb.get(k))]


# Sim fields the rollout reads from the model per world (sim.friction: geom_friction), so conditions that
# differ in them still batch into one compiled program (evaluator.check_group, sweep.batch_key).
PER_WORLD_SIM = ("friction",)

# A config saved before a physics choice existed ran the model it then had: these fill saved configs
# that lack them, so stored runs replay, resume and are analysed with their own physics.
LEGACY = {"sim.friction_model": "coulomb", "body.joint_compliance": "rigid", "body.welds": "rigid",
          "body.leg_geometry": "clean", "controller.at_stop": "servo", "sim.dampers": "implicit",
          "morph.init_sigma": 0.0,  # body genes' rates drawn as the controllers' before the setting existed
          "sim.warp_step": "separate",  # speed only (SPEED_ONLY), but a record says how it ran
          "sim.warp_solver_loop": "conditional", "sim.warp_graph": "warp",
          "sim.matmul": "default"}  # XLA's precision: TF32 matmuls on recent NVIDIA GPUs


def from_dict(d: Mapping[str, Any]) -> ExperimentConfig:
    """Rebuild a config saved with :meth:`ExperimentConfig.to_dict` (validated again); ConfigError for
    anything but a JSON object of config tables."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"not a config: a JSON object of config tables is expected, got {type(d).__name__}")
    flat = flatten(d)
    return resolve({**{k: v for k, v in LEGACY.items() if k not in flat}, **flat})
