"""The genotypes: what every gene of an individual means, written once.

An individual is a controller genome and a leg genotype:

- the controller genome, flat (..., C*I): C controllers x I input weights (the paper's body 6 x 19
  = 114, the lateral body 7 x 21 = 147), laid out by :class:`Layout`; the last weight of each
  controller is its own mutation rate sigma_c;
- the body genotype (..., 2K), laid out by :class:`BodyLayout`: K body genes, each followed by its own
  mutation rate. The paper's is the leg genotype, K = 1: columns :data:`LEG_MULTIPLIER` (1 = albatross
  legs, 2 = about the default length; range [:data:`LEG_MIN`, :data:`LEG_MAX`]) and :data:`LEG_SIGMA`;
  a ``[morph]`` table makes any body dimension or mass a gene (config.MorphConfig).

The layout has no default: a lateral 7 x 21 genome read as 6 x 19 is an error, not a silent misread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_CONTROLLERS = 6
N_INPUTS = 19
GENOME_SIZE = N_CONTROLLERS * N_INPUTS
CONTROLLERS = ("upper_body", "interleg", "stance_knee", "swing_knee", "stance_ankle", "swing_ankle")
UB, IL, STK, SWK, STA, SWA = range(N_CONTROLLERS)
HIP_ROLL = 6  # the 7th controller of the lateral body (Solomon's lateral hip actuator)
BIAS, SIGMA = 17, 18  # paper layout: input 17 is the bias; the weight of input 18 IS the mutation rate

LEG_MULTIPLIER, LEG_SIGMA = 0, 1  # the leg genotype's columns (BodyLayout with K = 1)
LEG_MIN, LEG_MAX = 1.0, 2.0        # the leg multiplier's range (section 5.2)

# Local configuration: each controller sees its own joint's angle and rate (A28).
LOCAL_INPUTS = np.array([[0, 1], [4, 5], [6, 7], [8, 9], [10, 11], [12, 13], [15, 16]])


@dataclass(frozen=True)
class Layout:
    """Genotype layout: which controllers exist and which inputs each reads.

    A controller's genes are its input weights in input order: the sensor values (15 in the
    paper's body: angle/rate pairs 0-13 and the both-feet flag 14; the lateral body appends the hip
    roll angle and rate as 15-16), then its P and D gain constants, the bias and sigma (always the
    last gene: the controller's own mutation rate). The paper's layout is 6 x 19 = 114 genes, the
    lateral one 7 x 21 = 147.
    """

    lateral: bool = False
    inputs: str = "local"   # "local" (the paper, A28) or "full" (Solomon's fully connected)

    @property
    def n_controllers(self) -> int:
        return N_CONTROLLERS + int(self.lateral)

    @property
    def n_sensors(self) -> int:
        return 15 + 2 * int(self.lateral)

    @property
    def n_inputs(self) -> int:
        return self.n_sensors + 4

    @property
    def genome_size(self) -> int:
        return self.n_controllers * self.n_inputs

    @property
    def bias(self) -> int:
        return self.n_inputs - 2

    @property
    def sigma(self) -> int:
        return self.n_inputs - 1

    @property
    def controllers(self) -> tuple[str, ...]:
        return CONTROLLERS + (("hip_roll",) if self.lateral else ())

    @property
    def local_inputs(self) -> np.ndarray:
        """(C, 2) indices of each controller's own angle and rate input."""
        return LOCAL_INPUTS[: self.n_controllers]

    def mask(self) -> np.ndarray:
        """(C, I) 0/1 mask of the genes each controller reads.

        "local": its own joint's angle and rate, the bias and sigma. "full": every joint angle and
        rate (every sensor but the both-feet flag), the bias and sigma. The genotype keeps all
        genes per controller either way; unread genes drift neutrally.
        """
        mask = np.zeros((self.n_controllers, self.n_inputs), np.float32)
        for c, (a, b) in enumerate(self.local_inputs):
            mask[c, [a, b, self.bias, self.sigma]] = 1.0
            if self.inputs == "full":
                mask[c, [i for i in range(self.n_sensors) if i != 14]] = 1.0
        return mask


def layout_of(cfg) -> Layout:
    """The genotype layout of an :class:`~mjx_biped.config.ExperimentConfig`."""
    return Layout(lateral=cfg.body.lateral, inputs=cfg.controller.inputs)


def weight_mask(inputs: str = "local") -> np.ndarray:
    """(6, 19) mask of the paper's body (see :meth:`Layout.mask`)."""
    return Layout(False, inputs).mask()




@dataclass(frozen=True)
class BodyLayout:
    """The body genotype: K genes (scale factors of body parameters), each followed by its mutation
    rate, (..., 2K) = [g_0, sigma_0, g_1, sigma_1, ...]; with their ranges and start values.

    The paper's leg genotype is the K = 1 layout "leg" (``paper``: generation 0 drawn from
    U{1.0, 1.1, ..., 2.0}, section 5.3); a ``[morph]`` table gives its genes by name (``init``
    "start" or "uniform"; ``frozen``: the genes never mutate, the body-frozen control).
    """

    names: tuple[str, ...] = ("leg",)
    lo: tuple[float, ...] = (LEG_MIN,)
    hi: tuple[float, ...] = (LEG_MAX,)
    start: tuple[float, ...] = (LEG_MIN,)
    init: str = "paper"
    frozen: bool = False
    init_sigma: float = 0.0  # generation 0's rates: 0 drawn as the controllers' (config.MorphConfig)

    @property
    def n_genes(self) -> int:
        return len(self.names)

    @property
    def size(self) -> int:
        return 2 * self.n_genes

    def values(self, body):
        """(..., K) gene values of (..., 2K) body genotypes (numpy or JAX)."""
        return body[..., 0::2]

    def sigmas(self, body):
        """(..., K) mutation rates."""
        return body[..., 1::2]

    def named(self, body) -> dict[str, float]:
        """One individual's body genes by name."""
        return {n: float(v) for n, v in zip(self.names, np.asarray(body)[0::2])}


# A body parameter is a scale factor (1 = the table's value) of one dimension or mass. The sided ones
# exist per side (key + "_L" / "_R"); a gene of that name sets both sides (morph.symmetric) or, named
# with its side, one.
SIDED = ("thigh", "shank", "foot", "thigh_width", "shank_width", "foot_width",
         "hip_mass", "thigh_mass", "shank_mass", "foot_mass", "tuck")
# Sided genes of some bodies only. ``tuck``: the scale of a leg's crouched start pose, its segment pitches
# (morphology.Morphology.pitches; 1 = the table's crouch, 0 = straight legs): only bt starts crouched.
SIDED_OF = {"tuck": ("bt",)}
# Genes whose range may reach 0: a tuck of 0 is straight legs (a pose's scale, no part vanishes).
ZERO_OK = ("tuck",)
UNSIDED = {"torso_mass": ("def", "sq", "bt"), "hip_width": ("def", "sq", "bt"),
           "sphere_radius": ("sq",), "base_size": ("sq",), "base_mass": ("sq",), "counterweight": ("bt",)}
# The paper's leg gene: thigh and shank of a side together.
LEG = ("thigh", "shank")
# How inertia tensors follow the body genes (physics.morphology.segment_inertia): scaled with sizes and
# masses, or as the table's (the paper's leg gene: they never change, A5).
INERTIA_LAWS = ("scaled", "table")


def gene_keys(gene: str, body: str) -> tuple[str, ...]:
    """The parameter keys (Morphology.scale) that body gene ``gene`` scales on body ``body``; raises
    ValueError for a gene this body does not have."""
    if gene in UNSIDED:
        if body not in UNSIDED[gene]:
            raise ValueError(f"{gene!r} is a gene of body {' or '.join(UNSIDED[gene])} only, not {body!r}")
        return (gene,)
    base, sides = gene, ("L", "R")
    if gene[-2:] in ("_L", "_R"):
        base, sides = gene[:-2], (gene[-1],)
    parts = LEG if base == "leg" else (base,) if base in SIDED else None
    if parts is None:
        names = ", ".join(("leg",) + tuple(g for g in SIDED if body in SIDED_OF.get(g, (body,)))
                          + tuple(g for g, b in UNSIDED.items() if body in b))
        raise ValueError(f"{gene!r} is not a body gene of {body!r} ({names}; sided ones also with _L or _R)")
    if base in SIDED_OF and body not in SIDED_OF[base]:
        raise ValueError(f"{gene!r} is a gene of body {' or '.join(SIDED_OF[base])} only, not {body!r}")
    return tuple(f"{p}_{s}" for p in parts for s in sides)


def tucked(cfg) -> bool:
    """Whether a ``[morph]`` gene scales a start pose (``tuck``): the legs' kinematics and joint stops are
    then per-world (physics.body_genes.BodyMap, rollout.world_step)."""
    m = getattr(cfg, "morph", None)
    return bool(m and m.genes) and any(k.startswith("tuck_") for g in m.names for k in gene_keys(g, cfg.body.morphology))


def body_layout_of(cfg) -> BodyLayout:
    """The body genotype layout of an :class:`~mjx_biped.config.ExperimentConfig`: its ``[morph]``
    genes, or the paper's leg genotype."""
    m = cfg.morph
    if not m.genes:
        return BodyLayout()
    return BodyLayout(names=m.names, lo=tuple(g.lo for g in m.genes), hi=tuple(g.hi for g in m.genes),
                      start=tuple(g.start for g in m.genes), init=m.init, frozen=m.frozen,
                      init_sigma=m.init_sigma)


def weights(genomes, layout: Layout):
    """(..., C*I) flat genomes -> (..., C, I) controller weights (numpy or JAX arrays)."""
    if genomes.shape[-1] != layout.genome_size:
        raise ValueError(f"genomes of {genomes.shape[-1]} genes do not fit {layout} ({layout.genome_size} genes)")
    return genomes.reshape(genomes.shape[:-1] + (layout.n_controllers, layout.n_inputs))


def flat(w, layout: Layout):
    """(..., C, I) controller weights -> (..., C*I) flat genomes."""
    return w.reshape(w.shape[:-2] + (layout.genome_size,))


def random_genomes(rng: np.random.Generator, shape: tuple[int, ...], layout: Layout, sigma: float = 0.03) -> np.ndarray:
    """(*shape, C*I) float32 genomes drawn like the GA's initial weights (U{-0.05..0.05} in steps of
    0.01), every sigma_c = ``sigma``: for tests and benchmarks."""
    g = rng.integers(-5, 6, size=tuple(shape) + (layout.n_controllers, layout.n_inputs)) / 100.0
    g[..., layout.sigma] = sigma
    return flat(g, layout).astype(np.float32)
