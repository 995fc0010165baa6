"""Simulation parameters of each object: the scene, the randomization and the settle test.

One frozen dataclass holds everything that defines a dataset's physics, so a dataset file
can store it (as JSON in `sim_params`) and a reader can see exactly how it was made.

Example:
    >>> cfg = get_sim_config("cloth")
    >>> cfg.timestep, cfg.chunk_steps
    (0.002, 4)
"""

from __future__ import annotations

import dataclasses

from jaxtouch.core.errors import UnknownNameError

OBSTACLE_NAMES = ("sphere", "box", "capsule")
"""Obstacle types; a dataset's `obstacle_type` indexes this tuple (-1: no obstacle)."""


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Physics, randomization and acceptance parameters for one object's simulation."""

    object: str
    """Registry name of the object ('rope', 'cloth', 'softbody')."""
    count: tuple[int, int, int]
    """flexcomp vertex counts along x, y, z (C order matches the object's grid_shape)."""
    spacing: float
    """Rest distance between grid neighbours, metres."""
    dim: int
    """flex dimension: 1 rope, 2 cloth, 3 soft body."""
    mass: float
    """Total mass of the object, kg."""
    radius: float
    """Collision radius of the flex (half its thickness for self-contact), metres."""
    young: float
    """Young's modulus of the flex elasticity, Pa."""
    poisson: float
    """Poisson ratio of the flex elasticity."""
    thickness: float
    """Shell/rod thickness used by the elasticity model (dim 1 and 2), metres."""
    edge_damping: float
    """Damping along flex edges; keeps explicit Euler stable at the chosen timestep."""
    vertex_damping: float
    """Viscous damping on every vertex dof, N s/m: air drag that lets worlds settle."""
    selfcollide: bool
    """Whether the flex collides with itself (cloth: yes, so folds stack instead of merging)."""
    friction: float
    """Sliding friction of the object's contacts."""
    timestep: float
    """Physics timestep, seconds (integrator Euler: the discrete one crashes cloth in MJX-warp)."""
    chunk_steps: int
    """Physics steps per control chunk: the grab sets vertex velocities at each chunk's start,
    and the settle/blow-up checks run between chunks."""
    crumple_time: float
    """Duration of the perturbation phase, seconds; the settle test starts after it."""
    max_time: float
    """A world not settled by this simulated time is rejected."""
    settle_speed: float
    """A world is settled when every vertex is slower than this, m/s ..."""
    settle_chunks: int
    """... for this many consecutive chunks."""
    n_actions: int
    """Perturbations (pushes, pulls, squeezes) per world during the crumple phase."""
    action_kind: str
    """Perturbation family: 'fold' (cloth corner/edge pulls and pushes), 'throw' (rope),
    'squeeze' (soft body presses and shoves)."""
    obstacle_prob: float
    """Probability that a world has an obstacle (else only the floor)."""
    drop_height: tuple[float, float]
    """Range of the initial height of the object's lowest point above the obstacle top, metres."""
    max_tilt: float
    """Maximum initial tilt of the object away from its rest orientation, radians."""
    offset: float
    """Half-width of the uniform initial xy offset of the object's centre, metres."""
    scene_bound: float
    """A vertex beyond this |x|, |y| (or above it in z, or below the floor) has escaped."""
    naconmax: int
    """Contacts per world in the MJX-warp buffers, which also bound the broadphase pairs (a cloth
    folded in half has 4,440; overflow rejects the world)."""
    njmax: int
    """Constraint rows per world in the MJX-warp buffers (overflow rejects the world)."""
    families: tuple[tuple[str, float], ...] = (("drop", 1.0),)
    """Scene families (`jaxtouch.sim.families`) a dataset's worlds are drawn from, with their
    mixture weights: each world picks one (from its own key), and the dataset records which."""
    heldout_families: tuple[str, ...] = ()
    """Families no training configuration comes from: never in `families`, generated only on
    request (`simulate(..., families=...)`, `jaxtouch simulate --family`) for an
    out-of-distribution test set."""
    flip_prob: float = 0.0
    """Probability that a world starts turned over (a rotation by pi about the rest x axis
    before its pose): a sheet lands face-down as often as face-up at 0.5."""
    max_attempts: int = 20
    """Samples tried per configuration slot before simulate gives up."""
    mjx_solver: str = "newton"
    """Constraint solver of the MJX-warp backend: 'newton' or 'cg' (C MuJoCo always runs Newton,
    which it factorizes sparsely). MuJoCo Warp's Newton factorizes a dense nv x nv Hessian, so for
    the flex objects with hundreds of dofs CG is the faster of the two: 400-vertex cloth (nv = 1200)
    on the 2-core CPU, one world, 20 steps, 10.4 vs 1.0 steps/s from a crumpled state with ~400
    contacts and 41 vs 3.9 world-steps/s in free fall (`benchmarks/bench_sim.py --mjx-solvers`)."""
    mjx_iterations: int = 100
    """Most constraint-solver iterations per step of the MJX-warp backend (MuJoCo's default, 100;
    C MuJoCo keeps the default). MuJoCo Warp iterates a batch until its last world converges (a
    converged world skips the work), so the slowest world of a batch sets every world's step time.
    The cloth caps its CG at 20 (in a settle, C's CG needs a mean 23-48 per step, up to 100): on an
    H100, 1,024 worlds, 15.6 settled/s against 9.65 at 100, the settle rate and mean settle time
    unchanged (77.5 vs 76.7 %, 3.51 vs 3.49 s); on a cloth folded in half MJX-warp then stays
    within 1.2 mm of C's Newton over 10 steps (0.02 mm at 100). docs/simulation.md has the rest."""

    @property
    def n_vertices(self) -> int:
        return self.count[0] * self.count[1] * self.count[2]

    @property
    def chunk_time(self) -> float:
        return self.timestep * self.chunk_steps

    @property
    def crumple_chunks(self) -> int:
        return int(round(self.crumple_time / self.chunk_time))

    @property
    def max_chunks(self) -> int:
        return int(round(self.max_time / self.chunk_time))

    def __post_init__(self):
        # JSON (a dataset's sim_params) gives lists; the config must stay hashable.
        object.__setattr__(self, "families", tuple((str(n), float(w)) for n, w in self.families))
        object.__setattr__(self, "heldout_families", tuple(str(n) for n in self.heldout_families))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes) -> "SimConfig":
        return dataclasses.replace(self, **changes)


