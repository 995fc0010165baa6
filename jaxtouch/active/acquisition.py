"""The learned acquisition: a small MLP that predicts, from belief features only, how
much touching each candidate vertex would lower the error.

Features are per candidate vertex and scale-free, so one network runs unchanged on the
rope (1D grid), the cloth (2D) and the soft body (3D):

| feature | columns | why |
|---|---|---|
| ensemble-mean position | 3 | relative to the belief's centroid over its RMS radius: where the vertex is believed to be |
| ensemble variance | 1 | log1p(variance / mean variance over vertices): where the members disagree |
| grid position | 3 | normalized grid coordinates, zero-padded to 3 (rope 1, cloth 2, soft body 3 real) |
| fraction observed | 1 | touches so far / N: how much the belief has already settled |
| nearest observation | 1 | grid distance to the nearest touched vertex: coverage |
| local variance (optional) | 1 | the variance feature smoothed over a grid neighbourhood: uncertain regions, not lone outliers |

The target of candidate c in state S is the percent change of the true error,
100 (E(S + {c}) - E(S)) / E(S), from the EER oracle (`jaxtouch.active.oracle`, by default the
expectation over D draws of the touch's noise, independent of the rollout's own noise); the policy touches the candidate
with the lowest prediction. Training regresses onto these targets on on-policy rollouts
with epsilon-greedy exploration (SPEC: epsilon = 0.4; training greedily on its own
choices alone caused covariate shift), over several rounds of collection whose states are
aggregated (round 0 touches at random). An optional listwise ranking term (softmax
cross-entropy between predicted and oracle orderings) weights what the policy actually
uses, the ordering of candidates within a state.

Example (a seconds-long schedule on the shipped rope estimator; the shipped policies were
trained with `TRAIN_PRESETS["default"]`):
    >>> import tempfile
    >>> import jaxtouch
    >>> est = jaxtouch.load("rope")
    >>> train_vertices = jaxtouch.core.data.load("rope").train.positions
    >>> schedule = AcquisitionTrainConfig(rounds=2, configs_per_round=2, steps_per_round=10, batch_states=4, budget=3)
    >>> params, history = train(est.spec, est.ensemble.belief, est.params, train_vertices, AcquisitionConfig(),
    ...                         schedule, jax.random.key(0), log=None)
    >>> len(history["collection_final_error"]), len(history["loss"])   # per round, per Adam step
    (2, 20)
    >>> path = save(Path(tempfile.mkdtemp()) / "acquisition", params, AcquisitionConfig(), meta={"object": "rope"})
    >>> restored, config, meta = load(path)
    >>> config == AcquisitionConfig(), meta["object"]
    (True, 'rope')
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from pathlib import Path
from typing import Any, Callable

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float, PRNGKeyArray

from jaxtouch.active import oracle
from jaxtouch.active.rollout import BeliefFn, PolicyContext, rollout
from jaxtouch.core import assets, checkpoint, interrupts, symmetry
from jaxtouch.core.checks import check_fraction, check_positive
from jaxtouch.core.errors import (
    CheckpointError,
    ConfigError,
    JaxtouchError,
    UnknownNameError,
)
from jaxtouch.core.metrics import mean_vertex_error
from jaxtouch.core.objects import OBJECTS, ObjectSpec
from jaxtouch.core.touch import SIGMA
from jaxtouch.core.types import Belief, Touches

_SYMMETRY_STREAM = 0x5E7
"""fold_in constant of a round key that draws the round's grid symmetries."""

BASE_FEATURES = (
    "mean_x", "mean_y", "mean_z", "log_variance", "grid_0", "grid_1", "grid_2",
    "fraction_observed", "nearest_observation",
)


