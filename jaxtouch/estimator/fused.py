"""Many reconstructions at once: the estimator split at the per-vertex tail, the tail fused.

The EER oracle reconstructs every candidate x draw (cloth: 400 x 4 touch sets) with every
member. Almost all of that work is per output vertex and per touch set: each vertex's query
cross-attends to the touch set's tokens, then a feed-forward layer and the decoder MLP turn
it into a position. XLA runs those layers one kernel each, so every 400 x 256 intermediate
of every reconstruction goes through GPU memory; the step is then bound by that traffic, far
above its arithmetic. Here the model is split in three:

| part | depends on | cost |
|---|---|---|
| `query_state`: the query MLP, LayerNorm and query projection | the member only | once per member |
| `context`: token MLP, self-attention, keys and values | the touch set | T tokens (T << N vertices) |
| the tail: cross-attention over T, feed-forward, LayerNorm, decoder | both | N vertices per touch set |

and the tail is one Pallas kernel (`tail_pallas`, Triton on a GPU) that keeps a tile of
vertex rows on chip through every layer: it reads the tile's queries, the touch set's T keys,
its values already multiplied by the output projection (`fold_values`, once per set) and the
member's weights, runs the feed-forward layer and the decoder's first two layers in slices of
their hidden width, and writes only the 3D output. `tail_pallas_rows` is the same tail as two
kernels (the attention written to memory, then the row-wise layers over every row of every set),
`tail_hopper` the two kernels with the second written for Hopper's tensor cores
(`jaxtouch.estimator.hopper`), `tail_reference` the same arithmetic in plain jax.numpy, the
reference of the tests, and `tail_gemm` the same again as a few large products over every touch
set (plain XLA, no kernel). On the GPUs measured the Triton kernels were at best 1.12x faster
than the plain XLA program and mostly slower; the Hopper tail made the oracle step 1.7x faster
than XLA's on an H200 and 2.1x on an H100 (docs/active.md). `default_tail` picks between them.
`predict_batch` is `jax.vmap(Ensemble.predict)` over a batch of touch sets by any of these paths
(tested equal to it).

Only the cross-attention architecture ('xattn') has this tail; the kernel needs the width
and the head width to be powers of two of at least 16 (the shipped models: 128 and 32).

Example:
    >>> from jaxtouch.estimator.ensemble import Ensemble
    >>> from jaxtouch.estimator.model import ModelConfig
    >>> ens = Ensemble(ModelConfig(grid_shape=(6, 1), width=32, heads=2))
    >>> params = ens.init(jax.random.key(0), members=2)
    >>> batch = jax.tree.map(lambda x: jnp.stack([x, x]), Touches.empty(4))
    >>> predict_batch(ens, params, batch, impl="reference").shape     # (M, B, N, 3)
    (2, 2, 6, 3)
"""

from __future__ import annotations

import functools
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.types import Touches
from jaxtouch.estimator.model import (MLP, AttentionBlock, ModelConfig, _grid_features, layer_norm,
                                      touch_token_inputs)

IMPLS = ("pallas", "pallas_rows", "hopper", "reference", "gemm")
DEFAULT_BLOCK_ROWS = 128
"""Vertex rows per kernel program (a power of two >= 16; the vertices are padded to a multiple)."""
DEFAULT_NUM_WARPS = 8
"""Triton warps per kernel program."""
DEFAULT_CHUNK = 32
"""Hidden columns per slice of the feed-forward layer and the decoder's first layer.
(128 rows x 8 warps x 32 was the fastest of 13 tilings on an H200,
`benchmarks/results/oracle_gpu_h200_kernel.json`.)"""
DEFAULT_NUM_STAGES = 1
"""1: the slices unrolled; more: a loop software-pipelined with that many stages."""
_NEG = -1e30          # additive attention bias of a padded or empty token slot


