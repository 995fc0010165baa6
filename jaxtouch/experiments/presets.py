"""Presets of the reproduction: what `jaxtouch reproduce --preset NAME` runs.

A preset is a frozen, typed config; the three below differ only in size. Each preset's
docstring says the command, the machine it is meant for, its measured runtime and the
expected result (measured numbers are in the README and the committed report).

Seeds: an *evaluation seed* picks random touch sets, touch noise and the initial random
touches of a rollout; a *training seed* initializes and trains an ensemble or policy.
Every experiment in every preset evaluates one trained model per (object, architecture)
over several evaluation seeds; the report says so next to every std.
"""

from __future__ import annotations

import dataclasses

from jaxtouch.core.errors import UnknownNameError

ALL_POLICIES = ("random", "variance", "gpis", "gp", "learned", "oracle")


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """Everything that sets the size of a reproduction run."""

    name: str
    """Preset name, recorded in every result file (a result of another preset is recomputed)."""
    data: str = "shipped"
    """'shipped' (data/<object>.npz) or 'synthetic' (`jaxtouch.core.data.synthetic`, for tests)."""
    synthetic_configs: int = 60
    """Configurations per object when `data == 'synthetic'`."""
    train: bool = False
    """False: use the shipped checkpoints. True: train every estimator, baseline and
    acquisition policy from scratch into `<out>/checkpoints` (skipping finished ones)."""
    train_steps: int | None = None
    """Adam steps per ensemble member when training; None keeps TrainConfig's default (2,500)."""
    train_batch_size: int | None = None
    """Configurations per member per Adam step (and validation configurations); None: defaults."""
    members: int = 5
    """Ensemble members when training (the paper's M = 5)."""
    model_width: int | None = None
    """Token width d when training; None keeps ModelConfig's default (the paper's 128)."""
    acquisition_preset: str = "default"
    """The learned acquisition's training schedule, a name of `jaxtouch.active.acquisition.TRAIN_PRESETS`
    ('default' is the shipped checkpoints' schedule)."""
    baseline_fit_sets: int | None = None
    """Train touch sets the IDW power and GP are fitted on; None keeps the fits' defaults."""
    gp_kernels: tuple[str, ...] | None = None
    """GP kernel families the fit chooses between; None: all of the fit's default families."""
    gp_fit_steps: int | None = None
    """Adam steps of the GP marginal-likelihood fit; None keeps its default."""
    gpis_candidate: tuple[float, float, float] | None = None
    """One GPIS candidate (lengthscale and offset in mean edge lengths, amplitude in
    lengthscales) taken without the fit's grid search; None: the grid search."""
    training_seed: int = 0
    """Seed of every training run (ensembles, baselines, acquisition)."""

    estimation_seeds: int = 3
    """Evaluation seeds of Table I, the ablation and the soft body (the paper: 3)."""
    estimation_configs: int | None = None
    """Test configurations of the estimation experiments; None: the whole test split."""
    active_seeds: int = 10
    """Evaluation seeds of the cheap active-sensing policies (the paper: up to 10)."""
    active_configs: int | None = None
    """Test configurations of the cheap policies; None: the whole test split."""
    oracle_seeds: int = 10
    """Evaluation seeds of the EER oracle, a prefix of the cheap policies' seeds."""
    oracle_configs: int | None = None
    """Test configurations of the oracle, a prefix of the cheap policies' configurations."""
    policies: tuple[str, ...] = ALL_POLICIES
    """Active-sensing policies; 'random' is the reference and always runs."""
    active_objects: tuple[str, ...] = ("cloth", "rope", "softbody")
    """Objects of the active-sensing experiments (Table II is cloth)."""
    occlusion_objects: tuple[str, ...] = ("cloth", "rope")
    """Objects of the occlusion experiment (thirds of their active-sensing test configurations)."""
    oracle_sampled_candidates: int | None = None
    """None: the exact EER oracle (every untouched vertex scored each step). A number: the
    oracle scores that many random untouched candidates per step, a cheaper lower bound
    for CPU presets; the report says so wherever the oracle appears. A preset that trains its
    acquisition trains it on targets scored over the same number of random candidates."""
    oracle_candidates: int | None = 200
    """Candidate reconstructions the oracle runs at once (bounds memory); None: all N."""
    oracle_draws: int | None = None
    """Noise draws D of the expected oracle (`jaxtouch.active.oracle`); None: `oracle.DEFAULT_DRAWS`.
    The oracle of every experiment and the acquisition's targets expect over these draws."""
    sensitivity: bool = True
    """Run the sensitivity table (`jaxtouch.experiments.sensitivity`: 3 vs 5 initial touches,
    sigma at 1 % and 2 % of each object's extent) on the active objects, at the active sizes."""
    sensitivity_objects: tuple[str, ...] | None = None
    """Objects of the sensitivity table; None: the active objects."""
    sensitivity_policies: tuple[str, ...] | None = None
    """Policies of the sensitivity table beside random; None: the preset's (the oracle included)."""
    sensitivity_oracle_size: tuple[int, int] | None = None
    """(configurations, seeds) of the oracle in each regime of the sensitivity table, a prefix of
    the other policies' (so paired); None: the active experiment's oracle size (`policy_size`)."""
    robustness: bool = True
    """Run the scene-robustness experiment (`jaxtouch.experiments.robustness`: the held-out scene
    family and the grid symmetries, at the estimation sizes) on every object with a held-out set."""
    robustness_objects: tuple[str, ...] = ("cloth", "rope", "softbody")
    """Objects of the scene-robustness experiment."""
    vision: bool = True
    """Run the vision-available experiment (`jaxtouch.experiments.vision`, needs the depth renders)."""
    qualitative_touches: int = 15
    """Touches of the qualitative figure (the paper: 15)."""
    batch_size: int = 16
    """Configurations (times seeds) evaluated at once in estimation and cheap rollouts."""
    oracle_batch_size: int = 2
    """Oracle rollouts run at once (each reconstructs N candidates per step)."""
    seed: int = 0
    """Root evaluation key: every experiment folds its name and the object into it."""

    def __post_init__(self):
        if self.data not in ("shipped", "synthetic"):
            raise UnknownNameError(f"preset data must be 'shipped' or 'synthetic', got {self.data!r}")
        unknown = sorted((set(self.policies) | set(self.sensitivity_policies or ())) - set(ALL_POLICIES))
        if unknown:
            raise UnknownNameError(f"unknown policies {unknown}; known: {', '.join(ALL_POLICIES)}")
        if "random" not in self.policies:
            object.__setattr__(self, "policies", ("random",) + tuple(self.policies))

    def policy_size(self, policy: str, *, sensitivity: bool = False) -> tuple[int | None, int]:
        """(configurations, seeds) a policy is evaluated on; the oracle gets its own budget, and in
        the sensitivity table (`sensitivity=True`) at most `sensitivity_oracle_size`."""
        if policy != "oracle":
            return self.active_configs, self.active_seeds
        caps = [n for n in (self.active_configs, self.oracle_configs) if n is not None]
        seeds = min(self.oracle_seeds, self.active_seeds)
        if sensitivity and self.sensitivity_oracle_size is not None:
            caps.append(self.sensitivity_oracle_size[0])
            seeds = min(seeds, self.sensitivity_oracle_size[1])
        return (min(caps) if caps else None), seeds