@dataclasses.dataclass(frozen=True)
class AcquisitionConfig:
    """The acquisition network and its features (saved with the checkpoint)."""

    hidden: tuple[int, ...] = (64, 64)
    """Widths of the MLP's hidden layers."""
    local_variance: bool = False
    """Add the neighbourhood-smoothed variance feature (off in the paper's plain version)."""
    local_radius: float = 0.15
    """Gaussian bandwidth of the local-variance smoothing, in normalized grid units."""

    def __post_init__(self):
        hidden = tuple(self.hidden) if isinstance(self.hidden, (tuple, list)) else None
        if not hidden or not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden):
            raise ConfigError(f"hidden must be a non-empty list of positive integer widths, got {self.hidden!r}",
                              argument="hidden")
        object.__setattr__(self, "hidden", hidden)
        check_positive(self.local_radius, "local_radius")

    @property
    def feature_names(self) -> tuple[str, ...]:
        return BASE_FEATURES + (("local_variance",) if self.local_variance else ())

    @property
    def n_features(self) -> int:
        return len(self.feature_names)


@dataclasses.dataclass(frozen=True)
class AcquisitionTrainConfig:
    """How the acquisition is trained: rounds of eps-greedy collection, then Adam regression."""

    rounds: int = 4
    """Collection rounds; round 0 touches at random, later rounds are eps-greedy on the current network."""
    configs_per_round: int = 64
    """Training configurations rolled out per round (one rollout each)."""
    epsilon: float = 0.4
    """Probability of a random touch at each step of rounds >= 1 (SPEC: 0.4)."""
    budget: int | None = None
    """Touches per collection rollout; None: the object's largest budget."""
    steps_per_round: int = 600
    """Adam steps after each round, on all states collected so far."""
    batch_states: int = 32
    """States (each with all N candidates) per Adam step."""
    learning_rate: float = 1e-3
    """Adam learning rate."""
    rank_weight: float = 0.0
    """Weight of the listwise ranking loss beside the MSE (0: plain regression)."""
    rank_temperature: float = 1.0
    """Softmax temperature of the ranking loss, in percent-change units."""
    oracle_batch_size: int | None = None
    """Candidates reconstructed at once by the oracle; None: all N (bound it on cloth)."""
    oracle_candidates: int | None = None
    """Candidates the oracle scores per training state, drawn uniformly among the untouched
    (the others are masked out of the loss); None: every candidate. Cuts the collection
    cost by N / oracle_candidates where the full oracle is too slow (cloth on a CPU)."""
    oracle_variant: str = "expected"
    """The oracle that makes the targets: 'expected' (the EER oracle, the default), 'noise_free'
    or 'clairvoyant' (`jaxtouch.active.oracle.VARIANTS`; the shipped checkpoints before the expected
    oracle were trained on 'clairvoyant' targets)."""
    oracle_draws: int = oracle.DEFAULT_DRAWS
    """Noise draws D of the expected oracle per training state."""
    rollout_batch_size: int | None = 8
    """Collection rollouts run at once (each holds N candidate reconstructions per step, so
    cloth needs a small number); None: all configurations of the round."""
    augment_symmetry: bool = True
    """Relabel every collected training configuration by a uniformly drawn symmetry of the
    object's grid (`jaxtouch.core.symmetry`) before its rollout: free, exact augmentation, so
    the policy's grid-position features do not learn which way up the material lies. A
    checkpoint whose train config predates this field was trained without it (`from_dict`
    reads it as False)."""

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "AcquisitionTrainConfig":
        """The schedule from a checkpoint's JSON (`dataclasses.asdict`); CheckpointError on unknown fields."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise CheckpointError(f"acquisition train config has unknown fields {unknown} (written by a newer jaxtouch?)")
        return cls(**{"augment_symmetry": False, **d})

    def __post_init__(self):
        for name in ("rounds", "configs_per_round", "steps_per_round", "batch_states"):
            check_positive(getattr(self, name), name, integer=True, minimum=1, inclusive=True)
        for name in ("budget", "oracle_batch_size", "oracle_candidates", "rollout_batch_size"):
            if getattr(self, name) is not None:
                check_positive(getattr(self, name), name, integer=True, minimum=1, inclusive=True)
        check_fraction(self.epsilon, "epsilon")
        check_positive(self.learning_rate, "learning_rate")
        check_positive(self.rank_weight, "rank_weight", inclusive=True)
        check_positive(self.rank_temperature, "rank_temperature")


TRAIN_PRESETS: dict[str, AcquisitionTrainConfig] = {
    # CPU smoke size: seconds on rope with a small estimator.
    "tiny": AcquisitionTrainConfig(rounds=2, configs_per_round=4, steps_per_round=40, batch_states=8, budget=6),
    # The shipped checkpoints (GPU): 4 rounds x 64 configurations.
    "default": AcquisitionTrainConfig(),
}


class AcquisitionMLP(nn.Module):
    """Per-candidate MLP: features (..., F) -> predicted percent change of the error (...)."""

    hidden: tuple[int, ...]

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.gelu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]


def features(ctx: PolicyContext, config: AcquisitionConfig) -> Float[Array, "N F"]:
    """Per-candidate belief features (see the module docstring); reads no ground truth."""
    belief, grid = ctx.belief, ctx.grid
    n, d = grid.shape
    centroid = jnp.mean(belief.mean, axis=0)
    radius = jnp.sqrt(jnp.mean(jnp.sum((belief.mean - centroid) ** 2, axis=-1))) + 1e-6
    position = (belief.mean - centroid) / radius
    relative_variance = belief.variance / (jnp.mean(belief.variance) + 1e-12)
    log_variance = jnp.log1p(relative_variance)
    grid3 = jnp.pad(grid, ((0, 0), (0, 3 - d)))
    fraction = jnp.broadcast_to(ctx.touches.count / n, (n,)).astype(jnp.float32)
    touched_grid = grid[ctx.touches.vertex_ids]                                  # (K, d)
    dist = jnp.linalg.norm(grid[:, None, :] - touched_grid[None, :, :], axis=-1)  # (N, K)
    nearest = jnp.min(jnp.where(ctx.touches.mask[None, :], dist, jnp.sqrt(d)), axis=-1)
    columns = [position, log_variance[:, None], grid3, fraction[:, None], nearest[:, None]]
    if config.local_variance:
        sq = jnp.sum((grid[:, None, :] - grid[None, :, :]) ** 2, axis=-1)
        weights = jnp.exp(-0.5 * sq / config.local_radius**2)
        columns.append((weights @ log_variance / jnp.sum(weights, axis=-1))[:, None])
    return jnp.concatenate(columns, axis=-1).astype(jnp.float32)


def init(key: PRNGKeyArray, config: AcquisitionConfig):
    """Fresh network parameters."""
    return AcquisitionMLP(config.hidden).init(key, jnp.zeros((1, config.n_features), jnp.float32))


def predict(params, config: AcquisitionConfig, ctx: PolicyContext) -> Float[Array, "N"]:
    """Predicted percent change of the error after touching each candidate (lower = better)."""
    return AcquisitionMLP(config.hidden).apply(params, features(ctx, config))


@flax.struct.dataclass
class EpsilonGreedy:
    """The collection policy: with probability epsilon a random untouched vertex, else the network's choice."""

    params: Any
    epsilon: Float[Array, ""]
    config: AcquisitionConfig = flax.struct.field(pytree_node=False)
    needs_truth = False

    def scores(self, ctx: PolicyContext, key: PRNGKeyArray) -> Float[Array, "N"]:
        k_explore, k_random = jax.random.split(key)
        explore = jax.random.uniform(k_explore) < self.epsilon
        random_scores = jax.random.uniform(k_random, (ctx.n_vertices,))
        return jnp.where(explore, random_scores, -predict(self.params, self.config, ctx))