def check_supported(cfg: ModelConfig) -> None:
    """Raise JaxtouchError unless `cfg` has the fused tail (xattn, power-of-two widths >= 16)."""
    if cfg.arch != "xattn":
        raise JaxtouchError(f"the fused reconstruction needs the 'xattn' architecture, not {cfg.arch!r}")
    head = cfg.width // cfg.heads
    if cfg.width < 16 or head < 16 or cfg.width & (cfg.width - 1) or head & (head - 1):
        raise JaxtouchError(f"the fused reconstruction needs the width ({cfg.width}) and the head width "
                            f"({head}) to be powers of two of at least 16")


def _dense_heads(p, x):
    """flax DenseGeneral to (heads, head width), flattened to heads * head width."""
    w = p["kernel"].reshape(p["kernel"].shape[0], -1)
    return x @ w + p["bias"].reshape(-1)


def query_state(cfg: ModelConfig, p, query_grid) -> tuple[Float[Array, "N W"], Float[Array, "N W"]]:
    """One member's touch-independent query features x0 and its scaled cross-attention queries."""
    x0 = MLP(cfg.width, cfg.token_depth).apply({"params": p["query_mlp"]},
                                               _grid_features(query_grid, cfg.grid_frequencies))
    ca = p["cross_attention"]
    ln = nn.LayerNorm().apply({"params": ca["LayerNorm_0"]}, x0)
    q = _dense_heads(ca["MultiHeadDotProductAttention_0"]["query"], ln)
    return x0, q / math.sqrt(cfg.width // cfg.heads)


def context(cfg: ModelConfig, p, inputs, valid) -> tuple[Float[Array, "T W"], Float[Array, "T W"]]:
    """One member's cross-attention keys and values over [null, tokens] (T = capacity + 1):
    everything of a reconstruction that is not per vertex. `inputs` are the token MLP's
    (`touch_token_inputs`), `valid` (T,) marks the null token and the real touches."""
    tokens = MLP(cfg.width, cfg.token_depth).apply({"params": p["token_mlp"]}, inputs)
    ctx = jnp.concatenate([p["null_token"], tokens], axis=0)
    ctx = AttentionBlock(cfg.width, cfg.heads, cfg.ffn_multiplier).apply(
        {"params": p["self_attention"]}, ctx, ctx, valid)
    ca = p["cross_attention"]
    ln = nn.LayerNorm().apply({"params": ca["LayerNorm_1"]}, ctx)
    attn = ca["MultiHeadDotProductAttention_0"]
    return _dense_heads(attn["key"], ln), _dense_heads(attn["value"], ln)


def tail_weights(cfg: ModelConfig, p) -> dict:
    """One member's tail parameters, flattened to 2D matrices and 1D vectors; the decoder's
    3-wide output layer is zero-padded to 16 columns (a kernel's smallest matrix product)."""
    ca = p["cross_attention"]
    out = ca["MultiHeadDotProductAttention_0"]["out"]
    dec = p["decoder"]
    last = f"Dense_{cfg.decoder_depth}"
    w = {
        "wo": out["kernel"].reshape(cfg.width, cfg.width), "bo": out["bias"],
        "ln_s": ca["LayerNorm_2"]["scale"], "ln_b": ca["LayerNorm_2"]["bias"],
        "w1": ca["Dense_0"]["kernel"], "b1": ca["Dense_0"]["bias"],
        "w2": ca["Dense_1"]["kernel"], "b2": ca["Dense_1"]["bias"],
        "lnf_s": p["LayerNorm_0"]["scale"], "lnf_b": p["LayerNorm_0"]["bias"],
        "dw_out": jnp.pad(dec[last]["kernel"], ((0, 0), (0, 13))),
        "db_out": jnp.pad(dec[last]["bias"], (0, 13)),
    }
    for i in range(cfg.decoder_depth):
        w[f"dw{i}"], w[f"db{i}"] = dec[f"Dense_{i}"]["kernel"], dec[f"Dense_{i}"]["bias"]
    return w


def tail_reference(cfg: ModelConfig, w: dict, x0, q, k, v, valid) -> Float[Array, "N 16"]:
    """The tail for one member and one touch set in jax.numpy: (N, 16), the first 3 columns
    the decoder's output (before the centre and position scale), the rest zero."""
    n, width = x0.shape
    heads, hd = cfg.heads, width // cfg.heads
    s = jnp.einsum("nhd,thd->hnt", q.reshape(n, heads, hd), k.reshape(-1, heads, hd))
    s = jnp.where(valid[None, None, :], s, jnp.finfo(jnp.float32).min)
    o = jnp.einsum("hnt,thd->nhd", jax.nn.softmax(s, axis=-1), v.reshape(-1, heads, hd)).reshape(n, width)
    return _rows(cfg, w, x0 + o @ w["wo"] + w["bo"])


def _rows(cfg: ModelConfig, w: dict, x):
    """The tail after the attention, row by row: feed-forward, LayerNorm, decoder -> (..., 16)."""
    h = nn.gelu(layer_norm(x, w["ln_s"], w["ln_b"]) @ w["w1"] + w["b1"])
    x = x + h @ w["w2"] + w["b2"]
    f = layer_norm(x, w["lnf_s"], w["lnf_b"])
    for i in range(cfg.decoder_depth):
        f = nn.gelu(f @ w[f"dw{i}"] + w[f"db{i}"])
    return f @ w["dw_out"] + w["db_out"]


def tail_gemm(cfg: ModelConfig, w: dict, x0, q, k, v, valid) -> Float[Array, "B N 16"]:
    """The tail for one member and every touch set at once, as a few large matrix products.

    `tail_reference` vmapped over touch sets moves each set's (N, heads, head width) queries
    and outputs between layouts for its per-head products; here no per-set tensor is ever
    transposed: the keys go block-diagonal, (B, heads * T, W), so one product with the member's
    queries gives every head's scores of every set, (B, heads * T, N); the softmax runs over
    each head's T rows; one batched product with the folded values (`fold_values`) gives the
    projected attention output (B, N, W); the rest are row-wise layers over B * N rows.
    The same numbers as `tail_reference` for each set (the tests check it).

    Args:
      w: `tail_weights` of the member; x0, q: (N, W) (`query_state`); k, v: (B, T, W)
        (`context`); valid: (B, T) True for the null token and the real touches.
    """
    b, t, width = k.shape
    heads, hd = cfg.heads, width // cfg.heads
    eye = jnp.eye(heads, dtype=k.dtype)
    kbd = jnp.einsum("bthd,hg->bhtgd", k.reshape(b, t, heads, hd), eye).reshape(b, heads * t, width)
    s = jnp.einsum("bjw,nw->bjn", kbd, q).reshape(b, heads, t, -1)            # (B, H, T, N)
    s = jnp.where(valid[:, None, :, None], s, jnp.finfo(jnp.float32).min)
    a = jax.nn.softmax(s, axis=2).reshape(b, heads * t, -1)                  # (B, H T, N)
    return _rows(cfg, w, x0[None] + jnp.einsum("bjn,bjw->bnw", a, fold_values(cfg, w["wo"], v)) + w["bo"])


def _attend(cfg: ModelConfig, t: int, r: dict):
    """A tile of vertex rows of one member and one touch set through the cross-attention:
    x0 + b_o + sum_h softmax(q_h k_h^T + bias) V_h W_o,h (each head's weights multiply that
    head's folded values, `fold_values`), (rows, W)."""
    hd = cfg.width // cfg.heads
    bias = r["bias"][...]
    x = r["x0"][...] + r["bo"][...][None, :]
    for h in range(cfg.heads):
        cols = slice(h * hd, (h + 1) * hd)
        s = jax.lax.dot_general(r["q"][:, cols], r["k"][:, cols], (((1,), (1,)), ((), ())),
                                preferred_element_type=jnp.float32) + bias[None, :]
        e = jnp.exp(s - jnp.max(s, axis=1, keepdims=True))
        a = e / jnp.sum(e, axis=1, keepdims=True)
        x = x + jnp.dot(a, r["vw"][h * t:(h + 1) * t, :], preferred_element_type=jnp.float32)
    return x


def _row_layers(cfg: ModelConfig, r: dict, x, chunk: int, looped: bool, residual=None):
    """A tile of rows after the attention through the feed-forward layer, LayerNorm and the
    decoder: (rows, 16).

    The feed-forward layer and the first two decoder layers run in `chunk`-wide slices of
    their hidden width (h_j = act(y W1[:, j]); x += h_j W2[j, :]), so no intermediate wider
    than the model's width is ever held and each weight is read in pieces of `chunk` columns
    or rows. `looped`: the slices as a loop (which Triton's pipeliner can prefetch), else
    unrolled. `residual`: a function that reads x again for the feed-forward layer's residual
    (so x need not stay live through it), else x itself is added.
    """
    dot = functools.partial(jnp.dot, preferred_element_type=jnp.float32)

    def pair(y, first, first_bias, second):
        """sum_j act(y W[:, j] + b[j]) V[j, :] over `chunk`-wide slices j of W's columns."""
        def term(cols):
            return dot(nn.gelu(dot(y, r[first][:, cols]) + r[first_bias][cols][None, :]), r[second][cols, :])

        slices = r[first].shape[1] // chunk
        if looped:
            from jax.experimental import pallas as pl

            zero = jnp.zeros((y.shape[0], r[second].shape[1]), jnp.float32)
            return jax.lax.fori_loop(
                0, slices, lambda j, acc: acc + term(pl.ds(pl.multiple_of(j * chunk, chunk), chunk)), zero)
        return functools.reduce(jnp.add, [term(slice(j * chunk, (j + 1) * chunk)) for j in range(slices)])

    y = layer_norm(x, r["ln_s"][...][None, :], r["ln_b"][...][None, :])
    x = (x if residual is None else residual()) + pair(y, "w1", "b1", "w2") + r["b2"][...][None, :]
    f = layer_norm(x, r["lnf_s"][...][None, :], r["lnf_b"][...][None, :])
    depth = cfg.decoder_depth
    i = 0
    if depth >= 2:                        # decoder layers 0 and 1 as one sliced pair
        f = nn.gelu(pair(f, "dw0", "db0", "dw1") + r["db1"][...][None, :])
        i = 2
    for i in range(i, depth):
        f = nn.gelu(dot(f, r[f"dw{i}"][...]) + r[f"db{i}"][...][None, :])
    return dot(f, r["dw_out"][...]) + r["db_out"][...][None, :]


def _tail_kernel(cfg: ModelConfig, weight_names: list[str], chunk: int, t: int, looped: bool, *refs):
    """One program: a tile of vertex rows of one member and one touch set through the whole
    tail (`_attend`, then `_row_layers`)."""
    r = dict(zip(["x0", "q", "k", "vw", "bias"] + weight_names, refs[:-1]))
    refs[-1][...] = _row_layers(cfg, r, _attend(cfg, t, r), chunk, looped)


def _attention_kernel(cfg: ModelConfig, t: int, x0_ref, q_ref, k_ref, vw_ref, bias_ref, bo_ref, out_ref):
    """One program of the two-kernel tail's first kernel: a tile of one set's rows, attended."""
    out_ref[...] = _attend(cfg, t, {"x0": x0_ref, "q": q_ref, "k": k_ref, "vw": vw_ref, "bias": bias_ref,
                                    "bo": bo_ref})


def _rows_kernel(cfg: ModelConfig, weight_names: list[str], chunk: int, looped: bool, x_ref, *refs):
    """One program of the two-kernel tail's second kernel: a tile of rows of any sets, through
    the row-wise layers; x is read again for the residual instead of held."""
    r = dict(zip(weight_names, refs[:-1]))
    refs[-1][...] = _row_layers(cfg, r, x_ref[...], chunk, looped, residual=lambda: x_ref[...])


def fold_values(cfg: ModelConfig, wo, v) -> Float[Array, "... HT W"]:
    """Each head's values times its rows of the output projection, stacked over heads:
    (..., T, W) values and a (W, W) projection -> (..., heads * T, W), so that the attention
    output projected is sum_h softmax_h @ folded[h]. Computed once per touch set (T rows)."""
    heads, hd = cfg.heads, cfg.width // cfg.heads
    vh = v.reshape(v.shape[:-1] + (heads, hd))                      # (..., T, H, hd)
    folded = jnp.einsum("...thd,hdw->...htw", vh, wo.reshape(heads, hd, cfg.width))
    return folded.reshape(v.shape[:-2] + (heads * v.shape[-2], cfg.width))


def _check_rows(name: str, rows: int) -> None:
    """Raise JaxtouchError unless `rows` (rows per kernel program) is a power of two >= 16."""
    if rows < 16 or rows & (rows - 1):
        raise JaxtouchError(f"{name} must be a power of two >= 16, got {rows}")


def _check_tiling(cfg: ModelConfig, block_rows: int, chunk: int, num_stages: int) -> int:
    """Raise JaxtouchError for an illegal kernel tiling; the chunk clipped to the width."""
    _check_rows("block_rows", block_rows)
    width, hidden = cfg.width, cfg.ffn_multiplier * cfg.width
    chunk = min(chunk, width)
    if chunk < 16 or chunk & (chunk - 1) or hidden % chunk or width % chunk:
        raise JaxtouchError(f"chunk must be a power of two >= 16 dividing {width} and {hidden}, got {chunk}")
    if num_stages < 1:
        raise JaxtouchError(f"num_stages must be at least 1, got {num_stages}")
    return chunk


def attention_rows(n: int) -> int:
    """Vertex rows per program of the two-kernel tail's attention kernel: the power of two in
    [16, 128] that pads `n` vertices least (the largest of equals), e.g. 16 for 400."""
    return -min((-n % r, -r) for r in (16, 32, 64, 128))[1]


def _pad_vertices(a, multiple: int):
    """(M, N, W) with zero rows appended up to a multiple of `multiple` vertices."""
    return jnp.pad(a, ((0, 0), (0, -a.shape[1] % multiple), (0, 0)))


def _attention_specs(cfg: ModelConfig, rows: int, t: int) -> list:
    """BlockSpecs of x0, q, k, the folded values and the bias, for a grid (member, set, tile of
    `rows` vertex rows)."""
    from jax.experimental import pallas as pl

    width = cfg.width
    return [
        pl.BlockSpec((None, rows, width), lambda mi, bi, ti: (mi, ti, 0)),
        pl.BlockSpec((None, rows, width), lambda mi, bi, ti: (mi, ti, 0)),
        pl.BlockSpec((None, None, t, width), lambda mi, bi, ti: (mi, bi, 0, 0)),
        pl.BlockSpec((None, None, cfg.heads * t, width), lambda mi, bi, ti: (mi, bi, 0, 0)),
        pl.BlockSpec((None, t), lambda mi, bi, ti: (bi, 0)),
    ]


def _member_spec(a):
    """BlockSpec of a weight stacked over members: the whole of one member's, for a grid whose
    first axis is the member."""
    from jax.experimental import pallas as pl

    nd = a.ndim - 1
    return pl.BlockSpec((None,) + a.shape[1:], lambda mi, *_: (mi,) + (0,) * nd)


def tail_pallas(cfg: ModelConfig, w: dict, x0, q, k, v, bias, *, block_rows: int = DEFAULT_BLOCK_ROWS,
                num_warps: int = DEFAULT_NUM_WARPS, chunk: int = DEFAULT_CHUNK,
                num_stages: int = DEFAULT_NUM_STAGES, interpret: bool = False) -> Float[Array, "M B N 16"]:
    """The tail of every member m and touch set b in one Pallas call.

    Args:
      w: `tail_weights` stacked over members (leading axis M).
      x0, q: (M, N, W) query features and scaled queries (`query_state`).
      k, v: (M, B, T, W) keys and values (`context`), T a power of two >= 16.
      bias: (B, T) additive attention bias: 0 for a real token, a large negative otherwise.
      block_rows: vertex rows per program (a power of two >= 16); N is padded to a multiple.
      num_warps: Triton warps per program.
      chunk: hidden columns of the feed-forward layer and of the decoder's first layer per
        slice (a power of two >= 16; more than the width means the width).
      num_stages: 1: the slices unrolled; 2 or more: the slices as a loop that Triton
        software-pipelines with that many stages (the next slice's weights load during this one's).
      interpret: run the kernel in Pallas's interpreter (any backend; the tests' CPU path).

    Returns:
      (M, B, N, 16): the decoder's output in the first 3 columns.
    """
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as pltriton

    m, n, _ = x0.shape
    b, t = bias.shape
    chunk = _check_tiling(cfg, block_rows, chunk, num_stages)
    vw = jax.vmap(functools.partial(fold_values, cfg))(w["wo"], v)      # (M, B, H T, W)
    w = {name: a for name, a in w.items() if name != "wo"}
    x0p, qp = _pad_vertices(x0, block_rows), _pad_vertices(q, block_rows)
    rows = x0p.shape[1]
    names = sorted(w)                                      # the kernel takes the weights in this order
    in_specs = _attention_specs(cfg, block_rows, t) + [_member_spec(w[name]) for name in names]
    call = pl.pallas_call(
        functools.partial(_tail_kernel, cfg, names, chunk, t, num_stages > 1),
        out_shape=jax.ShapeDtypeStruct((m, b, rows, 16), jnp.float32),
        grid=(m, b, rows // block_rows),
        in_specs=in_specs,
        out_specs=pl.BlockSpec((None, None, block_rows, 16), lambda mi, bi, ti: (mi, bi, ti, 0)),
        compiler_params=pltriton.CompilerParams(num_warps=num_warps, num_stages=num_stages),
        interpret=interpret,
        name="jaxtouch_estimator_tail",
    )
    return call(x0p, qp, k, vw, bias, *[w[name] for name in names])[:, :, :n]


def _attend_all(cfg: ModelConfig, w: dict, x0, q, k, v, bias, interpret: bool, tile: int | None = None):
    """The two-kernel tails' first kernel: the cross-attention of every member x set x tile of
    `tile` vertex rows (None: `attention_rows`), -> ((M, B * N', W), N') with N' the padded vertices."""
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as pltriton

    m, n, width = x0.shape
    b, t = bias.shape
    vw = jax.vmap(functools.partial(fold_values, cfg))(w["wo"], v)      # (M, B, H T, W)
    tile = attention_rows(n) if tile is None else tile
    _check_rows("attention_tile", tile)
    x0p, qp = _pad_vertices(x0, tile), _pad_vertices(q, tile)
    rows = x0p.shape[1]
    attend = pl.pallas_call(
        functools.partial(_attention_kernel, cfg, t),
        out_shape=jax.ShapeDtypeStruct((m, b, rows, width), jnp.float32),
        grid=(m, b, rows // tile),
        in_specs=_attention_specs(cfg, tile, t) + [_member_spec(w["bo"])],
        out_specs=pl.BlockSpec((None, None, tile, width), lambda mi, bi, ti: (mi, bi, ti, 0)),
        compiler_params=pltriton.CompilerParams(num_warps=4 if tile >= 64 else 2, num_stages=1),
        interpret=interpret,
        name="jaxtouch_estimator_attention",
    )
    return attend(x0p, qp, k, vw, bias, w["bo"]).reshape(m, b * rows, width), rows


def _over_rows(layers, x, rows: int, b: int, n: int, multiple: int):
    """`layers` ((M, R, W) -> (M, R, C), R a multiple of `multiple`) over the attended rows x
    (M, B * N', W) of `_attend_all`, the rows padded for it and the result cut back to (M, B, N, C)."""
    total = x.shape[1]
    out = layers(jnp.pad(x, ((0, 0), (0, -total % multiple), (0, 0))))[:, :total]
    return out.reshape(x.shape[0], b, rows, out.shape[-1])[:, :, :n]


def tail_pallas_rows(cfg: ModelConfig, w: dict, x0, q, k, v, bias, *, block_rows: int = DEFAULT_BLOCK_ROWS,
                     num_warps: int = DEFAULT_NUM_WARPS, chunk: int = DEFAULT_CHUNK,
                     num_stages: int = DEFAULT_NUM_STAGES, attention_tile: int | None = None,
                     interpret: bool = False) -> Float[Array, "M B N 16"]:
    """`tail_pallas` as two kernels: the cross-attention of every member x set x tile of
    `attention_tile` vertex rows (None: `attention_rows`, the fewest padded rows), written to memory as
    (M, B * N', W); then the row-wise layers over every row of every set of a member in tiles
    of `block_rows`, with `num_warps`, `chunk`, `num_stages` as in `tail_pallas`. The rows of
    the second kernel are not padded per set, and neither kernel holds the attention's inputs
    and the feed-forward layer's at once; the price is one write and read of (M, B N', W).
    """
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as pltriton

    m, n, width = x0.shape
    b = bias.shape[0]
    chunk = _check_tiling(cfg, block_rows, chunk, num_stages)
    x, rows = _attend_all(cfg, w, x0, q, k, v, bias, interpret, attention_tile)
    w = {name: a for name, a in w.items() if name not in ("wo", "bo")}
    names = sorted(w)

    def layers(xp):
        return pl.pallas_call(
            functools.partial(_rows_kernel, cfg, names, chunk, num_stages > 1),
            out_shape=jax.ShapeDtypeStruct((m, xp.shape[1], 16), jnp.float32),
            grid=(m, xp.shape[1] // block_rows),
            in_specs=[pl.BlockSpec((None, block_rows, width), lambda mi, ti: (mi, ti, 0))]
            + [_member_spec(w[name]) for name in names],
            out_specs=pl.BlockSpec((None, block_rows, 16), lambda mi, ti: (mi, ti, 0)),
            compiler_params=pltriton.CompilerParams(num_warps=num_warps, num_stages=num_stages),
            interpret=interpret,
            name="jaxtouch_estimator_rows",
        )(xp, *[w[name] for name in names])

    return _over_rows(layers, x, rows, b, n, block_rows)


def tail_hopper(cfg: ModelConfig, w: dict, x0, q, k, v, bias, *, interpret: bool = False,
                attention_tile: int | None = None) -> Float[Array, "M B N 3"]:
    """`tail_pallas_rows` with its second kernel on Hopper's tensor cores (`hopper.rows`: wgmma
    from shared memory, the weights streamed by the TMA unit; Pallas's Mosaic GPU backend).
    The Triton kernels' tiling arguments do not apply; `attention_tile`: vertex rows per program
    of the attention kernel (a power of two >= 16; None: `attention_rows`, the least padding);
    `interpret`: both kernels in Pallas's interpreters (the Hopper one needs jax >= 0.11).
    Returns the decoder's output (M, B, N, 3)."""
    from jaxtouch.estimator import hopper

    hopper.check_supported(cfg)
    params = None
    if interpret:
        params = hopper.interpreter()
        if params is None:
            raise JaxtouchError("the Hopper tail runs on a CPU only in Pallas's GPU interpreter, which "
                                f"this JAX ({jax.__version__}) lacks (jax >= 0.11); use impl='pallas_rows'")
    x, rows = _attend_all(cfg, w, x0, q, k, v, bias, interpret, attention_tile)
    packed = hopper.pack_weights(w)
    layers = lambda xp: hopper.rows(xp, *packed, interpret=params)[..., :3]  # noqa: E731
    return _over_rows(layers, x, rows, bias.shape[0], x0.shape[1], hopper.TILE)


def default_tail(cfg: ModelConfig, device=None) -> str:
    """The fastest tail measured for `cfg` on `device` (None: the default device): 'hopper' on a
    Hopper GPU (compute capability 9.x) when the model has its shape, else 'pallas'
    (docs/active.md: the Hopper tail's oracle step was 1.7x faster than XLA's on an H200, 2.1x
    on an H100)."""
    from jaxtouch.estimator import hopper

    device = jax.devices()[0] if device is None else device
    if device.platform == "gpu" and str(getattr(device, "compute_capability", "")).startswith("9"):
        try:
            hopper.check_supported(cfg)
            return "hopper"
        except JaxtouchError:
            pass
    return "pallas"


def ensemble_of(belief_fn):
    """(ensemble, params) when `belief_fn` is `functools.partial(Ensemble.belief, params)` (what
    `Estimator.belief_fn` and the rollouts build), else None."""
    from jaxtouch.estimator.ensemble import Ensemble

    if isinstance(belief_fn, functools.partial) and len(belief_fn.args) == 1 and not belief_fn.keywords:
        owner = getattr(belief_fn.func, "__self__", None)
        if isinstance(owner, Ensemble) and getattr(belief_fn.func, "__name__", "") == "belief":
            return owner, belief_fn.args[0]
    return None


def predict_batch(ensemble, params, touches: Touches, *, impl: str = "pallas",
                  block_rows: int = DEFAULT_BLOCK_ROWS, num_warps: int = DEFAULT_NUM_WARPS,
                  chunk: int = DEFAULT_CHUNK, num_stages: int = DEFAULT_NUM_STAGES,
                  attention_tile: int | None = None, interpret: bool | None = None) -> Float[Array, "M B N 3"]:
    """Every member's reconstruction of every touch set of a batch (leading axis B of `touches`).

    The same numbers as `jax.vmap(ensemble.predict, in_axes=(None, 0))(params, touches)`
    transposed to (M, B, N, 3), by the split model: 'pallas' runs the tail as one fused
    kernel (`interpret` None: interpreted unless on a GPU), 'pallas_rows' as two (the
    attention, `attention_tile` vertex rows per program, then the row-wise layers over every
    row: `tail_pallas_rows`), 'hopper' as those two with the second on Hopper's tensor cores
    (`tail_hopper`), 'reference' in jax.numpy one touch
    set at a time (vmapped), 'gemm' in jax.numpy as large products over every set (`tail_gemm`).
    """
    cfg = ensemble.config
    check_supported(cfg)
    if impl not in IMPLS:
        raise JaxtouchError(f"unknown fused implementation {impl!r}; known: {', '.join(IMPLS)}")
    grid = ensemble.query_grid
    x0, q = jax.vmap(lambda p: query_state(cfg, p["params"], grid))(params)
    # What depends on the touch set only, once per set: (B, capacity, F), (B, 3), (B, T).
    inputs, centre = jax.vmap(lambda tt: touch_token_inputs(cfg, tt, grid))(touches)
    valid = jnp.concatenate([jnp.ones(touches.mask.shape[:1] + (1,), bool), touches.mask], axis=1)
    k, v = jax.vmap(                                      # members outside, touch sets inside
        lambda p: jax.vmap(lambda i, ok: context(cfg, p["params"], i, ok))(inputs, valid))(params)
    w = jax.vmap(lambda p: tail_weights(cfg, p["params"]))(params)
    if impl == "reference":
        one = lambda wm, x0m, qm, km, vm: jax.vmap(  # noqa: E731
            lambda kb, vb, ok: tail_reference(cfg, wm, x0m, qm, kb, vb, ok))(km, vm, valid)
        out = jax.vmap(one)(w, x0, q, k, v)
    elif impl == "gemm":
        out = jax.vmap(lambda wm, x0m, qm, km, vm: tail_gemm(cfg, wm, x0m, qm, km, vm, valid))(w, x0, q, k, v)
    else:
        t = k.shape[2]
        tp = max(16, 1 << (t - 1).bit_length())           # a power of two >= 16
        padt = ((0, 0), (0, 0), (0, tp - t), (0, 0))
        bias = jnp.where(jnp.pad(valid, ((0, 0), (0, tp - t))), 0.0, _NEG).astype(jnp.float32)
        if interpret is None:
            interpret = jax.default_backend() != "gpu"
        options = {"interpret": interpret}
        if impl != "hopper":                      # the Triton row-wise kernels' tiling
            options |= {"block_rows": block_rows, "num_warps": num_warps, "chunk": chunk, "num_stages": num_stages}
        if impl != "pallas":                      # the two-kernel tails' attention tile
            options["attention_tile"] = attention_tile
        kernel = {"pallas": tail_pallas, "pallas_rows": tail_pallas_rows, "hopper": tail_hopper}[impl]
        out = kernel(cfg, w, x0, q, jnp.pad(k, padt), jnp.pad(v, padt), bias, **options)
    return centre[None, :, None, :] + cfg.position_scale * out[..., :3]