def tiny() -> ReproduceConfig:
    """The test preset: synthetic data, tiny freshly trained models; the whole pipeline.

    Command: used by tests/test_reproduce.py (not a CLI preset of its own, but
    `jaxtouch reproduce --preset tiny --out /tmp/t` runs it too).
    Runtime: about 4 minutes on a 2-core CPU (227 s alone beside a rollout job, 2026-12-22; almost
    all of it XLA compilation of the tiny programs).
    Expected result: a REPORT.md with every section filled; the numbers mean nothing
    (tiny models on synthetic shapes).
    """
    return ReproduceConfig(
        name="tiny", data="synthetic", synthetic_configs=30, train=True, train_steps=10, members=2,
        train_batch_size=4, model_width=16, acquisition_preset="tiny", baseline_fit_sets=8,
        gp_kernels=("rbf",), gp_fit_steps=10, gpis_candidate=(2.0, 1.0, 1.0),
        oracle_sampled_candidates=8, vision=False, sensitivity=False, robustness_objects=("rope",),
        estimation_seeds=2, estimation_configs=6, active_seeds=2, active_configs=3,
        oracle_seeds=2, oracle_configs=3, batch_size=6, oracle_batch_size=3,
    )


def quick() -> ReproduceConfig:
    """Shipped data and checkpoints on a subset of the test configurations.

    Command: `jaxtouch reproduce --preset quick --out results/quick`
    Machine: a 2-core CPU (the development machine); runtime stated in the README.
    Expected result: every section of the report filled. Estimation numbers over 30
    configurations x 3 seeds; cheap policies over 15 configurations x 2 seeds; the oracle
    over 3 configurations x 2 seeds and, to fit a CPU, scoring 32 random candidates per step
    over one noise draw instead of 4 (a lower bound on the full oracle, flagged in the report;
    docs/active.md measures what D = 1 loses). The sensitivity table: cloth's random, GP
    (GPIS variance and the grid GP's variance) and learned policies (its oracle took about 225 s
    a regime at D = 4 on the 2-core CPU, 4 regimes; the paper preset runs every policy on every
    object). The vision experiment uses the
    shipped `checkpoints/cloth/vision` (256 depth points per frame) and the cached renders
    `data/cloth_vision.npz`, at the same sizes. Runtime on the 2-core CPU: see the README.
    """
    return ReproduceConfig(
        name="quick", data="shipped", train=False,
        estimation_seeds=3, estimation_configs=30,
        active_seeds=2, active_configs=15, oracle_seeds=2, oracle_configs=3, oracle_sampled_candidates=32,
        oracle_draws=1, sensitivity_objects=("cloth",), sensitivity_policies=("random", "gpis", "gp", "learned"),
    )


