"""The touch-to-mesh estimator: a permutation-invariant set network over touches.

One class for every object. A touch becomes a token [noisy xyz, normalised grid
coordinates of the touched vertex]; a token MLP lifts it to `width`; one pre-LN
multi-head self-attention block lets the touches contextualise each other; a fixed bank of
queries, one per output vertex and built from that vertex's normalised grid coordinates,
cross-attends to the tokens; a decoder MLP maps each attended query to a 3D position.
Only the query grid (rope (40, 1), cloth (20, 20), soft body (6, 6, 6)) differs between
objects, so the grid dimension d is the only shape that changes.

The 'deepsets' architecture is the paper's ablation: the same token MLP and decoder, but
the tokens are mean-pooled into one vector that every vertex query reads, so locality is
lost.

Design choices (why):
- Translation equivariance: touch positions are centred on their masked mean and divided
  by `position_scale`; the centre is added back at the output. Objects land anywhere on
  the table, and without this the network spends capacity on the absolute offset.
- A learned "null" token is always present in the attention. It keeps softmax well
  defined when there are no touches (K = 0 returns the learned mean shape) and gives
  queries somewhere to attend when no touch is relevant to them.
- Padded slots (mask False) are removed from every attention and from the pooling, so
  they influence nothing: any K from 0 to the capacity runs in one compiled shape.
- Grid coordinates go through fixed sinusoidal features before the MLPs so the decoder
  can represent folds sharper than a smooth MLP of raw coordinates would.

Example:
    >>> from jaxtouch.core.objects import get_object
    >>> spec = get_object("cloth")
    >>> config = ModelConfig(grid_shape=spec.grid_shape)
    >>> model = build_model(config)
    >>> touches = Touches.empty(8)
    >>> params = jax.jit(model.init)(jax.random.key(0), touches, grid_coords(spec.grid_shape))
    >>> jax.jit(model.apply)(params, touches, grid_coords(spec.grid_shape)).shape
    (400, 3)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from jaxtouch.core import objects
from jaxtouch.core.errors import CheckpointError, UnknownNameError
from jaxtouch.core.types import GridCoords, Touches

ARCHS = ("xattn", "deepsets")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Architecture of one ensemble member. JSON round-trippable via to_dict/from_dict."""

    grid_shape: tuple[int, ...]
    """Vertex grid of the object: (H, 1) rope, (H, W) cloth, (D, H, W) soft body."""
    arch: str = "xattn"
    """'xattn' (per-vertex cross-attention, the method) or 'deepsets' (global pool, the ablation)."""
    width: int = 128
    """Token and query feature width d (the paper's 128)."""
    heads: int = 4
    """Attention heads in the self- and cross-attention layers (width must divide by it)."""
    token_depth: int = 2
    """Dense layers in the token MLP (and in the query MLP)."""
    decoder_depth: int = 2
    """Hidden dense layers of the decoder MLP before the final 3D output layer."""
    ffn_multiplier: int = 2
    """Hidden width of the feed-forward sublayer after each attention, as a multiple of width."""
    grid_frequencies: int = 4
    """Sinusoidal frequencies per grid axis (pi * 2^j, j < F) appended to the raw coordinates."""
    position_scale: float = 0.1
    """Length (positions' unit, metres) that centred positions are divided by; about the
    spread of a configuration around its centre, so network activations are O(1)."""

    def __post_init__(self):
        if self.arch not in ARCHS:
            raise UnknownNameError(f"unknown architecture {self.arch!r}; known: {', '.join(ARCHS)}")
        if self.width % self.heads:
            raise ValueError(f"width {self.width} is not divisible by heads {self.heads}")
        object.__setattr__(self, "grid_shape", tuple(int(s) for s in self.grid_shape))

    @property
    def grid_dim(self) -> int:
        return sum(1 for s in self.grid_shape if s > 1)

    @property
    def n_vertices(self) -> int:
        return int(np.prod(self.grid_shape))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["grid_shape"] = list(self.grid_shape)
        return d

    @classmethod
    def for_object(cls, object_name: str, **kwargs) -> "ModelConfig":
        """The config of a member for an object: its grid comes from the object registry, the
        one source of a grid shape (`jaxtouch.core.objects`)."""
        return cls(grid_shape=objects.get_object(object_name).grid_shape, **kwargs)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ModelConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise CheckpointError(f"model config has unknown fields {unknown} (written by a newer jaxtouch?)")
        return cls(**d)


def grid_coords(grid_shape: tuple[int, ...]) -> GridCoords:
    """`jaxtouch.core.objects.grid_coords` as a JAX array: the query bank of a grid."""
    return jnp.asarray(objects.grid_coords(grid_shape))


def _grid_features(coords: Float[Array, "... d"], frequencies: int) -> Float[Array, "... f"]:
    """[coords, sin(pi 2^j coords), cos(pi 2^j coords)] for j < frequencies."""
    scales = jnp.pi * 2.0 ** jnp.arange(frequencies, dtype=jnp.float32)
    angles = coords[..., :, None] * scales                       # (..., d, F)
    angles = angles.reshape(*coords.shape[:-1], -1)
    return jnp.concatenate([coords, jnp.sin(angles), jnp.cos(angles)], axis=-1)


LN_EPS = 1e-6
"""flax.linen.LayerNorm's default epsilon."""


