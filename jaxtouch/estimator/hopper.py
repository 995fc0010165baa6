"""The estimator tail's row-wise layers as one Hopper kernel (Pallas's Mosaic GPU backend).

After the cross-attention, every vertex row of every touch set goes through the same layers:
LayerNorm, the feed-forward layer and its residual, LayerNorm, the decoder's two GELU layers
and its output layer (`fused._rows`). The oracle step runs them over millions of rows (cloth:
5 members x 1,600 touch sets x 400 vertices = 3.2 M), so they decide its time. XLA streams
every intermediate through GPU memory; Triton fuses them but runs the chain of small float32
products at a small fraction of the tensor cores' rate (docs/active.md). This kernel runs them
on Hopper's asynchronous tensor-core instructions (wgmma, TF32 like XLA's float32 products)
with every operand in shared memory:

- one warpgroup per program owns a tile of 64 rows; a program walks every `parts`-th tile of
  one member's rows (persistent: the member's small weights are read once per program);
- the tile's rows stay on chip through every layer: each layer's output is written to shared
  memory as the next product's left operand, and the feed-forward residual stays in the
  accumulator registers;
- the weights stream through two rings of two 32 KB slots each (`pack_weights`: the products'
  right operands, cut into 64-column slices and transposed, because TF32 wgmma reads both
  operands K-major), each slot refilled by the TMA unit as soon as its product is done, so
  the next slices load while this one computes; the next tile's rows load during this tile.

About 225 KB of shared memory per program, so one program per SM. `approx_math` uses the GPU's
tanh approximation inside GELU (tanh.approx.f32, max relative error about 2^-11, the size of
TF32's rounding of the products); with the exact tanh the kernel ran 2x slower in a first run on
an H200 (13.8 vs 6.5 ms over 3.2 M rows; `benchmarks/bench_tail_layers.py` times both). Only
the shipped architecture's shape is supported (`check_supported`): width 128, a feed-forward
width that is a multiple of 128, and two decoder layers.

On a CPU the kernel runs in Pallas's GPU interpreter when this JAX has one (jax >= 0.11, the
tests' reference check); it lowers for CUDA with any JAX that has `plgpu.kernel`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float

from jaxtouch.core.errors import JaxtouchError
from jaxtouch.estimator.model import LN_EPS, layer_norm

TILE = 64
"""Rows per tile: one warpgroup, one wgmma M group. Row counts are padded to a multiple."""
SLICE = 64
"""Columns of one weight slice (one 32 KB slot of float32 at width 128)."""
WIDTH = 128
OUT = 8
"""Output columns: the decoder's 3, zero-padded to the smallest product width."""
_VECTORS = ("ln_s", "ln_b", "b1", "b2", "lnf_s", "lnf_b", "db0", "db1", "db_out")


def check_supported(cfg) -> None:
    """Raise JaxtouchError unless `cfg` (a ModelConfig) has the shape this kernel handles."""
    hidden = cfg.ffn_multiplier * cfg.width
    if cfg.arch != "xattn" or cfg.width != WIDTH or hidden % WIDTH or cfg.decoder_depth != 2:
        raise JaxtouchError(
            f"the Hopper row kernel needs the 'xattn' architecture with width {WIDTH}, a feed-forward "
            f"width that is a multiple of {WIDTH} and two decoder layers (got {cfg.arch}, width "
            f"{cfg.width}, feed-forward {hidden}, decoder depth {cfg.decoder_depth})")


def interpreter():
    """Pallas's GPU interpreter parameters when this JAX has them (jax >= 0.11), else None."""
    from jax.experimental.pallas import mosaic_gpu as plgpu

    params = getattr(plgpu, "InterpretGPUParams", None)
    return None if params is None else params()