def paper() -> ReproduceConfig:
    """The full protocol of the paper, trained from scratch.

    Command: `jaxtouch reproduce --preset paper --out DIR`, in pieces with `--only`
    (the README lists the GPU sequence; each piece is resumable and skips finished work).
    Machine: one GPU (H100); wall time measured and stated in the README.
    Expected result: Table I / ablation / soft body over the whole test split x 3 seeds;
    active sensing over the whole test split x 10 seeds for every deployable policy and x 3
    seeds (the first 3 of those 10, so paired; 600 rollouts per object) for the exact oracle;
    the sensitivity table's oracle on the first 50 configurations x 2 seeds of each regime (its
    four regimes at the full oracle size would be four more active experiments of GPU time).
    The paper asks for "up to 10 seeds" (and 3 for estimation); the oracle is an upper bound
    rather than a policy one deploys, and its rollouts are almost all of the run's GPU time
    (on an H200: cloth 6.6 rollouts/s, soft body 13/s, the vision oracle 1.8/s): at 10 seeds
    about 26 minutes of GPU time, at 5 about 13, at 3 about 8 (a 2-core CPU is far slower: a
    cloth oracle rollout takes minutes there).
    """
    return ReproduceConfig(
        name="paper", data="shipped", train=True,
        estimation_seeds=3, estimation_configs=None,
        active_seeds=10, active_configs=None, oracle_seeds=3, oracle_configs=None,
        sensitivity_oracle_size=(50, 2), batch_size=64, oracle_batch_size=8,
    )


def protocol() -> ReproduceConfig:
    """The paper's evaluation protocol on the shipped models: `paper` without the training.

    Command: `jaxtouch reproduce --preset protocol --out DIR` (or a part of it with `--only`).
    Machine: the estimation parts (table1, ablation, softbody: the whole test split x 3 seeds)
    run on a 2-core CPU in minutes; the active-sensing parts (exact oracle, 5 seeds) want a GPU.
    Expected result: the shipped estimators were trained with the paper's schedule, so the
    estimation numbers are those a `paper` run's own models would be measured at, up to the
    training seed's spread.
    """
    return dataclasses.replace(paper(), name="protocol", train=False)


PRESETS = {"tiny": tiny, "quick": quick, "paper": paper, "protocol": protocol}


def get_preset(name: str) -> ReproduceConfig:
    """The preset called `name`; UnknownNameError lists the known ones."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise UnknownNameError(f"unknown preset {name!r}; known presets: {', '.join(PRESETS)}") from None