@flax.struct.dataclass
class Transitions:
    """Training states from collection rollouts, flattened over (configuration, step)."""

    features: Float[Array, "S N F"]
    targets: Float[Array, "S N"]
    """Oracle percent change of the error after touching each candidate."""
    valid: Bool[Array, "S N"]
    """Untouched candidates (the only ones a policy may choose)."""


def collect(
    params,
    epsilon,
    vertices: Float[Array, "C N 3"],
    key: PRNGKeyArray,
    *,
    belief_fn: BeliefFn,
    spec: ObjectSpec,
    config: AcquisitionConfig,
    budget: int,
    oracle_batch_size: int | None = None,
    rollout_batch_size: int | None = None,
    oracle_candidates: int | None = None,
    oracle_variant: str = oracle.DEFAULT_VARIANT,
    oracle_draws: int = oracle.DEFAULT_DRAWS,
    sigma: float | None = None,
    extras=None,
    belief_for: Callable | None = None,
) -> tuple[Transitions, Float[Array, "C budget"]]:
    """Eps-greedy rollouts on `vertices`, recording features and oracle targets at every policy step.

    With `oracle_candidates` the oracle scores only that many untouched candidates per
    state, drawn at random (from a key of its own, so the rollout itself is unchanged);
    the others get target 0 and `valid` False, so the loss ignores them. The oracle is
    `oracle_variant` (default 'expected': the mean over `oracle_draws` noise draws, from a
    key of the state's own, never the rollout's noise key); `sigma` is the touch noise.

    With `belief_for`, every rollout gets a belief of its own: `belief_for(extra, key) ->
    (belief_fn, weights)` for its row of `extras` (a pytree with leading axis C, e.g. a depth
    frame's clean ranges and the occluded-vertex mask) and its rollout key; the oracle then
    minimises the error weighted by `weights` (None: all vertices). `belief_fn` is unused.

    Returns the transitions (C * (budget - initial) states) and each rollout's errors.
    Jit this (with the keyword arguments bound) at the top level.
    """
    policy = EpsilonGreedy(params=params, epsilon=jnp.asarray(epsilon, jnp.float32), config=config)
    n = spec.n_vertices
    subsample = oracle_candidates is not None and oracle_candidates < n - spec.initial_touches

    oracle.check_variant(oracle_variant, oracle_draws)
    sigma = SIGMA if sigma is None else sigma

    def record(ctx: PolicyContext, key: PRNGKeyArray, weights=None):
        untouched = ~ctx.touched()
        current = mean_vertex_error(ctx.belief.mean, ctx.truth.vertices, weights)
        state_key = jax.random.fold_in(key, ctx.touches.count)     # a fresh key per state

        def errors_of(candidates, batch):
            return oracle.oracle_errors(oracle_variant, ctx.belief_fn, ctx.touches, ctx.truth.vertices,
                                        key=state_key, n_draws=oracle_draws, sigma=ctx.truth.sigma,
                                        noise=ctx.truth.noise, batch_size=batch, candidates=candidates,
                                        weights=weights)

        if subsample:
            # A uniform draw of untouched candidates: the top-k of random keys, touched ones last.
            draw = jnp.where(untouched, jax.random.uniform(state_key, (n,)), -1.0)
            picked = jax.lax.top_k(draw, oracle_candidates)[1].astype(jnp.int32)
            errors = errors_of(picked, oracle_batch_size)
            change = jnp.zeros((n,), jnp.float32).at[picked].set(100.0 * (errors - current) / jnp.maximum(current, 1e-9))
            valid = jnp.zeros((n,), bool).at[picked].set(True) & untouched
        else:
            errors = errors_of(None, oracle_batch_size)
            change = 100.0 * (errors - current) / jnp.maximum(current, 1e-9)
            valid = untouched
        return features(ctx, config), change, valid

    def one(args):
        v, k, extra = args
        k_record = jax.random.fold_in(k, 0x5EED)
        bf, weights = (belief_fn, None) if belief_for is None else belief_for(extra, k)
        result = rollout(policy, bf, spec, v, k, budget, record=lambda ctx: record(ctx, k_record, weights), sigma=sigma)
        return result.records, result.errors

    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(vertices.shape[0]))
    extras = jnp.zeros((vertices.shape[0],), jnp.float32) if extras is None else extras
    if rollout_batch_size is None or rollout_batch_size >= vertices.shape[0]:
        (feats, targets, valid), errors = jax.vmap(one)((vertices, keys, extras))
    else:
        (feats, targets, valid), errors = jax.lax.map(one, (vertices, keys, extras), batch_size=rollout_batch_size)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])
    return Transitions(features=flat(feats), targets=flat(targets), valid=flat(valid)), errors