def pack_weights(w: dict) -> tuple[Array, Array, Array, Array]:
    """`fused.tail_weights` stacked over members (leading axis M) -> the kernel's operands.

    Returns (wa, wb, dout, vec):
      wa (M, J + 2, 64, 128): the right operands of the products that widen or keep the width,
        each (N = 64, K = 128), i.e. transposed: W1's 64-column slices (J = hidden / 64), then
        the decoder's first layer's two;
      wb (M, J + 2, 128, 64): those that narrow back to the width, each (N = 128, K = 64):
        W2's 64-row slices, then the decoder's second layer's two;
      dout (M, 8, 128): the output layer transposed (its 3 columns zero-padded to `OUT`);
      vec (M, V, 128): the layer norms' scales and biases and the layers' biases, one row each
        (b1 in rows of 128, the output bias zero-padded).
    """
    m, width, hidden = w["w1"].shape
    t = lambda a: jnp.swapaxes(a, -1, -2)  # noqa: E731
    cols = lambda a, n: [t(a[:, :, s * SLICE:(s + 1) * SLICE]) for s in range(n // SLICE)]  # noqa: E731
    rows = lambda a, n: [t(a[:, s * SLICE:(s + 1) * SLICE, :]) for s in range(n // SLICE)]  # noqa: E731
    wa = jnp.stack(cols(w["w1"], hidden) + cols(w["dw0"], width), axis=1)
    wb = jnp.stack(rows(w["w2"], hidden) + rows(w["dw1"], width), axis=1)
    vec = jnp.concatenate([
        w["ln_s"][:, None], w["ln_b"][:, None], w["b1"].reshape(m, hidden // width, width),
        w["b2"][:, None], w["lnf_s"][:, None], w["lnf_b"][:, None], w["db0"][:, None], w["db1"][:, None],
        jnp.pad(w["db_out"], ((0, 0), (0, width - w["db_out"].shape[-1])))[:, None]], axis=1)
    return wa, wb, t(w["dw_out"][:, :, :OUT]), vec


def _gelu(x):
    """flax.linen.gelu (the tanh approximation), written out."""
    return 0.5 * x * (1.0 + jnp.tanh(math.sqrt(2.0 / math.pi) * (x + 0.044715 * (x * x * x))))


def rows_reference(x, wa, wb, dout, vec) -> Float[Array, "M R 8"]:
    """`rows` in jax.numpy, reading `pack_weights`' operands slice by slice in the kernel's order
    (the tests check it against the model's layers, and the kernel against it)."""
    width = x.shape[-1]
    n_ffn = wa.shape[1] - width // SLICE
    hidden_rows = n_ffn * SLICE // width

    def one(x, wa, wb, dout, vec):
        def norm(y, i):                                   # vec rows i, i + 1: scale, bias
            return layer_norm(y, vec[i], vec[i + 1])

        b1 = vec[2:2 + hidden_rows].reshape(-1)
        v = 2 + hidden_rows                                   # b2, lnf_s, lnf_b, db0, db1, db_out
        y = norm(x, 0)
        acc = x + vec[v]
        for s in range(n_ffn):
            acc = acc + _gelu(y @ wa[s].T + b1[s * SLICE:(s + 1) * SLICE]) @ wb[s].T
        f = norm(acc, v + 1)
        dec = 0.0
        for s in range(width // SLICE):
            dec = dec + _gelu(f @ wa[n_ffn + s].T + vec[v + 3, s * SLICE:(s + 1) * SLICE]) @ wb[n_ffn + s].T
        return _gelu(dec + vec[v + 4]) @ dout.T + vec[v + 5, :OUT]

    return jax.vmap(one)(x, wa, wb, dout, vec)


def rows(x: Float[Array, "M R 128"], wa, wb, dout, vec, *, parts: int | None = None,
         approx_math: bool = True, interpret=None) -> Float[Array, "M R 8"]:
    """The row-wise layers of every row of every member: x (M, R, 128), R a multiple of `TILE`,
    and `pack_weights`' operands -> (M, R, `OUT`), the decoder's output in the first 3 columns.

    Args:
      parts: programs per member (each walks every `parts`-th tile); None: the device's SM
        count (132 where unknown) divided by M, at least 1.
      approx_math: the GPU's fast tanh in GELU.
      interpret: None to compile for the GPU, or `interpreter()`'s parameters.
    """
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import mosaic_gpu as plgpu

    m, r, width = x.shape
    n_chunks = wa.shape[1]
    if width != WIDTH or r % TILE or wb.shape[1] != n_chunks or n_chunks % 2:
        raise JaxtouchError(f"the Hopper row kernel needs (M, R, {WIDTH}) rows with R a multiple of {TILE} "
                            f"and an even number of weight slices, got {x.shape} and {n_chunks}")
    hidden_rows = (n_chunks - width // SLICE) * SLICE // width     # rows of b1 in vec
    n_ffn = hidden_rows * width // SLICE                           # the feed-forward layer's slices
    tiles = r // TILE
    if parts is None:
        sms = getattr(jax.devices()[0], "core_count", None) or 132
        parts = max(1, sms // m)
    parts = max(1, min(parts, tiles))
    f32 = jnp.float32
    swizzled = (plgpu.TilingTransform((8, 32)), plgpu.SwizzleTransform(128))
    emulate_init = interpret is not None      # the interpreter has no initialised accumulators
    row_vec = {name: i for i, name in enumerate(["ln_s", "ln_b"] + ["b1"] * hidden_rows
                                                 + ["b2", "lnf_s", "lnf_b", "db0", "db1", "db_out"])
               if name != "b1"}

    def body(x_g, wa_g, wb_g, dout_g, vec_g, o_g, x_s, a_s, g_s, wa0, wa1, wb0, wb1, dout_s, vec_s, o_s,
             x_bar, wa_bar, wb_bar, init_bar):
        rings = {"a": (wa_g, (wa0, wa1), wa_bar), "b": (wb_g, (wb0, wb1), wb_bar)}
        mi = lax.axis_index("member")
        p = lax.axis_index("part")
        count = (tiles - p + parts - 1) // parts                 # this program's tiles

        def tile_rows(i):
            return x_g.at[mi, pl.ds((p + i * parts) * TILE, TILE)]

        def col(row, lo=0, n=width):
            """Row `row` of vec, columns lo:lo+n, broadcast over the tile's rows."""
            v = plgpu.load(vec_s.at[row, pl.ds(lo, n)], (), layout=plgpu.Layout.WGMMA.reduce(0))
            return lax.broadcast_in_dim(v, (TILE, n), [1])

        def per_row(v):
            return lax.broadcast_in_dim(v, (TILE, width), [0])

        def tile_norm(y, scale_row):
            mean = jnp.sum(y, axis=1) * (1.0 / width)
            var = jnp.maximum(jnp.sum(y * y, axis=1) * (1.0 / width) - mean * mean, 0.0)
            return (y - per_row(mean)) * per_row(lax.rsqrt(var + LN_EPS)) * col(scale_row) + col(scale_row + 1)

        def product(acc0, a_ref, b_ref):
            """acc0 + a @ b on the tensor cores; acc0 an array, or a shape for zeros."""
            if isinstance(acc0, tuple):
                def run(acc):
                    plgpu.wgmma(acc, a_ref, b_ref)
                    return acc[...]
                return pl.run_scoped(run, plgpu.ACC(acc0, f32))
            if emulate_init:
                return acc0 + product(acc0.shape, a_ref, b_ref)
            return pl.run_state(lambda acc: plgpu.wgmma(acc, a_ref, b_ref))(plgpu.ACC.init(acc0))

        # Once per program: the member's vectors and output layer, the first tile, and the first
        # two slices of each ring.
        plgpu.copy_gmem_to_smem(vec_g.at[mi], vec_s, init_bar.at[0])
        plgpu.copy_gmem_to_smem(dout_g.at[mi], dout_s, init_bar.at[1])
        plgpu.copy_gmem_to_smem(tile_rows(0), x_s, x_bar.at[0])
        for k in range(2):
            for ring_g, slots, bar in rings.values():
                plgpu.copy_gmem_to_smem(ring_g.at[mi, k], slots[k], bar.at[k])
        plgpu.barrier_wait(init_bar.at[0])
        plgpu.barrier_wait(init_bar.at[1])

        @pl.loop(0, count)
        def _tile(i):
            has_next = i + 1 < count

            def step(ring, k, acc0, a_ref):
                """The product with slice k of a ring; then its slot loads slice k + 2 (of the
                next tile once past the last: every tile uses the same slices in the same order)."""
                ring_g, slots, bar = rings[ring]
                plgpu.barrier_wait(bar.at[k % 2])
                out = product(acc0, a_ref, slots[k % 2].T)
                if k + 2 < n_chunks:
                    plgpu.copy_gmem_to_smem(ring_g.at[mi, k + 2], slots[k % 2], bar.at[k % 2])
                else:
                    @pl.when(has_next)
                    def _refill():
                        plgpu.copy_gmem_to_smem(ring_g.at[mi, k + 2 - n_chunks], slots[k % 2], bar.at[k % 2])
                return out

            plgpu.barrier_wait(x_bar.at[0])
            x = x_s[...]
            a_s[...] = tile_norm(x, row_vec["ln_s"])
            plgpu.commit_smem()                                   # every thread has read x_s

            @pl.when(has_next)
            def _prefetch():
                plgpu.copy_gmem_to_smem(tile_rows(i + 1), x_s, x_bar.at[0])

            acc = x + col(row_vec["b2"])                          # the residual, plus W2's bias
            for s in range(n_ffn):                                # x += gelu(LN(x) W1 + b1) W2
                h = step("a", s, (TILE, SLICE), a_s)
                g_s[...] = _gelu(h + col(2 + s * SLICE // width, s * SLICE % width, SLICE))
                plgpu.commit_smem()
                acc = step("b", s, acc, g_s)
            a_s[...] = tile_norm(acc, row_vec["lnf_s"])
            plgpu.commit_smem()
            dec = (TILE, width)
            for s in range(width // SLICE):                       # gelu(gelu(f D0 + c0) D1 + c1)
                h = step("a", n_ffn + s, (TILE, SLICE), a_s)
                g_s[...] = _gelu(h + col(row_vec["db0"], s * SLICE, SLICE))
                plgpu.commit_smem()
                dec = step("b", n_ffn + s, dec, g_s)
            a_s[...] = _gelu(dec + col(row_vec["db1"]))
            plgpu.commit_smem()
            out = product((TILE, OUT), a_s, dout_s.T) + col(row_vec["db_out"], 0, OUT)
            plgpu.wait_smem_to_gmem(0, wait_read_only=True)      # the last tile's output has left o_s
            o_s[...] = out
            plgpu.commit_smem()
            plgpu.copy_smem_to_gmem(o_s, o_g.at[mi, pl.ds((p + i * parts) * TILE, TILE)])

        plgpu.wait_smem_to_gmem(0)

    scratch = [
        plgpu.SMEM((TILE, width), f32, transforms=swizzled),       # x_s: the next tile's rows
        plgpu.SMEM((TILE, width), f32, transforms=swizzled),       # a_s: each layer norm's / layer's output
        plgpu.SMEM((TILE, SLICE), f32, transforms=swizzled),       # g_s: one hidden slice
        plgpu.SMEM((SLICE, width), f32, transforms=swizzled),      # ring a, two slots
        plgpu.SMEM((SLICE, width), f32, transforms=swizzled),
        plgpu.SMEM((width, SLICE), f32, transforms=swizzled),      # ring b, two slots
        plgpu.SMEM((width, SLICE), f32, transforms=swizzled),
        plgpu.SMEM((OUT, width), f32, transforms=swizzled),        # the output layer
        plgpu.SMEM((vec.shape[1], width), f32),                    # the vectors
        plgpu.SMEM((TILE, OUT), f32),                              # the output tile
        plgpu.Barrier(num_barriers=1),
        plgpu.Barrier(num_barriers=2),
        plgpu.Barrier(num_barriers=2),
        plgpu.Barrier(num_barriers=2),
    ]
    call = plgpu.kernel(
        body, out_type=jax.ShapeDtypeStruct((m, r, OUT), f32), scratch_types=scratch,
        grid=(m, parts), grid_names=("member", "part"), interpret=interpret,
        compiler_params=plgpu.CompilerParams(approx_math=approx_math),
        kernel_name="jaxtouch_estimator_rows_hopper",
    )
    return call(x, wa, wb, dout, vec)