def layer_norm(x, scale, bias):
    """flax.linen.LayerNorm over the last axis in plain jax.numpy (the same mean and variance
    formula), with its scale and bias given: what the fused tails use inside their kernels."""
    mean = jnp.mean(x, axis=-1, keepdims=True)
    var = jnp.maximum(jnp.mean(x * x, axis=-1, keepdims=True) - mean * mean, 0.0)
    return (x - mean) * jax.lax.rsqrt(var + LN_EPS) * scale + bias


class MLP(nn.Module):
    """GELU MLP: `depth` dense layers of `width`, then an optional linear output layer."""

    width: int
    depth: int
    out: int | None = None

    @nn.compact
    def __call__(self, x):
        for _ in range(self.depth):
            x = nn.gelu(nn.Dense(self.width)(x))
        if self.out is not None:
            x = nn.Dense(self.out)(x)
        return x


class AttentionBlock(nn.Module):
    """Pre-LN attention + feed-forward, both residual: x <- x + Attn(LN x, LN ctx); x <- x + FFN(LN x)."""

    width: int
    heads: int
    ffn_multiplier: int

    @nn.compact
    def __call__(self, x, context, mask):
        """x: (Q, width) queries; context: (T, width); mask: (T,) bool, True where context is real."""
        attn = nn.MultiHeadDotProductAttention(num_heads=self.heads, qkv_features=self.width, out_features=self.width)
        # mask (heads, Q, T) via broadcasting of (1, 1, T).
        x = x + attn(nn.LayerNorm()(x), nn.LayerNorm()(context), mask=mask[None, None, :])
        h = nn.gelu(nn.Dense(self.width * self.ffn_multiplier)(nn.LayerNorm()(x)))
        return x + nn.Dense(self.width)(h)



def attend(module: nn.Module, cfg, queries, tokens, mask):
    """Self-attention over [null token, tokens], then every query cross-attends to the result.

    Call it inside `module`'s compact `__call__`: it makes the parameters there, as
    `null_token`, `self_attention` and `cross_attention` (the null token lets a query attend
    to nothing when there are no touches). Shared by the touch and the vision+touch models.
    """
    null = module.param("null_token", nn.initializers.normal(0.02), (1, cfg.width))
    context = jnp.concatenate([null, tokens], axis=0)
    context_mask = jnp.concatenate([jnp.ones((1,), bool), mask])
    context = AttentionBlock(cfg.width, cfg.heads, cfg.ffn_multiplier, name="self_attention")(
        context, context, context_mask)
    return AttentionBlock(cfg.width, cfg.heads, cfg.ffn_multiplier, name="cross_attention")(
        queries, context, context_mask)

def touch_token_inputs(cfg: ModelConfig, touches: Touches, query_grid: GridCoords):
    """The token MLP's inputs (capacity, 3 + grid features) and the touches' centre (3,).

    Positions are centred on the masked mean of the real touches (zero when there are none:
    the output is then the learned mean shape around the origin) and divided by
    `position_scale`; padded slots get zeros.
    """
    mask = touches.mask
    weights = mask.astype(jnp.float32)
    centre = jnp.sum(touches.positions * weights[:, None], axis=0) / jnp.maximum(jnp.sum(weights), 1.0)
    relative = (touches.positions - centre) / cfg.position_scale
    relative = jnp.where(mask[:, None], relative, 0.0)
    token_grid = query_grid[touches.vertex_ids]
    return jnp.concatenate([relative, _grid_features(token_grid, cfg.grid_frequencies)], axis=-1), centre


class TouchEstimator(nn.Module):
    """Touches + query grid -> (N, 3) vertex positions, for ONE configuration (vmap to batch)."""

    config: ModelConfig

    @nn.compact
    def __call__(self, touches: Touches, query_grid: GridCoords) -> Float[Array, "N 3"]:
        cfg = self.config
        mask = touches.mask
        weights = mask.astype(jnp.float32)
        count = jnp.sum(weights)
        token_inputs, centre = touch_token_inputs(cfg, touches, query_grid)
        tokens = MLP(cfg.width, cfg.token_depth, name="token_mlp")(token_inputs)
        queries = MLP(cfg.width, cfg.token_depth, name="query_mlp")(_grid_features(query_grid, cfg.grid_frequencies))

        if cfg.arch == "xattn":
            features = nn.LayerNorm()(attend(self, cfg, queries, tokens, mask))
        else:
            pooled = jnp.sum(tokens * weights[:, None], axis=0) / jnp.maximum(count, 1.0)
            # The touch count tells the decoder how much the pooled summary can be trusted.
            pooled = jnp.concatenate([pooled, jnp.log1p(count)[None]])
            pooled = nn.Dense(cfg.width, name="pool_proj")(pooled)
            features = nn.LayerNorm()(queries + pooled[None, :])

        offsets = MLP(cfg.width, cfg.decoder_depth, out=3, name="decoder")(features)
        return centre + cfg.position_scale * offsets


def build_model(config: ModelConfig) -> TouchEstimator:
    """The Flax module for `config`; `apply(params, touches, query_grid) -> (N, 3)`.

    Args:
      config: architecture; `config.arch` picks cross-attention or the global pool.

    Returns:
      A linen module. `init(key, touches, query_grid)` gives the parameter dict; any
      touch capacity works with the same parameters.
    """
    return TouchEstimator(config)