def loss_fn(params, config: AcquisitionConfig, batch: Transitions, rank_weight: float, temperature: float):
    """MSE over valid candidates, plus `rank_weight` times a listwise ranking cross-entropy."""
    pred = AcquisitionMLP(config.hidden).apply(params, batch.features)
    w = batch.valid.astype(jnp.float32)
    mse = jnp.sum(w * (pred - batch.targets) ** 2) / jnp.maximum(jnp.sum(w), 1.0)
    target_logits = jnp.where(batch.valid, -batch.targets / temperature, -jnp.inf)
    pred_logits = jnp.where(batch.valid, -pred / temperature, -jnp.inf)
    p = jax.nn.softmax(target_logits, axis=-1)
    log_q = jax.nn.log_softmax(pred_logits, axis=-1)
    rank = -jnp.mean(jnp.sum(jnp.where(batch.valid, p * log_q, 0.0), axis=-1))
    return mse + rank_weight * rank, (mse, rank)


def fit(params, opt_state, buffer: Transitions, n_filled, key, *, config: AcquisitionConfig, train_config: AcquisitionTrainConfig, optimizer):
    """`train_config.steps_per_round` Adam steps on minibatches of the first `n_filled` buffer states (one lax.scan)."""

    def step(carry, i):
        params, opt_state = carry
        index = jax.random.randint(jax.random.fold_in(key, i), (train_config.batch_states,), 0, n_filled)
        batch = jax.tree.map(lambda x: x[index], buffer)
        (loss, (mse, rank)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, config, batch, train_config.rank_weight, train_config.rank_temperature
        )
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), jnp.stack([loss, mse, rank])

    (params, opt_state), stats = jax.lax.scan(step, (params, opt_state), jnp.arange(train_config.steps_per_round))
    return params, opt_state, stats