SCENE_MIXTURES: dict[str, tuple[tuple[str, float], ...]] = {
    "cloth": (("drop", 0.3), ("hang", 0.25), ("drag", 0.2), ("pile", 0.25)),
    "rope": (("drop", 0.35), ("hang", 0.3), ("drag", 0.35)),
    "softbody": (("drop", 0.5), ("hang", 0.25), ("drag", 0.25)),
}
"""The training mixture of scene families of each object's preset (docs/simulation.md)."""
HELDOUT_FAMILIES = ("edge",)
"""The family held out of every object's training data: lying over a table edge."""

SIM_CONFIGS: dict[str, SimConfig] = {
    "cloth": SimConfig(
        object="cloth", count=(20, 20, 1), spacing=0.04, dim=2, mass=0.2, radius=0.006,
        young=6521.86, poisson=0.4, thickness=0.0026833, edge_damping=0.01, vertex_damping=5e-3,
        selfcollide=True, friction=0.8, timestep=0.002, chunk_steps=4, crumple_time=2.4,
        max_time=5.0, settle_speed=0.03, settle_chunks=12, n_actions=3, action_kind="fold",
        obstacle_prob=1.0, drop_height=(0.05, 0.25),
        max_tilt=0.5, offset=0.12, scene_bound=2.0, naconmax=8000, njmax=24000, mjx_solver="cg", mjx_iterations=20,
        families=SCENE_MIXTURES["cloth"], heldout_families=HELDOUT_FAMILIES, flip_prob=0.5,
    ),
    "rope": SimConfig(
        object="rope", count=(40, 1, 1), spacing=0.025, dim=1, mass=0.1, radius=0.008,
        young=3e4, poisson=0.0, thickness=0.01, edge_damping=0.01, vertex_damping=2e-3,
        selfcollide=False, friction=0.8, timestep=0.001, chunk_steps=8, crumple_time=1.6,
        max_time=5.0, settle_speed=0.03, settle_chunks=12, n_actions=3, action_kind="throw",
        obstacle_prob=0.5, drop_height=(0.02, 0.2),
        max_tilt=0.3, offset=0.15, scene_bound=2.0, naconmax=400, njmax=1600,
        families=SCENE_MIXTURES["rope"], heldout_families=HELDOUT_FAMILIES, flip_prob=0.5,
    ),
    "softbody": SimConfig(
        object="softbody", count=(6, 6, 6), spacing=0.04, dim=3, mass=0.5, radius=0.005,
        young=5288.5, poisson=0.375, thickness=0.0, edge_damping=0.05, vertex_damping=2e-3,
        selfcollide=False, friction=1.0, timestep=5e-4, chunk_steps=16, crumple_time=1.6,
        max_time=5.0, settle_speed=0.03, settle_chunks=12, n_actions=2, action_kind="squeeze",
        obstacle_prob=0.7, drop_height=(0.01, 0.1),
        max_tilt=3.1416, offset=0.1, scene_bound=2.0, naconmax=1000, njmax=4000, mjx_solver="cg",
        families=SCENE_MIXTURES["softbody"], heldout_families=HELDOUT_FAMILIES, flip_prob=0.5,
    ),
}


def get_sim_config(name: str) -> SimConfig:
    """The default simulation config of an object; raises UnknownNameError."""
    try:
        return SIM_CONFIGS[name]
    except KeyError:
        raise UnknownNameError(f"no simulation for object {name!r}; known: {', '.join(SIM_CONFIGS)}") from None