def round_configurations(round_key: PRNGKeyArray, vertices, spec: ObjectSpec, train_config: AcquisitionTrainConfig):
    """A round's picked configurations, each relabelled by a random grid symmetry if
    `train_config.augment_symmetry` (from fold_in(round_key, _SYMMETRY_STREAM), a key no other
    draw of the round uses); unchanged otherwise."""
    if not train_config.augment_symmetry:
        return vertices
    return _relabel_batch(jax.random.fold_in(round_key, _SYMMETRY_STREAM), vertices, tuple(spec.grid_shape))


_relabel_batch = jax.jit(symmetry.random_relabel_batch, static_argnums=(2,))


def train(
    spec: ObjectSpec,
    belief: Callable[[Any, Touches], Belief],
    belief_params,
    train_vertices: Float[Array, "n N 3"] | np.ndarray,
    config: AcquisitionConfig,
    train_config: AcquisitionTrainConfig,
    key: PRNGKeyArray,
    log: Callable[[str], None] | None = print,
    on_round: Callable[[int, Any, dict], None] | None = None,
    extras=None,
    belief_for: Callable | None = None,
    state: str | os.PathLike | None = None,
):
    """Train the acquisition by regression onto oracle targets from rounds of eps-greedy rollouts.

    Round r rolls out `configs_per_round` training configurations (drawn without
    replacement within the round) with epsilon 1 in round 0 (random touches) and
    `train_config.epsilon` afterwards, adds every visited state to the buffer, and runs
    `steps_per_round` Adam steps on the whole buffer. With `train_config.augment_symmetry`
    each round's configurations are first relabelled by random grid symmetries (from a key
    of their own: the picks and rollouts draw the same keys either way). Two jitted
    top-level operations: collection and fitting, each compiled once.

    Args:
      spec: the object.
      belief: pure `(belief_params, touches) -> Belief`, e.g. `estimator.ensemble.belief`.
        The estimator's parameters travel as a jit argument rather than as constants
        baked into the compiled program (megabytes on cloth).
      belief_params: its parameters, e.g. `estimator.params`.
      train_vertices: training configurations (n, N, 3), never the test split.
      config: the network and its features.
      train_config: the schedule.
      key: PRNG key.
      log: called with one line of progress per round (None: silent).
      on_round: called as `on_round(rounds_done, params, history)` after each round's fit,
        e.g. to snapshot the policy so far (time-limited jobs keep the completed rounds).
      extras, belief_for: a belief (and error weights) per configuration, as in `collect`;
        `belief_for(belief_params, extra, key)` here, so the parameters stay a jit argument.
      state: a checkpoint directory that holds the whole training state after each round
        (network, Adam state, the buffer so far, history), written atomically. If it exists,
        training resumes after its last round, and ends as an uncut run with the same
        arguments would (the round keys are fixed by `key`); a state written by other
        arguments is refused. For jobs longer than one time-limited call.

    Returns:
      (params, history): history is a dict of per-step losses (`loss`, `mse`, `rank`,
      lists over all rounds) and per-round `collection_final_error` and `seconds`.
    """
    budget = train_config.budget or spec.max_budget
    if budget <= spec.initial_touches:
        raise JaxtouchError(f"collection budget {budget} must exceed the {spec.initial_touches} initial touches")
    train_vertices = jnp.asarray(train_vertices, jnp.float32)
    n_train = train_vertices.shape[0]
    if n_train == 0:
        raise JaxtouchError("no training configurations to train the acquisition on")
    k_init, k_rounds = jax.random.split(key)
    params = init(k_init, config)
    optimizer = optax.adam(train_config.learning_rate)
    opt_state = optimizer.init(params)
    per_round = min(train_config.configs_per_round, n_train)
    steps = budget - spec.initial_touches
    capacity = train_config.rounds * per_round * steps
    n = spec.n_vertices
    buffer = Transitions(
        features=jnp.zeros((capacity, n, config.n_features), jnp.float32),
        targets=jnp.zeros((capacity, n), jnp.float32),
        valid=jnp.zeros((capacity, n), bool),
    )
    collect_jit = jax.jit(
        lambda bp, p, eps, v, k, ex: collect(
            p, eps, v, k, belief_fn=functools.partial(belief, bp), spec=spec, config=config, budget=budget,
            extras=ex, belief_for=None if belief_for is None else functools.partial(belief_for, bp),
            oracle_batch_size=train_config.oracle_batch_size, rollout_batch_size=train_config.rollout_batch_size,
            oracle_candidates=train_config.oracle_candidates, oracle_variant=train_config.oracle_variant,
            oracle_draws=train_config.oracle_draws,
        )
    )
    fit_jit = jax.jit(
        lambda p, o, b, m, k: fit(p, o, b, m, k, config=config, train_config=train_config, optimizer=optimizer),
        donate_argnums=(1,),
    )
    insert = jax.jit(
        lambda buf, new, start: jax.tree.map(lambda b, x: jax.lax.dynamic_update_slice_in_dim(b, x, start, 0), buf, new),
        donate_argnums=(0,),
    )
    history: dict[str, list] = {"loss": [], "mse": [], "rank": [], "collection_final_error": [], "seconds": []}
    filled = start = 0
    identity = None if state is None else _state_identity(spec, config, train_config, train_vertices, key, extras)
    if state is not None and Path(state).exists():
        start, filled, params, opt_state, buffer, history = _load_state(state, identity, params, opt_state, buffer)
        if log is not None:
            log(f"resumed after round {start}/{train_config.rounds} from {state} ({filled} states)")
    for r in range(start, train_config.rounds):
        interrupts.check()
        t0 = time.perf_counter()
        k_round = jax.random.fold_in(k_rounds, r)
        k_pick, k_collect, k_fit = jax.random.split(k_round, 3)
        pick = jax.random.permutation(k_pick, n_train)[:per_round]
        epsilon = 1.0 if r == 0 else train_config.epsilon
        picked_extras = None if extras is None else jax.tree.map(lambda x: jnp.asarray(x)[pick], extras)
        # Per-configuration extras (the vision experiment's) are tied to the vertex labelling: no relabelling then.
        round_vertices = (train_vertices[pick] if extras is not None
                          else round_configurations(k_round, train_vertices[pick], spec, train_config))
        transitions, errors = collect_jit(belief_params, params, epsilon, round_vertices, k_collect, picked_extras)
        buffer = insert(buffer, transitions, filled)
        filled += transitions.targets.shape[0]
        params, opt_state, stats = fit_jit(params, opt_state, buffer, filled, k_fit)
        stats = np.asarray(stats)
        history["loss"] += stats[:, 0].tolist()
        history["mse"] += stats[:, 1].tolist()
        history["rank"] += stats[:, 2].tolist()
        history["collection_final_error"].append(float(jnp.mean(errors[:, -1])))
        history["seconds"].append(time.perf_counter() - t0)
        if log is not None:
            log(
                f"round {r + 1}/{train_config.rounds}: eps {epsilon:.2f}, {filled} states, "
                f"collection final error {history['collection_final_error'][-1]:.4f}, "
                f"loss {stats[:10, 0].mean():.3f} -> {stats[-10:, 0].mean():.3f}, "
                f"{history['seconds'][-1]:.1f}s"
            )
        if state is not None:
            _save_state(state, identity, r + 1, filled, params, opt_state, buffer, history)
        if on_round is not None:
            on_round(r + 1, params, history)
    return params, history


_BUFFER_FIELDS = ("features", "targets", "valid")


def _state_identity(spec, config, train_config, train_vertices, key, extras) -> dict:
    """What a saved training state must have been made with to be resumed."""
    import hashlib

    h = hashlib.sha256()
    for leaf in [train_vertices, *jax.tree.leaves(extras)]:
        h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return {"object": spec.name, "config": dataclasses.asdict(config),
            "train_config": dataclasses.asdict(train_config),
            "key": np.asarray(jax.random.key_data(key)).tolist(), "data_sha256": h.hexdigest()}


def _save_state(path, identity, rounds_done, filled, params, opt_state, buffer, history) -> None:
    """The whole training state after a round, as one checkpoint directory (written atomically)."""
    collected = {name: getattr(buffer, name)[:filled] for name in _BUFFER_FIELDS}
    checkpoint.save(path, jax.device_get(params),
                    {"kind": "acquisition_training_state", **identity, "rounds_done": rounds_done,
                     "filled": filled, "history": history},
                    items={"opt_state": jax.device_get(opt_state), "buffer": jax.device_get(collected)})


def _load_state(path, identity, params, opt_state, buffer):
    """(rounds done, states filled, params, opt_state, buffer, history) from `_save_state`'s
    directory, into the structures of a fresh start."""
    try:
        saved = checkpoint.read_config(path)
        if saved.get("kind") != "acquisition_training_state":
            raise CheckpointError(f"its config.json is of kind {saved.get('kind')!r}")
        differs = checkpoint.first_difference(saved, identity)
        if differs is None:
            filled = int(saved["filled"])
            params = checkpoint.restore(path, params)
            opt_state = checkpoint.restore(path, opt_state, item="opt_state")
            shapes = {name: jax.ShapeDtypeStruct((filled,) + getattr(buffer, name).shape[1:], getattr(buffer, name).dtype)
                      for name in _BUFFER_FIELDS}
            collected = checkpoint.restore(path, shapes, item="buffer")
    except (CheckpointError, KeyError, TypeError, ValueError) as e:
        why = str(e).removeprefix(f"{path}: ")
        raise CheckpointError(f"{path}: not a readable acquisition training state ({why})") from None
    if differs is not None:
        raise ConfigError(f"{path}: a training state of other arguments (its {differs} differs); "
                          "delete it or name another --state")
    buffer = Transitions(**{name: getattr(buffer, name).at[:filled].set(collected[name]) for name in _BUFFER_FIELDS})
    return int(saved["rounds_done"]), filled, params, opt_state, buffer, saved["history"]


def save(path: str | os.PathLike, params, config: AcquisitionConfig, meta: dict | None = None, *,
         spec: ObjectSpec | None = None) -> Path:
    """Write a self-describing checkpoint atomically: `config.json` beside orbax `params/`.

    `meta` (JSON-serialisable: object, estimator, train config, history) is stored in
    config.json beside the network config, so `load(path)` needs nothing else. The object it
    serves (`spec`, else `meta["object"]`) and that object's grid are recorded, so `load` can
    refuse it for another object.
    """
    info = {**(meta or {}), "kind": "acquisition", "config": dataclasses.asdict(config),
            "feature_names": list(config.feature_names)}
    if spec is not None:
        info["object"] = spec.name
    if info.get("object") in OBJECTS:
        info["grid_shape"] = list(OBJECTS[info["object"]].grid_shape)
    return checkpoint.save(path, jax.device_get(params), info)


def served_object(meta: dict) -> str | None:
    """The object a checkpoint's config.json says it serves: its `object` field, else the object
    named by the estimator or dataset it was trained with (checkpoints written before `object`
    was recorded); None when nothing tells."""
    if meta.get("object") is not None:
        return str(meta["object"])
    for field in ("estimator", "dataset"):
        value = meta.get(field)
        if isinstance(value, str):
            parts = [Path(part).stem for part in Path(value).parts]
            named = [o for o in OBJECTS if o in parts]
            if len(named) == 1:
                return named[0]
    return None


def load(path: str | os.PathLike, *, spec: ObjectSpec | None = None):
    """Restore `(params, config, meta)` from a checkpoint written by `save`; CheckpointError on bad input.

    With `spec`, the checkpoint must serve that object (and its grid): a policy trained on the
    rope is refused for the cloth.
    """
    meta = checkpoint.read_config(path)
    if meta.get("kind") != "acquisition":
        raise CheckpointError(f"{path} is not an acquisition checkpoint (kind {meta.get('kind')!r})")
    if spec is not None:
        served = served_object(meta)
        if served is not None and served != spec.name:
            raise CheckpointError(f"{path}: an acquisition policy for {served!r}, not for {spec.name!r}")
        grid = meta.get("grid_shape")
        if grid is not None and tuple(grid) != tuple(spec.grid_shape):
            raise CheckpointError(f"{path}: an acquisition policy for grid {tuple(grid)}, not {spec.name}'s {spec.grid_shape}")
    try:
        raw = dict(meta["config"])
        raw["hidden"] = tuple(raw["hidden"])
        config = AcquisitionConfig(**raw)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: malformed acquisition config ({e})") from None
    abstract = jax.eval_shape(lambda: init(jax.random.key(0), config))
    return jax.device_put(checkpoint.restore(path, abstract)), config, meta    # on the device once


def default_path(object_name: str) -> Path:
    """The shipped checkpoint of an object: `checkpoints/<object>/acquisition/` among the assets."""
    return assets.checkpoint_dir(object_name, "acquisition")


def train_preset(name: str) -> AcquisitionTrainConfig:
    try:
        return TRAIN_PRESETS[name]
    except KeyError:
        raise UnknownNameError(f"unknown acquisition preset {name!r}; known: {', '.join(TRAIN_PRESETS)}") from None
